"""The closed loop for every case: predict → render → detect → triangulate → compare → report.

`run_case` does one case from file paths and indices only, so it runs the same in this process, in a local
process pool or on a Dask worker. Each stage leaves its outputs in the run folder and a stamp under
cases/<case>/stages/, written last: a re-run skips what is finished (render and detect are the costly stages),
and a killed run resumes. A failing case is reported in the run report and the other cases go on.
"""

from __future__ import annotations

import functools
import json
import os
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .compare import ModeResult
from .config import Config
from .errors import PipelineError, RunFolderError
from .predict import CaseResult

STAGES = ("predict", "render", "detect", "compare")


@dataclass
class CaseOutcome:
    """What one case produced; ok False with `error` when a stage failed (traceback in cases/<case>/error.txt)."""

    name: str
    ok: bool
    error: str = ""
    prediction: CaseResult | None = None
    modes: dict[str, ModeResult] = field(default_factory=dict)
    residuals_um: np.ndarray = field(default_factory=lambda: np.zeros(0))
    seconds: dict[str, float] = field(default_factory=dict)


def case_dir(run_dir: Path, config: Config, case_index: int) -> Path:
    return run_dir / "cases" / config.cases[case_index].name


def _stamp(folder: Path, stage: str, record: dict) -> None:
    from . import runfolder

    runfolder.write_text(folder / "stages" / f"{stage}.json", json.dumps(record, indent=2) + "\n")


def finished_stages(run_dir: Path, config: Config) -> dict[str, int]:
    """How many cases have finished each stage (read from the stamps; works for any executor)."""
    counts = dict.fromkeys(STAGES, 0)
    for i in range(len(config.cases)):
        stamps = case_dir(run_dir, config, i) / "stages"
        for stage in STAGES:
            if (stamps / f"{stage}.json").is_file():
                counts[stage] += 1
    return counts


def _load(config_path: str | Path) -> Config:
    from .config import load_config

    return load_config(config_path)


@functools.lru_cache(maxsize=4)
def _variant(requested: str) -> str:
    """The Mitsuba variant this process renders with (probed once per process)."""
    from .variant import choose_variant

    return choose_variant(requested).variant


def _stage_render(config: Config, ci: int, folder: Path, get_renderer) -> None:
    """Both exposures of a case; renders whose content hash matches are reused, and a render whose traced image
    is current but whose sensor changed only gets the new sensor. get_renderer: a render.LazyRenderer."""
    from . import render
    from .geometry import case_exposures

    variant = _variant(config.render.variant)
    for ei, exposure in enumerate(case_exposures(config, config.cases[ci])):
        render.update_exposure(folder / render.exposure_name(ei), config, ci, ei, exposure, variant,
                               config.render.roi, get_renderer)  # fmt: skip


def _table(rows: list[dict[str, object]]) -> dict[str, np.ndarray]:
    keys = ("target_id", "x_mm", "z_mm")
    if not rows:
        return {"target_id": np.zeros(0, dtype=int), "x_mm": np.zeros(0), "z_mm": np.zeros(0)}
    return {k: np.array([r[k] for r in rows], dtype=int if k == "target_id" else float) for k in keys}


def _read_table(path: Path) -> dict[str, np.ndarray]:
    import csv

    with open(path, newline="", encoding="utf-8") as fh:
        return _table([{k: (int(v) if k == "target_id" else float(v)) for k, v in r.items() if k in
                        ("target_id", "x_mm", "z_mm")} for r in csv.DictReader(fh)])  # fmt: skip


def observations(tables: list[dict[str, np.ndarray]]):
    """(ids (N,), film (N, 2, 2)) for the targets detected on both photos of a pair of detection tables."""
    a, b = tables
    ids = np.intersect1d(a["target_id"], b["target_id"])
    ia = {t: i for i, t in enumerate(a["target_id"])}
    ib = {t: i for i, t in enumerate(b["target_id"])}
    ka = np.array([ia[t] for t in ids], dtype=int)
    kb = np.array([ib[t] for t in ids], dtype=int)
    film = np.stack(
        [np.column_stack([a["x_mm"][ka], a["z_mm"][ka]]), np.column_stack([b["x_mm"][kb], b["z_mm"][kb]])], axis=1
    )
    return ids, film.reshape(len(ids), 2, 2)


class _Detector:
    """Detection of one case's images with the config's plate design and each camera's interior orientation."""

    def __init__(self, config: Config, ci: int):
        from . import detect, render
        from .geometry import build_test_object
        from .targets import plate_layout

        case = config.cases[ci]
        camera = config.camera(case.camera)
        self.film = render.film_geometry(camera, case.coverage_mm)
        self.layout = plate_layout(config.test_object)
        self.n_targets = len(build_test_object(config.test_object).target_id)
        self.intrinsics = detect.Intrinsics.of(camera, self.film)

    def detect(self, image: np.ndarray):
        """(ImageDetections, detections.csv rows, seconds)."""
        from . import detect

        t0 = time.perf_counter()
        result = detect.detect_image(image, self.layout, self.n_targets, intrinsics=self.intrinsics)
        return result, detect.detection_rows(result, self.film), time.perf_counter() - t0


def _image_repetitions(config: Config, ci: int, obs0, obj) -> int:
    """Image-mode repetitions for this case (config value, or enough for the target interval half-width)."""
    from .accuracy import intersection_covariance_m2
    from .compare import effective_dof, repetitions_for
    from .geometry import case_exposures, film_jacobian_mm_per_m

    cc = config.compare
    if cc.image_repetitions != "auto":
        return int(cc.image_repetitions)
    ids, _ = obs0
    if len(ids) == 0:
        return 1
    e1, e2 = case_exposures(config, config.cases[ci])
    pts = obj.points_m[ids]
    cov = intersection_covariance_m2([film_jacobian_mm_per_m(e1, pts), film_jacobian_mm_per_m(e2, pts)], 1.0)
    return repetitions_for(effective_dof(np.einsum("nii->ni", cov)), cc.target_halfwidth, cc.max_image_repetitions)


@functools.lru_cache(maxsize=1)
def _detector_hash() -> str:
    """sha256 of the code that turns an image into detections: cached tables are reused only for the same."""
    import hashlib

    here = Path(__file__).resolve().parent
    return hashlib.sha256(b"".join((here / n).read_bytes() for n in ("detect.py", "targets.py"))).hexdigest()


def _stage_detect(config: Config, ci: int, folder: Path, get_renderer) -> tuple[list, float]:
    """Detections of every repetition: repetition 0 on the rendered image.exr, the others on realisations
    (render.realisation_image: the rim pixels traced again and new sensor noise). Returns the observations
    (ids, film) per repetition and the seconds spent tracing realisations; tables are cached as
    detections[_repK].csv. get_renderer: a render.LazyRenderer, made only when a realisation is detected."""
    from . import detect, render, runfolder
    from .geometry import build_test_object

    obj = build_test_object(config.test_object)
    names = [render.exposure_name(ei) for ei in range(2)]
    detector = None
    tracing_s = 0.0

    def table(name: str, rep: int) -> dict[str, np.ndarray]:
        nonlocal detector, tracing_s
        exp = folder / name
        path = exp / ("detections.csv" if rep == 0 else f"detections_rep{rep}.csv")
        stamp = {"render": json.loads((exp / "render.json").read_text(encoding="utf-8"))["hash"],
                 "detect": _detector_hash()}  # fmt: skip
        key = exp / "stages" / f"{path.stem}.json"
        if path.is_file() and key.is_file() and json.loads(key.read_text(encoding="utf-8")) == stamp:
            return _read_table(path)
        detector = detector or _Detector(config, ci)
        if rep == 0:
            image = render.read_exr(exp / "image.exr")
        else:
            image, seconds = render.realisation_image(exp, config, ci, names.index(name), rep, get_renderer)
            tracing_s += seconds
        result, rows, seconds = detector.detect(image)
        detect.write_table(path, rows, detect.DETECTION_COLUMNS)
        if rep == 0:
            # the detect stage's precision against truth (as `pipeline detect` reports it), kept per exposure
            # so that the run's detect_summary.csv needs no second detection
            detect.write_table(exp / "rejections.csv", detect.rejection_rows(result), detect.REJECTION_COLUMNS)
            truth = detect.read_truth(exp / "truth.csv")
            precision = {"case": config.cases[ci].name, "exposure": name, "image": "image.exr",
                         "seconds": round(seconds, 3), "megapixels_per_s": image.size / 1e6 / seconds}  # fmt: skip
            if truth is not None:
                precision.update(detect.evaluate(result, truth, detector.film.pitch_mm * 1e3, detect.crlb_of(config)))
            precision["error"] = ""
            runfolder.write_text(exp / "precision.json", json.dumps(precision, indent=1) + "\n")
        runfolder.write_text(key, json.dumps(stamp) + "\n")
        return _table(rows)

    obs = [observations([table(n, 0) for n in names])]
    reps = 1 if config.render.sensor.is_identity else _image_repetitions(config, ci, obs[0], obj)
    obs.extend(observations([table(n, k) for n in names]) for k in range(1, reps))
    return obs, tracing_s


def run_case(config_path: str, case_index: int, run_dir: str, workers: int = 1) -> CaseOutcome:
    """Every stage of one case. Arguments are plain paths and numbers so that any executor can ship them."""
    from . import render
    from .geometry import build_test_object
    from .predict import case_seed, predict_case

    config = _load(config_path)
    case = config.cases[case_index]
    folder = case_dir(Path(run_dir), config, case_index)
    outcome = CaseOutcome(name=case.name, ok=False)
    stage = "predict"
    try:
        t0 = time.perf_counter()
        obj = build_test_object(config.test_object)
        outcome.prediction = predict_case(config, case, obj, case_seed(config, case_index), workers)
        _stamp(folder, "predict", {"seconds": time.perf_counter() - t0})
        get_renderer = render.LazyRenderer(config)  # one scene build for the renders and the realisations
        for stage in ("render", "detect", "compare"):
            t0 = time.perf_counter()
            extra = {}
            if stage == "render":
                _stage_render(config, case_index, folder, get_renderer)
            elif stage == "detect":
                obs, tracing_s = _stage_detect(config, case_index, folder, get_renderer)
                extra = {"realisation_tracing_seconds": tracing_s}
            else:
                _stage_compare(config, case_index, folder, obj, obs, outcome, workers)
            outcome.seconds[stage] = time.perf_counter() - t0
            _stamp(folder, stage, {"seconds": outcome.seconds[stage], **extra})
        outcome.ok = True
        (folder / "error.txt").unlink(missing_ok=True)  # from an earlier, failed attempt
    except Exception as exc:  # a failing case is reported; the others go on
        from . import runfolder

        outcome.error = f"{stage}: {type(exc).__name__}: {exc}".replace("\n", " ")
        runfolder.write_text(folder / "error.txt", f"stage {stage}\n" + traceback.format_exc())
    return outcome


def _stage_compare(config: Config, ci: int, folder: Path, obj, obs, outcome: CaseOutcome, workers: int) -> None:
    from . import compare, runfolder

    if len(obs[0][0]) < 2:
        raise PipelineError(f"case {config.cases[ci].name}: expected targets detected on both photos, found "
                            f"{len(obs[0][0])}; fix: check the renders and detections of this case")  # fmt: skip
    image = compare.evaluate(config, ci, obj, obs, "image", None, workers)
    sigma_hat_mm = image.sigma_image_um * 1e-3
    cc = config.compare
    seed = np.random.SeedSequence(cc.seed, spawn_key=(ci,))
    sigma_c = cc.comparator_sigma_um * 1e-3
    comp_obs = compare.comparator_observations(obs[0], sigma_c, cc.comparator_repetitions, seed)
    # the detector's own error adds to the comparator's in quadrature
    comparator = compare.evaluate(config, ci, obj, comp_obs, "comparator", float(np.hypot(sigma_c, sigma_hat_mm)),
                                  workers)  # fmt: skip
    outcome.modes = {"image": image, "comparator": comparator}
    ids = image.ids
    truth = obj.points_m[ids]
    outcome.residuals_um = image.film_errors_um
    rows = []
    for k, t in enumerate(ids):
        row = {"target_id": int(t), "plane": int(obj.plane[t])}
        for a, j in zip("XYZ", range(3)):
            row[f"{a}_m"] = float(truth[k, j])
        for a, j in zip("XYZ", range(3)):
            row[f"error_{a}_mm"] = float(image.errors_mm[k, j])
        rows.append(row)
    runfolder.write_csv(folder / "points.csv", rows)


def prepare_run_dir(config: Config, config_path: Path, out_dir: str | Path | None, overwrite: bool) -> Path:
    """A new folder, or an existing one of the same config to resume. A folder holding a run of another config
    is refused (unless overwrite), so no result is mixed with another's."""
    import shutil

    import yaml

    from . import runfolder

    if out_dir is not None:
        path = Path(out_dir)
        resolved = path / "config.resolved.yaml"
        if resolved.is_file() and not overwrite:
            old = yaml.safe_load(resolved.read_text(encoding="utf-8"))
            if old != config.resolved():
                raise RunFolderError(
                    f"{path}: the folder holds a run of another config; fix: choose another --out, or pass "
                    "--overwrite to replace it"
                )
            return path
        if path.is_dir() and overwrite:
            shutil.rmtree(path)
    return runfolder.prepare(out_dir, stem=f"run-{config_path.stem}", overwrite=overwrite)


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


def main(
    config_path: str | Path,
    out_dir: str | Path | None = None,
    workers: int = 1,
    scheduler: str | None = None,
    overwrite: bool = False,
    show_progress: bool = True,
) -> Path:
    """predict → render → detect → triangulate → compare → report for every case; returns the run folder."""
    from concurrent.futures import wait

    from . import runfolder

    config_path = Path(config_path)
    config = _load(config_path)
    run_dir = prepare_run_dir(config, config_path, out_dir, overwrite)
    runfolder.write_inputs(run_dir, config)
    _terminate_on_sigterm()
    executor, client = _executor(workers, scheduler)
    finished = False
    try:
        futures = [executor.submit(run_case, str(config_path.resolve()), i, str(run_dir.resolve()), 1)
                   for i in range(len(config.cases))]  # fmt: skip
        with runfolder.stage_bars(STAGES, len(config.cases), enabled=show_progress) as update:
            while True:
                done, pending = wait(futures, timeout=0.5)
                update(finished_stages(run_dir, config))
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
    failed = [o for o in outcomes if not o.ok]
    if failed and show_progress:
        for o in failed:
            print(f"case {o.name} failed: {o.error} (traceback in cases/{o.name}/error.txt)")
    return run_dir


def write_detect_summary(config: Config, run_dir: Path) -> None:
    """detect_summary.csv and detect_report.md of the run (the detect stage's precision per exposure against
    truth, from each exposure's precision.json), as `pipeline detect` writes them."""
    from . import detect, runfolder

    summary = []
    for ci in range(len(config.cases)):
        for path in sorted(case_dir(run_dir, config, ci).glob("*/precision.json")):
            summary.append(json.loads(path.read_text(encoding="utf-8")))
    if not summary:
        return
    columns: dict[str, None] = {}
    for row in summary:
        columns.update(dict.fromkeys(row))
    runfolder.write_csv(run_dir / "detect_summary.csv", [{c: row.get(c, "") for c in columns} for row in summary])
    blur, variance = detect.noise_model(config)
    report = detect.report_markdown(config, summary, blur, variance is not None)
    runfolder.write_text(run_dir / "detect_report.md", report)


def write_report(config: Config, run_dir: Path, outcomes: list[CaseOutcome]) -> None:
    """comparison.csv, figures/, report.md and the self-contained report.html."""
    from . import figures, report, runfolder
    from .geometry import build_test_object
    from .predict import comparison_rows

    rows = []
    for o in outcomes:
        row: dict[str, object] = {"case": o.name, "status": "ok" if o.ok else "failed"}
        if o.prediction is not None:
            row.update(comparison_rows([o.prediction])[0])
        for mode, prefix in (("image", ""), ("comparator", "comparator_")):
            if mode in o.modes:
                row.update(report.mode_columns(prefix, o.modes[mode]))
        row["error"] = o.error
        rows.append(row)
    runfolder.write_csv(run_dir / "comparison.csv", rows)
    write_detect_summary(config, run_dir)

    images: dict[str, bytes] = {}
    captions: list[tuple[str, str]] = []
    ok = [o for o in outcomes if o.ok]
    for mode in ("comparator", "image"):
        rs = [o for o in ok if mode in o.modes]
        if rs:
            v = [o.modes[mode].verdict for o in rs]
            name = f"ratio_{mode}.png"
            images[name] = figures.ratio_plot([o.name for o in rs], np.array([x.ratio for x in v]),
                                              np.array([x.lo for x in v]), np.array([x.hi for x in v]),
                                              f"{mode} mode: measured / covariance prediction")  # fmt: skip
            captions.append((name, f"Predicted against measured per case, {mode} mode, with the 95 % interval"))
    if ok:
        obj = build_test_object(config.test_object)
        o = max(ok, key=lambda x: x.modes["image"].n_points)
        m = o.modes["image"]
        name = f"error_vectors_case_{o.name}.png"
        images[name] = figures.error_vectors(obj.points_m[m.ids], m.errors_mm, obj.plane[m.ids],
                                             config.test_object.planes_y_m, f"case {o.name}, image mode")  # fmt: skip
        captions.append((name, f"Triangulation errors over the three planes, case {o.name} (image mode)"))
        res = np.concatenate([x.residuals_um for x in ok])
        sig = float(np.sqrt(np.mean(res**2))) if res.size else 1.0
        images["image_residuals.png"] = figures.residual_histogram(res, sig, "image residuals, all cases")
        captions.append(("image_residuals.png", "Histogram of image residuals (detected − true), all cases"))
    for name, data in images.items():
        runfolder.write_bytes(run_dir / "figures" / name, data)
    md = report.run_markdown(config, outcomes, captions)
    runfolder.write_text(run_dir / "report.md", md)
    runfolder.write_text(run_dir / "report.html", report.markdown_to_html(md, images, f"{config.name}: report"))
