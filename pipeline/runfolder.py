"""The run folder: creation, atomic writes, the record of exact inputs. The only module that knows file layout.

outputs/<run>/
  config.resolved.yaml  versions.json  comparison.csv  report.md
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
import os
import platform
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import datetime
from importlib import metadata
from pathlib import Path

import yaml

from .config import Config
from .errors import RunFolderError

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_OUTPUTS = REPO_ROOT / "outputs"

# Every file name of the run folder (docs/dataflow.md): the contract between stages and with the user.
CONFIG_RESOLVED = "config.resolved.yaml"
VERSIONS_JSON = "versions.json"
COMPARISON_CSV = "comparison.csv"
VISIBILITY_CSV = "visibility.csv"
REPORT_MD = "report.md"
REPORT_HTML = "report.html"
FIGURES_DIR = "figures"
DETECT_SUMMARY_CSV = "detect_summary.csv"
DETECT_REPORT_MD = "detect_report.md"
DETECT_JSON = "detect.json"
RENDER_JSON = "render.json"
CASES_DIR = "cases"
STAGES_DIR = "stages"
ERROR_TXT = "error.txt"
POINTS_CSV = "points.csv"
CHECK_POINTS_CSV = "check_points.csv"  # orientation from the photos: control and check points of a case
ORIENTATION_JSON = "orientation.json"  # orientation from the photos: the case's summary (stages/orient.py)
ADJUSTMENT_CSV = "adjustment.csv"  # a strip or ring: one row per approach x weighting and the bundle (stages/adjust.py)
ADJUSTMENT_REPETITIONS_CSV = "adjustment_repetitions.csv"  # the same per repetition (image mode, then comparator)
ADJUSTMENT_POINTS_CSV = "adjustment_points.csv"  # every adjustment's check points: errors and sigmas (image mode)
ADJUSTMENT_JSON = "adjustment.json"  # a strip or ring: models, control and check points, counts
IMAGE_EXR = "image.exr"
IMAGE_PNG = "image.png"
LINEAR_EXR = "linear.exr"
TRUTH_CSV = "truth.csv"
ROI_WINDOWS_CSV = "roi_windows.csv"
DETECTIONS_CSV = "detections.csv"
REJECTIONS_CSV = "rejections.csv"
PRECISION_JSON = "precision.json"
REPETITIONS_JSON = "repetitions.json"  # cases/<case>/stages/: the image-mode repetitions the case was given
# Written into every run folder this tool creates: --overwrite deletes a folder only when it holds this file.
RUN_MARKER = ".pipeline-run"


def realisation_detections_csv(k: int) -> str:
    """detections.csv of image-mode realisation k (k = 0: the rendered image itself)."""
    return DETECTIONS_CSV if k == 0 else f"detections_rep{k}.csv"


# Packages whose versions can change a result; recorded in versions.json.
_TRACKED = ("numpy", "scipy", "pydantic", "PyYAML", "mitsuba", "drjit", "opencv-contrib-python-headless", "OpenEXR")


def default_run_dir(stem: str) -> Path:
    """A new, not yet existing folder outputs/<stem>-<timestamp>[-k]."""
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    path = DEFAULT_OUTPUTS / f"{stem}-{stamp}"
    k = 2
    while path.exists():
        path = DEFAULT_OUTPUTS / f"{stem}-{stamp}-{k}"
        k += 1
    return path


def prepare(path: str | Path, overwrite: bool = False, reuse: bool = False) -> Path:
    """Create the run folder `path` and mark it as this tool's (RUN_MARKER). An existing non-empty folder is
    refused unless `overwrite` (so no earlier run is replaced silently) or `reuse` (a stage that adds to a run
    folder, the render cache); `overwrite` also needs the folder to be a run folder (check_removable)."""
    path = Path(path)
    check_preparable(path, overwrite, reuse)
    path.mkdir(parents=True, exist_ok=True)
    (path / RUN_MARKER).touch()
    return path


def check_preparable(path: Path, overwrite: bool = False, reuse: bool = False) -> None:
    """prepare's refusals without creating anything: for a command that reads its inputs before it writes."""
    if path.exists() and not path.is_dir():
        raise RunFolderError(f"{path}: expected a folder for the run, found a file; fix: choose another --out")
    if _holds_files(path):
        if not (overwrite or reuse):
            raise RunFolderError(
                f"{path}: the folder already holds a run; fix: choose another --out, or pass --overwrite to replace it"
            )
        if overwrite and not reuse:
            check_removable(path)


def _holds_files(path: Path) -> bool:
    """Whether folder `path` holds anything besides the tool's marker (a fresh run folder holds only that)."""
    return path.is_dir() and any(p.name != RUN_MARKER for p in path.iterdir())


@contextlib.contextmanager
def locked(path: Path) -> Iterator[None]:
    """Hold the lock of run folder `path` (an exclusive flock on its RUN_MARKER) for the block: a second process
    on the same folder is refused instead of interleaving its writes. The kernel drops the lock when the process
    ends however it ends, so a killed run leaves no stale lock."""
    import fcntl

    fd = os.open(path / RUN_MARKER, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunFolderError(
                f"{path}: expected a run folder no other process is using, found it locked by a running pipeline; "
                "fix: wait for that run to finish, or choose another --out"
            ) from None
        yield
    finally:
        os.close(fd)


def check_unlocked(path: Path) -> None:
    """RunFolderError (locked's) when a running process holds the lock of run folder `path`."""
    if (path / RUN_MARKER).is_file():
        with locked(path):
            pass


def check_removable(path: Path) -> None:
    """Refuse to replace a non-empty folder this tool did not make: --overwrite must never delete (or write over)
    a user's files because --out named the wrong folder."""
    if _holds_files(path) and not (path / RUN_MARKER).is_file():
        raise RunFolderError(
            f"{path}: --overwrite replaces only a run folder made by this tool (one holding {RUN_MARKER}), found a "
            "folder without it; fix: choose another --out, or delete the folder yourself if it really is an old run"
        )


def write_bytes(path: Path, data: bytes) -> None:
    """Write a file atomically: a crash leaves the old file or the new one, never half of either."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: Path, text: str) -> None:
    """Atomic UTF-8 text (see write_bytes)."""
    write_bytes(path, text.encode("utf-8"))


# Detection tables carry film coordinates whose noise is a few nm (0.002 um on a 24 MP frame): 6 decimals of a mm
# would round them by up to 0.5 nm, add ~2 % to their variance and make a resumed run (which reads the table back)
# differ from a fresh one (which has the floats in memory). They are written exactly instead, and their stamps carry
# this version so that a table written with 6 decimals is detected again.
DETECTION_TABLE_FORMAT = 2


def _cell(v: object, exact: bool = False) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return ""
        return repr(float(v)) if exact else f"{v:.6f}"  # repr: the shortest string that reads back to the same float
    return str(v)


def write_csv(path: Path, rows: list[dict[str, object]], exact: bool = False) -> None:
    """Rows may differ in keys (e.g. published columns only for some cases); the header is their union in
    first-seen order and missing cells stay empty. Floats are written with 6 decimals so that the same config
    gives a byte-identical file, or exactly (shortest round-trip repr) when they are read back as data."""
    header: list[str] = []
    for row in rows:
        header.extend(k for k in row if k not in header)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow([_cell(row[k], exact) if k in row else "" for k in header])
    write_text(path, buf.getvalue())


def file_sha256(path: Path) -> str:
    """Hex sha256 of a file's bytes (read in 8 MiB blocks: a render can be gigabytes)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(1 << 23):
            digest.update(block)
    return digest.hexdigest()


def read_csv(path: Path) -> list[dict[str, str]]:
    """The rows of a CSV file of the run folder (write_csv's), as dicts of strings; [] when it does not exist."""
    if not path.is_file():
        return []
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def check_inside_run(path: Path) -> None:
    """Refuse a write that would leave the run folder it is addressed to: when a folder above `path` is a run
    folder (it holds RUN_MARKER), the real location of `path`'s folder, symbolic links followed, must lie inside
    that run folder's real location. Case names are checked at the config boundary; this catches a link planted
    in the folder (cases/<case> pointing elsewhere). Writes outside any run folder are not this check's."""
    path = Path(os.path.abspath(path))
    root = next((p for p in path.parents if (p / RUN_MARKER).is_file()), None)
    if root is None:
        return
    real_root, real = root.resolve(), path.parent.resolve()
    if real != real_root and real_root not in real.parents:
        raise RunFolderError(
            f"{path}: expected a write inside the run folder {root}, found that it leads to {real} (a symbolic "
            "link); fix: remove the link, or choose another --out"
        )


@contextlib.contextmanager
def atomic_path(path: Path, suffix: str = "") -> Iterator[Path]:
    """A temporary path beside `path` for writers that need a file name (EXR, PNG); on success it replaces
    `path` in one step, on any failure it is removed. `suffix` keeps an extension some writers dispatch on."""
    check_inside_run(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp" + suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; images are for sharing
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename is None and exc.errno is not None:
            # a write to an open file (a full disk) names no file: name the one that was being written
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise


@contextlib.contextmanager
def fraction_bar(label: str, enabled: bool = True) -> Iterator[Callable[[float], None]]:
    """A rich progress bar on stderr for one long item (e.g. an image); yields update(fraction_done)."""
    if not enabled:
        yield lambda _f: None
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn

    columns = (TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(), TimeElapsedColumn())
    with Progress(*columns, console=Console(stderr=True), transient=False) as prog:
        task = prog.add_task(label, total=1.0)
        yield lambda f: prog.update(task, completed=min(max(float(f), 0.0), 1.0))
        prog.update(task, completed=1.0)


def versions() -> dict[str, str]:
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for name in _TRACKED:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    try:
        out["pipeline"] = metadata.version("pipeline")
    except metadata.PackageNotFoundError:
        out["pipeline"] = "source tree"
    return out


def write_inputs(run_dir: Path, config: Config) -> None:
    """config.resolved.yaml (the config after defaults) and versions.json."""
    write_text(run_dir / CONFIG_RESOLVED, yaml.safe_dump(config.resolved(), sort_keys=False))
    write_text(run_dir / VERSIONS_JSON, json.dumps(versions(), indent=2) + "\n")


REALISATIONS_LABEL = "photographs"  # the run's bar of image-mode photographs detected


def _counted_progress(description: str):
    """A rich Progress on stderr whose bars count items: description (a format of the task), bar, done / total,
    elapsed and the time left. rich is imported here, not at the top: only a command that shows bars pays for it."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = (TextColumn(description), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TextColumn("ETA"),
               TimeRemainingColumn())  # fmt: skip
    return Progress(*columns, console=Console(stderr=True), transient=False)


@contextlib.contextmanager
def progress_bar(label: str, total: int, enabled: bool = True) -> Iterator[Callable[[str], None]]:
    """A rich progress bar on stderr; yields advance(item_name)."""
    if not enabled:
        yield lambda _name: None
        return
    with _counted_progress("{task.description}") as prog:
        task = prog.add_task(label, total=total)

        def advance(name: str) -> None:
            prog.update(task, advance=1, description=f"{label} [dim]{name}[/dim]")

        yield advance


@contextlib.contextmanager
def stage_bars(stages: tuple[str, ...], total: int, enabled: bool = True) -> Iterator[Callable[[RunProgress], None]]:
    """One rich progress bar per stage (cases finished) and one for the image-mode realisations (photographs
    detected, with the repetitions per case and the time left); yields update(RunProgress)."""
    if not enabled:
        yield lambda _progress: None
        return
    with _counted_progress("{task.description:>12}") as prog:
        tasks = {s: prog.add_task(s, total=total) for s in stages}
        photos = prog.add_task(REALISATIONS_LABEL, total=None)

        def update(progress: RunProgress) -> None:
            for s, n in progress.cases_per_stage.items():
                prog.update(tasks[s], completed=n)
            prog.update(photos, completed=progress.photos_done, total=progress.photos_total,
                        description=f"{REALISATIONS_LABEL} ({progress.repetitions_text})")  # fmt: skip

        yield update


@dataclass(frozen=True)
class RunProgress:
    """Where a run stands: cases_per_stage {stage: cases finished}; photos_done: image-mode photographs detected
    (every exposure of every repetition); photos_total: how many there will be (None while a case's repetition
    count is still to be decided, `image_repetitions: auto`); repetitions: per case, its count or None."""

    cases_per_stage: dict[str, int]
    photos_done: int
    photos_total: int | None
    repetitions: tuple[int | None, ...]

    @property
    def repetitions_text(self) -> str:
        """ "6 repetitions per case", or the range and how many are undecided."""
        known = sorted({r for r in self.repetitions if r is not None})
        text = "?" if not known else str(known[0]) if len(known) == 1 else f"{known[0]}-{known[-1]}"
        undecided = sum(r is None for r in self.repetitions)
        return f"{text} repetitions per case" + (f", {undecided} undecided" if undecided and known else "")


def write_table(path: Path, rows: list[dict[str, object]], columns: tuple[str, ...], exact: bool = False) -> None:
    """write_csv, but a table with no rows still gets the header (a reader can tell 'none' from 'missing')."""
    if rows:
        write_csv(path, rows, exact)
    else:
        write_text(path, ",".join(columns) + "\n")
