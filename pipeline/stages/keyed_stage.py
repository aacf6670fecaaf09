"""What the stages that follow detect on their own cases share (orient, adjust): files stamped with the key of
their inputs, read back while the key holds, and the stage run alone over a run folder's cases, each failure
reported while the others go on. Thin: I/O."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from .. import runfolder
from ..config import CaseConfig, Config
from ..errors import CasesFailed, PipelineError
from ..testfield.grid import build_test_object


def stamp_path(folder: Path, stage: str) -> Path:
    return folder / runfolder.STAGES_DIR / f"{stage}.json"


def current(folder: Path, stage: str, key: str, files: tuple[Path, ...], overwrite: bool) -> bool:
    """True when the stage's stamp carries `key` and all its files exist (they are read back, not redone);
    otherwise the files are removed, so that an earlier attempt's files cannot outlive a failure of this one."""
    path = stamp_path(folder, stage)
    if not overwrite and path.is_file() and all(f.is_file() for f in files):
        if json.loads(path.read_text(encoding="utf-8")).get("key") == key:
            return True
    for f in files:
        f.unlink(missing_ok=True)
    return False


def run_alone(config: Config, run_dir: Path, stage: str, wanted: Callable[[CaseConfig], bool],
              run_case: Callable[[int, Path, object, Callable[[str], None]], dict], steps: Callable[[CaseConfig], int],
              cases: list[str] | None, show_progress: bool) -> Path:  # fmt: skip
    """The stage over every case of the config it applies to (`wanted`), or those named in `cases`: run_case(ci,
    folder, test object, advance) -> the stamp's extra fields (key, reused); each case stamped, a progress bar of
    steps(case) per case. A case that fails is reported and the others go on; then CasesFailed lists the
    failures. Returns the folder."""
    run_dir = Path(run_dir)
    names = [c.name for c in config.cases]
    unknown = sorted(set(cases or ()) - set(names))
    if unknown:
        raise PipelineError(f"--case: expected case names of the config {names}, found {unknown}; fix: correct them")
    obj = build_test_object(config.test_object)
    failed = []
    for ci, case in enumerate(config.cases):
        if not wanted(case) or (cases is not None and case.name not in cases):
            continue
        folder = run_dir / runfolder.CASES_DIR / case.name
        t0 = time.perf_counter()
        with runfolder.progress_bar(f"{stage} {case.name}", total=steps(case), enabled=show_progress) as advance:
            try:
                extra = run_case(ci, folder, obj, advance)
            except PipelineError as exc:  # a case not detected yet, or one that cannot be done
                failed.append(f"{case.name}: {type(exc).__name__}: {exc}")
                continue
        record = {"seconds": time.perf_counter() - t0, **extra}
        runfolder.write_text(stamp_path(folder, stage), json.dumps(record) + "\n")
        if show_progress:
            print(f"case {case.name}: {'read back' if extra['reused'] else stage + ' done'}")
    if failed:  # the other cases are done and on disk
        raise CasesFailed(stage, failed)
    return run_dir
