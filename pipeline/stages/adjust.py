"""Adjust stage: a case with an `adjustment:` block (a strip or ring of N >= 2 photos) adjusted from its photos'
detections -- each model relatively oriented, its derived image coordinates, the simultaneous adjustment in every
approach and weighting case, and a bundle on the original coordinates -- in image mode and over seeded comparator draws,
each judged at the check points (compare/block_evaluation.py). Thin: I/O and calls. Writes cases/<case>/adjustment.csv,
adjustment_repetitions.csv, adjustment_points.csv and adjustment.json; the run stamps stages/adjust.json with the key of
its inputs (the detections, the adjustment block, the test object, the camera, the comparator's sigma and seed, and the
code), and a re-run with the same key reads the files back."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from .. import runfolder
from ..camera.exposure import case_exposures
from ..compare.block_evaluation import BlockEvaluation, evaluate_block
from ..compare.block_realisation import Measurements
from ..config import Config
from ..config_adjustment import AdjustmentConfig
from ..errors import PipelineError
from ..imaging.render import cache
from .keyed_stage import current, run_alone
from .observations import film_covariance, read_table

# the code whose change can change the stage's files
ADJUST_SOURCES = ("adjustment/*.py", "compare/block_*.py", "testfield/control.py", "config_adjustment.py",
                  "config_orientation.py", "camera/*.py", "stages/adjust.py", "stages/observations.py")  # fmt: skip


@dataclass(frozen=True)
class AdjustedCase:
    """What the adjust stage left for the report, read back: rows (adjustment.csv), points
    (adjustment_points.csv), summary (adjustment.json); cells as text."""

    rows: list[dict]
    points: list[dict]
    summary: dict


def _tables(config: Config, ci: int, folder: Path) -> list[Path]:
    return [folder / cache.exposure_name(ei) / runfolder.DETECTIONS_CSV for ei in range(len(config.cases[ci].stations))]


def input_key(config: Config, ci: int, folder: Path) -> str:
    """sha256 of everything the stage's files depend on."""
    case = config.cases[ci]
    payload = {
        "detections": [hashlib.sha256(t.read_bytes()).hexdigest() for t in _tables(config, ci, folder)],
        "adjustment": case.adjustment.model_dump(mode="json"),
        "stations": [s.model_dump(mode="json") for s in case.stations],
        "test_object": config.test_object.model_dump(mode="json"),
        "camera": config.camera(case.camera).model_dump(mode="json"),
        "comparator": [config.compare.comparator_sigma_um, config.compare.seed],
        "code": cache.code_hash(ADJUST_SOURCES),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def measurements(tables: list[dict[str, np.ndarray]], where: str) -> Measurements:
    """Every photo's detections stacked (photo k = tables[k]), with the detector's covariances."""
    photo = np.concatenate([np.full(len(t["target_id"]), k) for k, t in enumerate(tables)])
    target = np.concatenate([t["target_id"] for t in tables])
    film = np.concatenate([np.column_stack([t["x_mm"], t["z_mm"]]) for t in tables]).reshape(-1, 2)
    cov = np.concatenate([film_covariance(t, np.arange(len(t["target_id"]))) for t in tables]).reshape(-1, 2, 2)
    if not np.all(np.isfinite(cov)):
        raise PipelineError(
            f"{where}: expected detections.csv with the detector's film sigmas (sigma_x_um, sigma_z_um, rho_xz), "
            "found empty cells; fix: detect again with this version (`python -m pipeline run` redoes it)"
        )
    return Measurements(photo.astype(int), target.astype(int), film, cov)


def evaluate_case(config: Config, ci: int, folder: Path, obj, settings: AdjustmentConfig, seed: int,
                  progress=None) -> tuple[Measurements, BlockEvaluation]:  # fmt: skip
    """Case ci's photos' detections.csv (under its folder) through every adjustment of `settings`, with the comparator
    draws seeded by `seed`. Returns the measurements and the evaluation."""
    case = config.cases[ci]
    where = f"case {case.name}"
    meas = measurements([read_table(t) for t in _tables(config, ci, folder)], where)
    cameras = [e.camera for e in case_exposures(config, case)]
    try:
        # one BLAS thread: a multi-threaded matrix product sums in an order that depends on the thread count (the
        # last digits of adjustment.csv differed between a run's worker and a process with two threads)
        with threadpool_limits(limits=1, user_api="blas"):
            ev = evaluate_block(meas, cameras, obj.points_m, settings, config.compare.comparator_sigma_um, seed,
                                progress)  # fmt: skip
    except PipelineError as exc:
        raise type(exc)(f"{where}: {exc}") from exc
    return meas, ev


def read_adjusted(folder: Path) -> AdjustedCase:
    return AdjustedCase(runfolder.read_csv(folder / runfolder.ADJUSTMENT_CSV),
                        runfolder.read_csv(folder / runfolder.ADJUSTMENT_POINTS_CSV),
                        json.loads((folder / runfolder.ADJUSTMENT_JSON).read_text(encoding="utf-8")))  # fmt: skip


def adjust_case(config: Config, ci: int, folder: Path, obj, overwrite: bool = False,
                progress=None) -> tuple[AdjustedCase, dict]:  # fmt: skip
    """Adjust case ci from its photos' detections.csv unless the stamp's key says its files are current (or
    overwrite). The files, not a fresh detection's rows in memory, so that a fresh run, a re-run and a resume
    adjust the same numbers. obj: the test object; progress(done, total) per repetition. Returns the files read
    back and the stamp's extra fields (key, reused)."""
    case = config.cases[ci]
    tables = _tables(config, ci, folder)
    missing = [t.parent.name for t in tables if not t.is_file()]
    if missing:
        raise PipelineError(
            f"case {case.name}: expected the detections of all {len(tables)} photos under {folder}, found none for "
            f"{missing}; fix: run `python -m pipeline run` (or render and detect) on this folder first"
        )
    key = input_key(config, ci, folder)
    files = (folder / runfolder.ADJUSTMENT_CSV, folder / runfolder.ADJUSTMENT_REPETITIONS_CSV,
             folder / runfolder.ADJUSTMENT_POINTS_CSV, folder / runfolder.ADJUSTMENT_JSON)  # fmt: skip
    if current(folder, "adjust", key, files, overwrite):
        return read_adjusted(folder), {"key": key, "reused": True}
    seed = int(np.random.SeedSequence(config.compare.seed, spawn_key=(ci, 2)).generate_state(1)[0])
    meas, ev = evaluate_case(config, ci, folder, obj, case.adjustment, seed, progress)
    summary = {
        "case": case.name,
        "n_photos": len(case.stations),
        "models": [list(p) for p in ev.pairs],
        "n_detected_per_photo": [int(np.sum(meas.photo == k)) for k in range(len(case.stations))],
        "control_ids": ev.control_ids.tolist(),
        "check_ids": ev.check_ids.tolist(),
        "repetitions": case.adjustment.repetitions,
        "comparator_sigma_um": config.compare.comparator_sigma_um,
        "power_variance_ratio": case.adjustment.power_variance_ratio,
        "projector_sigma_mrad": case.adjustment.projector_sigma_mrad,
        "model_measurements": case.adjustment.model_measurements,
    }  # no timings: the same inputs give the same bytes (the stamp has the seconds)
    # exactly: a rendered camera's film variances are ~1e-6 um^2, below write_csv's fixed 6 decimals
    runfolder.write_csv(files[0], ev.rows, exact=True)
    runfolder.write_csv(files[1], ev.repetitions, exact=True)
    runfolder.write_csv(files[2], ev.points, exact=True)
    runfolder.write_text(files[3], json.dumps(summary, indent=1) + "\n")
    return read_adjusted(folder), {"key": key, "reused": False}


def main(config: Config, run_dir: Path, overwrite: bool = False, *, cases: list[str] | None = None,
         show_progress: bool = True) -> Path:  # fmt: skip
    """Adjust every case with an `adjustment:` block of a run folder from its detections (`pipeline run` or
    `pipeline detect` first) and stamp it; cases whose stamp's key is current are read back unless overwrite. A
    case that fails is reported and the others go on; then CasesFailed lists the failures. Returns the folder."""

    def one(ci: int, folder: Path, obj, advance) -> dict:
        return adjust_case(config, ci, folder, obj, overwrite, lambda done, total: advance(f"{done}/{total}"))[1]

    return run_alone(config, run_dir, "adjust", lambda c: c.adjustment is not None, one,
                     lambda c: 1 + c.adjustment.repetitions, cases, show_progress)  # fmt: skip
