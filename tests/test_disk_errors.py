"""A full disk and a read-only folder: the command exits 2 with one line naming the path, and the files of an
earlier run in the folder are left as they were (every write is atomic: a temporary file, then a rename).

Both need a small file system of their own: a tmpfs mounted for the test (root only; CI runs as root)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from .conftest import REPO

CONFIG = {
    "name": "disk",
    "simulation": {"trials": 50, "seed": 3},
    "cameras": {"small": {"principal_distance_mm": 64, "format_mm": [36, 24], "pixel_pitch_um": 30}},
    "cases": [
        {"name": "one", "camera": "small", "stations": [{"position_m": [11.4, 8, 1]}, {"position_m": [12, 8, 1]}]}
    ],
}


@pytest.fixture
def small_fs(tmp_path):
    """A 1 MiB tmpfs at tmp_path / "fs", unmounted afterwards."""
    where = tmp_path / "fs"
    where.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(where)], capture_output=True)
    if mounted.returncode != 0:
        if os.environ.get("CI"):
            pytest.fail(f"CI runs as root and must be able to mount a tmpfs: {mounted.stderr.decode()}")
        pytest.skip("mounting a tmpfs needs root")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def _predict(config: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    argv = [sys.executable, "-m", "pipeline", "predict", str(config), "--out", str(out), "--quiet", *extra]
    return subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=120)


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _assert_clean_refusal(done: subprocess.CompletedProcess, path_part: str, cause: str) -> None:
    assert done.returncode == 2, done.stderr[-2000:]
    assert "Traceback" not in done.stderr, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and path_part in lines[0] and cause in lines[0], lines


@pytest.mark.parametrize("trouble", ["full", "read-only"])
def test_a_full_or_read_only_disk_is_a_clean_error_and_keeps_earlier_outputs(small_fs, tmp_path, trouble):
    config = tmp_path / "disk.yaml"
    config.write_text(yaml.safe_dump(CONFIG))
    out = small_fs / "run"
    first = _predict(config, out)
    assert first.returncode == 0, first.stderr[-2000:]
    before = _files(out)
    assert "comparison.csv" in before
    if trouble == "full":
        with (small_fs / "filler").open("wb") as fh, pytest.raises(OSError):
            while True:  # until the tmpfs refuses more (ENOSPC)
                fh.write(b"\0" * 65536)
                fh.flush()
        cause = "No space left on device"
    else:
        subprocess.run(["mount", "-o", "remount,ro", str(small_fs)], check=True)
        cause = "Read-only file system"
    # --overwrite writes every file of the run again (each atomically, over the old one)
    again = _predict(config, out, "--overwrite")
    _assert_clean_refusal(again, str(small_fs), cause)
    assert _files(out) == before, "a refused write changed the earlier run's files"
