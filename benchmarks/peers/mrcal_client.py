"""Calling the mrcal runner (mrcal_calibrate.py) from the venv: mrcal lives in Debian's /usr/bin/python3 with
Debian's numpy, so it runs in its own isolated process and the two sides exchange JSON files."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent.parent
RUNNER = REPO / "benchmarks" / "peers" / "mrcal_calibrate.py"
# The system interpreter with Debian's mrcal and numpy; never the venv's (numpy 2.x must not meet Debian's build).
SYSTEM_PYTHON = "/usr/bin/python3"


def mrcal_available() -> bool:
    """Whether /usr/bin/python3 can import mrcal (isolated: no venv paths leak in)."""
    try:
        proc = subprocess.run([SYSTEM_PYTHON, "-I", "-c", "import mrcal"], capture_output=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return False
    return proc.returncode == 0


def calibrate_mrcal(problem: dict, workdir: Path, stem: str) -> dict:
    """Runs the mrcal runner under the system python on `problem` (IN.json content), through workdir/STEM_in.json
    and STEM_out.json; returns OUT.json's content."""
    path_in, path_out = workdir / f"{stem}_in.json", workdir / f"{stem}_out.json"
    path_in.write_text(json.dumps(problem))
    t0 = time.perf_counter()
    # -I: isolated from PYTHONPATH / VIRTUAL_ENV / user site, so Debian's numpy is the only numpy mrcal can see.
    proc = subprocess.run(
        [SYSTEM_PYTHON, "-I", str(RUNNER), str(path_in), str(path_out)], capture_output=True, text=True, timeout=600
    )
    if proc.returncode != 0:
        raise RuntimeError(f"mrcal runner failed (exit {proc.returncode}):\n{proc.stderr.strip()}")
    for line in proc.stderr.splitlines():  # the runner's own notes (dropped views, a poor fit), not libmrcal's chatter
        if line.startswith("mrcal_calibrate:"):
            print(f"  {stem}: {line}")
    out = json.loads(path_out.read_text())
    out["process_seconds"] = time.perf_counter() - t0
    return out
