"""Run stage: the closed loop for every case (stages/case.py), in local processes or on a Dask cluster, then
the run's report: comparison.csv, report.md, report.html with figures, detect_summary.csv."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import yaml

from .. import runfolder
from ..accuracy.prediction import comparison_rows
from ..config import Config
from ..detect.bound import noise_model
from ..detect.precision import report_markdown
from ..errors import PipelineError, RunFolderError
from ..report.adjustment import adjustment_columns
from ..report.closed_loop import mode_columns
from ..report.orientation import orientation_columns
from .case import CaseOutcome, case_dir, run_case, run_progress, stages_of
from .report import write_run_report


def prepare_run_dir(config: Config, path: Path, overwrite: bool) -> Path:
    """A new folder, or an existing one of the same config to resume. A folder holding a run of another config
    is refused (unless overwrite), so no result is mixed with another's."""
    path = Path(path)
    resolved = path / runfolder.CONFIG_RESOLVED
    if resolved.is_file() and not overwrite:
        old = yaml.safe_load(resolved.read_text(encoding="utf-8"))
        if old != config.resolved():
            raise RunFolderError(
                f"{path}: the folder holds a run of another config; fix: choose another --out, or pass "
                "--overwrite to replace it"
            )
        return path
    if path.is_dir() and overwrite:
        runfolder.check_removable(path)
        runfolder.check_unlocked(path)  # never delete a folder another run is writing
        shutil.rmtree(path)
    return runfolder.prepare(path, overwrite=overwrite)


def _executor(workers: int, scheduler: str | None):
    """A concurrent.futures-style executor: Dask distributed at `scheduler`, else local processes."""
    if scheduler:
        try:
            from distributed import Client
        except ImportError as exc:
            raise PipelineError("--scheduler: expected dask.distributed, found it missing; fix: pip install "
                                "'dask[distributed]'") from exc  # fmt: skip
        client = Client(scheduler, timeout="20s")
        return client.get_executor(pure=False), client
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    # spawn, not fork: Dr.Jit and OpenMP-style thread pools do not survive a fork of a process that used them
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_watch_parent, initargs=(os.getpid(),))  # fmt: skip
    return pool, None


def _watch_parent(parent_pid: int, period_s: float = 1.0) -> None:
    """Worker initializer: exit when the run that started this worker is gone. A killed `pipeline run` (SIGKILL,
    or SIGTERM before its handler could shut the pool down) would otherwise leave its workers rendering on."""
    import threading

    def watch() -> None:
        while True:
            time.sleep(period_s)
            if os.getppid() != parent_pid:
                os._exit(143)

    threading.Thread(target=watch, name="watch-parent", daemon=True).start()


def _terminate_workers(executor) -> None:
    """Cancel the cases not started and stop a local process pool's running workers now (Python >= 3.14 has a
    method for it; before, the pool's process table, which shutdown clears, is the only handle). Interpreter
    exit would otherwise wait for their cases to finish."""
    from concurrent.futures import ProcessPoolExecutor

    if not isinstance(executor, ProcessPoolExecutor):  # a Dask executor: its cluster owns the workers
        executor.shutdown(wait=False)
        return
    if hasattr(executor, "terminate_workers"):
        executor.terminate_workers()
        return
    processes = list((getattr(executor, "_processes", None) or {}).values())
    executor.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()


def _terminate_on_sigterm() -> None:
    """SIGTERM becomes SystemExit in the main thread, so that main's `finally` cancels the cases not started."""
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():

        def stop(signum, frame):
            raise SystemExit(128 + signum)

        signal.signal(signal.SIGTERM, stop)


def main(config: Config, run_dir: Path, overwrite: bool = False, *, workers: int = 1, scheduler: str | None = None,
         show_progress: bool = True) -> Path:  # fmt: skip
    """predict → render → detect → triangulate → compare → report for every case; returns the run folder. The
    folder is locked while the run lasts (runfolder.locked): a second run on it is refused."""
    run_dir = prepare_run_dir(config, run_dir, overwrite)
    with runfolder.locked(run_dir):
        return _run_locked(config, run_dir, workers, scheduler, show_progress)


def _run_locked(config: Config, run_dir: Path, workers: int, scheduler: str | None, show_progress: bool) -> Path:
    from concurrent.futures import wait

    runfolder.write_inputs(run_dir, config)
    _terminate_on_sigterm()
    executor, client = _executor(workers, scheduler)
    finished = False
    try:
        futures = [executor.submit(run_case, config, i, str(run_dir.resolve()), 1)
                   for i in range(len(config.cases))]  # fmt: skip
        with runfolder.stage_bars(stages_of(config), len(config.cases), enabled=show_progress) as update:
            while True:
                done, pending = wait(futures, timeout=0.5)
                update(run_progress(run_dir, config))
                if not pending:
                    break
        outcomes = [f.result() for f in futures]
        finished = True
    finally:
        # interrupted: drop the cases not started and do not wait for the running ones (local workers exit
        # by themselves once this process is gone, `_watch_parent`); what finished stays on disk for a resume
        if finished:
            executor.shutdown(wait=True)
        else:
            _terminate_workers(executor)
        if client is not None:
            client.close()
    write_report(config, run_dir, outcomes)
    return run_dir


def failed_cases(run_dir: Path) -> list[str]:
    """Lines "case: error (traceback in ...)" for the cases of the run in `run_dir` that failed (comparison.csv)."""
    return [f"{row['case']}: {row['error']} (traceback in {runfolder.CASES_DIR}/{row['case']}/{runfolder.ERROR_TXT})"
            for row in runfolder.read_csv(run_dir / runfolder.COMPARISON_CSV) if row["status"] != "ok"]  # fmt: skip


def write_detect_summary(config: Config, run_dir: Path) -> None:
    """detect_summary.csv and detect_report.md of the run (the detect stage's precision per exposure against
    truth, from each exposure's precision.json), as `pipeline detect` writes them."""
    summary = []
    for ci in range(len(config.cases)):
        for path in sorted(case_dir(run_dir, config, ci).glob("*/precision.json")):
            summary.append(json.loads(path.read_text(encoding="utf-8")))
    if not summary:
        return
    columns: dict[str, None] = {}
    for row in summary:
        columns.update(dict.fromkeys(row))
    runfolder.write_csv(
        run_dir / runfolder.DETECT_SUMMARY_CSV, [{c: row.get(c, "") for c in columns} for row in summary]
    )
    blur, variance = noise_model(config)
    report = report_markdown(config, summary, blur, variance is not None)
    runfolder.write_text(run_dir / runfolder.DETECT_REPORT_MD, report)


def write_report(config: Config, run_dir: Path, outcomes: list[CaseOutcome]) -> None:
    """comparison.csv, detect_summary.csv, and the report: figures/, report.md, report.html (stages/report.py)."""
    rows = []
    for o in outcomes:
        row: dict[str, object] = {"case": o.name, "status": "ok" if o.ok else "failed"}
        if o.prediction is not None:
            row.update(comparison_rows([o.prediction])[0])
        for mode, prefix in (("image", ""), ("comparator", "comparator_")):
            if mode in o.modes:
                row.update(mode_columns(prefix, o.modes[mode]))
        if o.orientation is not None:  # only cases oriented from their photos: other configs' files as before
            row.update(orientation_columns(o.orientation.summary))
        if o.adjustment is not None:
            row["camera"] = next(c.camera for c in config.cases if c.name == o.name)
            row.update(adjustment_columns(o.adjustment.rows, o.adjustment.summary))
        if o.prediction is not None and o.prediction.measurable is not None and o.n_detected_per_plane is not None:
            for k, (m, d) in enumerate(zip(o.prediction.measurable.n_per_plane, o.n_detected_per_plane), start=1):
                row[f"n_measurable_plane{k}"], row[f"n_detected_plane{k}"] = int(m), int(d)
        row["error"] = o.error
        rows.append(row)
    runfolder.write_csv(run_dir / runfolder.COMPARISON_CSV, rows)
    write_detect_summary(config, run_dir)
    write_run_report(config, run_dir, outcomes)
