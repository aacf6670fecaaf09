"""Shared pieces of the end-to-end run tests: reading the run's CSV files and the `pipeline run` command line."""

from __future__ import annotations

import sys
from pathlib import Path

from pipeline import runfolder


def read_rows(path: Path) -> list[dict[str, str]]:
    """The rows of a CSV file written by the pipeline (runfolder.read_csv), which the test expects to exist."""
    assert path.is_file(), f"{path} was not written"
    return runfolder.read_csv(path)


def run_command(config: Path, out: Path, *extra: str) -> list[str]:
    """argv of `python -m pipeline run CONFIG --out OUT --quiet [extra]` with this interpreter."""
    return [sys.executable, "-m", "pipeline", "run", str(config), "--out", str(out), "--quiet", *extra]
