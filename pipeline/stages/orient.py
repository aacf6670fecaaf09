"""Orient stage: a case with `orientation: photos` oriented from its own photographs -- relative orientation of
the pair from the first repetition's image-mode detections, absolute orientation by the 7-parameter similarity to
the (noisy) control, Hallert's separate plan and height adjustments -- and judged at the check points
(compare/orientation.py), in image mode and, oriented again from each comparator draw, in comparator mode.
Thin: I/O and calls. Writes cases/<case>/check_points.csv and orientation.json; the run stamps
stages/orient.json with the key of its inputs (the detections, the orientation block, the test object, the
camera, the comparator's sigma, draws and seed, and the code), and a re-run with the same key reads the files
back instead of orienting again.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import runfolder
from ..camera.exposure import case_exposures
from ..compare.modes import comparator_observations
from ..compare.orientation import OrientationSummary, comparator_orientation, evaluate_orientation
from ..config import Config
from ..errors import PipelineError
from ..imaging.render import cache
from .keyed_stage import current, run_alone
from .observations import observations, read_table

# the code whose change can change check_points.csv or orientation.json
ORIENT_SOURCES = ("adjustment/*.py", "accuracy/hallert.py", "compare/orientation.py", "compare/statistics.py",
                  "compare/modes.py",
                  "testfield/control.py", "config_orientation.py", "camera/*.py", "stages/orient.py",
                  "stages/observations.py")  # fmt: skip
_TEXT_COLUMNS = ("role",)
_INT_COLUMNS = ("target_id",)


@dataclass(frozen=True)
class OrientedCase:
    """What the orient stage left for the report, as read back from its files: summary (orientation.json) and
    points, check_points.csv as columns (target_id (N,) int, role (N,) str, every other column (N,) float, NaN
    where the cell is empty)."""

    summary: OrientationSummary
    points: dict[str, np.ndarray]

    @property
    def check(self) -> np.ndarray:
        """(N,) bool: the check points."""
        return self.points["role"] == "check"


def input_key(config: Config, ci: int, folder: Path) -> str:
    """sha256 of everything the stage's files depend on."""
    case = config.cases[ci]
    detections = [
        hashlib.sha256((folder / cache.exposure_name(ei) / runfolder.DETECTIONS_CSV).read_bytes()).hexdigest()
        for ei in range(2)
    ]
    payload = {
        "detections": detections,
        "orientation": case.orientation.model_dump(mode="json"),
        "test_object": config.test_object.model_dump(mode="json"),
        "camera": config.camera(case.camera).model_dump(mode="json"),
        "coverage_mm": case.coverage_mm,
        "comparator": [config.compare.comparator_sigma_um, config.compare.comparator_repetitions, config.compare.seed],
        "code": cache.code_hash(ORIENT_SOURCES),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def _cell(column: str, text: str):
    if column in _TEXT_COLUMNS:
        return text
    if column in _INT_COLUMNS:
        return int(text)
    return float(text) if text != "" else math.nan


def read_oriented(folder: Path) -> OrientedCase:
    """The stage's files of one case folder, read back."""
    summary = OrientationSummary.from_dict(json.loads((folder / runfolder.ORIENTATION_JSON).read_text("utf-8")))
    with open(folder / runfolder.CHECK_POINTS_CSV, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    columns = list(rows[0]) if rows else []
    points = {c: np.array([_cell(c, r[c]) for r in rows]) for c in columns}
    return OrientedCase(summary=summary, points=points)


def orient_case(config: Config, ci: int, folder: Path, obj, overwrite: bool = False) -> tuple[OrientedCase, dict]:
    """Orient case ci from its first repetition's detections.csv of both exposures unless the stamp's key says its
    files are current (or overwrite). The files, not a fresh detection's rows in memory: those have more digits
    than detections.csv keeps, and a fresh run, a re-run and a resume must orient on the same numbers. obj: the
    test object. Returns the files read back and the stamp's extra fields (key, reused)."""
    tables = [folder / cache.exposure_name(ei) / runfolder.DETECTIONS_CSV for ei in range(2)]
    if not all(t.is_file() for t in tables):
        raise PipelineError(
            f"case {config.cases[ci].name}: expected the detections of both photos ({tables[0].parent.name}/ and "
            f"{tables[1].parent.name}/ under {folder}), found {'no case folder' if not folder.is_dir() else 'none'}; "
            "fix: run `python -m pipeline run` (or render and detect) on this folder first"
        )
    key = input_key(config, ci, folder)
    files = (folder / runfolder.CHECK_POINTS_CSV, folder / runfolder.ORIENTATION_JSON)
    if current(folder, "orient", key, files, overwrite):
        return read_oriented(folder), {"key": key, "reused": True}
    case = config.cases[ci]
    ids, film, cov = observations([read_table(t) for t in tables])
    e1, e2 = case_exposures(config, case)
    what = f"case {case.name}"
    rows, summary = evaluate_orientation(ids, film, cov, e1.camera, e2.camera, obj.points_m[ids],
                                         len(obj.points_m), case.orientation, what)  # fmt: skip
    # comparator mode: the known-orientation comparator's draws (compare stage), each oriented again
    cc = config.compare
    sigma_mm = cc.comparator_sigma_um * 1e-3
    draws = comparator_observations((ids, film, cov), sigma_mm, cc.comparator_repetitions,
                                    np.random.SeedSequence(cc.seed, spawn_key=(ci,)))  # fmt: skip
    cov_draw = cov + sigma_mm**2 * np.eye(2)
    comparator = comparator_orientation(ids, [f for _, f in draws], [cov_draw] * len(draws), e1.camera, e2.camera,
                                        obj.points_m[ids], len(obj.points_m), case.orientation,
                                        cc.comparator_sigma_um, what)  # fmt: skip
    summary = dataclasses.replace(summary, comparator=comparator)
    runfolder.write_csv(files[0], rows)
    runfolder.write_text(files[1], json.dumps(dataclasses.asdict(summary), indent=1) + "\n")
    return read_oriented(folder), {"key": key, "reused": False}


def main(config: Config, run_dir: Path, overwrite: bool = False, *, cases: list[str] | None = None,
         show_progress: bool = True) -> Path:  # fmt: skip
    """Orient every case with `orientation: photos` of a run folder from its detections (`pipeline run` or
    `pipeline detect` first) and stamp it; cases whose stamp's key is current are read back unless overwrite. A
    case that fails is reported and the others go on; then CasesFailed lists the failures. Returns the
    folder. (`pipeline run` does the same per case between detect and compare, and reports it.)"""

    def one(ci: int, folder: Path, obj, advance) -> dict:
        extra = orient_case(config, ci, folder, obj, overwrite)[1]
        advance(config.cases[ci].name)
        return extra

    return run_alone(config, run_dir, "orient", lambda c: c.orientation.from_photos, one, lambda c: 1, cases,
                     show_progress)  # fmt: skip
