#!/usr/bin/env bash
# Idempotent set-up: a virtual environment in .venv with the package and its test tools.
# Usage: bash scripts/setup.sh        (from the repository root or anywhere)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -e '.[test]'
echo "set-up done: .venv ($(.venv/bin/python --version))"
