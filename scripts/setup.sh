#!/usr/bin/env bash
# Idempotent set-up: system libraries (as root, from Debian's registry) and a virtual environment in .venv with
# the package and its test tools. Usage: bash scripts/setup.sh   (from anywhere)
#
# System packages, installed when this runs as root with apt-get (skipped with a note otherwise):
#   libllvm19  Dr.Jit's LLVM backend (Mitsuba's fast CPU variant). Without it the render stage falls back to
#              the scalar variant, 6-10x slower; LLVM 15, which Debian 12 ships, aborts the process.
#   chromium   the test that opens the HTML report in a real browser.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

need=()
[ -e /usr/lib/x86_64-linux-gnu/libLLVM-19.so ] || [ -e /usr/lib/aarch64-linux-gnu/libLLVM-19.so ] || need+=(libllvm19)
command -v chromium >/dev/null 2>&1 || need+=(chromium)
if [ ${#need[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "set-up: installing ${need[*]} (apt-get)"
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -qq
        apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
    else
        echo "set-up: not root or no apt-get; install ${need[*]} yourself (see the comments in scripts/setup.sh)"
    fi
fi

if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
# uv installs the same requirements ~15x faster than pip (4 s against 60 s for mitsuba, opencv, scipy, dask, ...
# from a warm cache); pip remains the fallback wherever uv cannot be installed or cannot reach an index.
# --compile-bytecode as pip does: where PYTHONDONTWRITEBYTECODE is set, nothing would cache the bytecode, and every
# process (each test's subprocess, each worker) would compile its imports anew: 10 s instead of 4 s to start.
if .venv/bin/python -m pip install --quiet "uv>=0.5" 2>/dev/null \
    && .venv/bin/python -m uv pip install --quiet --compile-bytecode --python .venv/bin/python -e '.[test]'; then
    :
else
    echo "set-up: uv unavailable, installing with pip"
    .venv/bin/python -m pip install --quiet --upgrade pip
    .venv/bin/python -m pip install --quiet -e '.[test]'
fi
echo "set-up done: .venv ($(.venv/bin/python --version))"
