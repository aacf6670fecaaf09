#!/usr/bin/env bash
# Idempotent set-up of the peer tools that benchmarks/peers/ compares our calibration against.
# Usage: bash scripts/setup_peers.sh   (from anywhere)
#
# Kept apart from scripts/setup.sh on purpose: no test needs these tools, only the peer benchmark
# (benchmarks/bench_photos.py), and the install is large (~200 Debian packages: mrcal pulls in OpenCV 4.6,
# matplotlib, gnuplot, scipy, ...), so the ordinary set-up stays lean.
#
#   python3-mrcal  mrcal 2.2 (Debian 12) for the system Python 3.11, /usr/bin/python3. PyPI has mrcal wheels only for
#                  cp312+, and Debian's build links against Debian's numpy 1.24, which must not be mixed with the
#                  venv's numpy 2.x; so benchmarks/peers/mrcal_calibrate.py runs in its own process under
#                  /usr/bin/python3 and exchanges JSON files with the venv.
set -euo pipefail
cd "$(dirname "$0")/.."
SYSPY=/usr/bin/python3

if "$SYSPY" -c "import mrcal" >/dev/null 2>&1; then
    echo "setup-peers: mrcal already importable by $SYSPY"
elif [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "setup-peers: installing python3-mrcal (apt-get, --no-install-recommends; a few minutes)"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends python3-mrcal >/dev/null
else
    echo "setup-peers: not root or no apt-get; install Debian's python3-mrcal yourself:"
    echo "             sudo apt-get install --no-install-recommends python3-mrcal"
    exit 1
fi

# Verify: the runner needs mrcal importable by the system interpreter (not the venv's).
if ver=$("$SYSPY" -c "import mrcal; print(getattr(mrcal, '__version__', '?'))" 2>&1); then
    echo "setup-peers done: mrcal $ver for $SYSPY ($("$SYSPY" --version))"
else
    echo "setup-peers: $SYSPY still cannot import mrcal:" >&2
    echo "$ver" >&2
    exit 1
fi
