"""One case of the closed loop: predict → render → detect → (orient) → triangulate → compare, from plain arguments
so that it runs the same in this process, in a local process pool or on a Dask worker. A case oriented from its
photos (`orientation: photos`) has the orient stage (stages/orient.py) between detect and compare; a strip or ring
(an `adjustment:` block) is rendered and detected, then adjusted (stages/adjust.py) instead of triangulated. Each stage
leaves its outputs in the run folder and a stamp under cases/<case>/stages/, written last: a re-run skips what is
finished (render and detect are the costly stages, orient when its inputs' key is unchanged), and a killed run
resumes. A failing case is reported and the others go on.
"""

from __future__ import annotations

import csv
import functools
import json
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import runfolder
from ..accuracy.covariance import intersection_covariance_m2
from ..accuracy.prediction import CaseResult, case_seed, predict_case
from ..camera.exposure import case_exposures
from ..compare import modes
from ..compare.modes import ModeResult
from ..compare.statistics import effective_dof, repetitions_for
from ..config import CaseConfig, Config
from ..detect.bound import crlb_of
from ..detect.detector import detect_image
from ..detect.precision import evaluate
from ..detect.table import DETECTION_COLUMNS, REJECTION_COLUMNS, detection_rows, read_truth, rejection_rows
from ..errors import PipelineError
from ..imaging.exr import read_exr
from ..imaging.render import cache
from ..imaging.variant import choose_variant
from ..testfield.grid import build_test_object
from ..testfield.plates import plate_layout
from ..testfield.visibility import REASONS
from . import adjust, orient
from .adjust import AdjustedCase
from .observations import observations, read_table
from .orient import OrientedCase

STAGES = ("predict", "render", "detect", "compare")
ORIENT_STAGE = "orient"
ADJUST_STAGE = "adjust"


def stages_of(config: Config) -> tuple[str, ...]:
    """The stages of this config's run: orient among them only when a case is oriented from its photos, adjust
    only when a case is a strip or ring (an `adjustment:` block)."""
    extra = tuple(stage for stage, wanted in ((ORIENT_STAGE, any(c.orientation.from_photos for c in config.cases)),
                                              (ADJUST_STAGE, any(c.adjustment is not None for c in config.cases)))
                  if wanted)  # fmt: skip
    return (*STAGES[:3], *extra, *STAGES[3:])


def _stamp_of(case: CaseConfig, stage: str) -> str:
    """The stamp that says a case is past `stage`: a stage the case does not have is passed with the one before
    it (a stereo case has no adjust stage, a strip or ring no orient or compare stage)."""
    if case.adjustment is not None:
        return {ORIENT_STAGE: "detect", "compare": ADJUST_STAGE}.get(stage, stage)
    if stage == ADJUST_STAGE or (stage == ORIENT_STAGE and not case.orientation.from_photos):
        return ORIENT_STAGE if case.orientation.from_photos else "detect"
    return stage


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
    n_detected_per_plane: np.ndarray | None = None  # (P,) targets detected on both photos (first repetition)
    count_differences: list[tuple[int, str]] = field(default_factory=list)  # (target_id, why) predicted != found
    orientation: OrientedCase | None = None  # orientation from the photos: check points and summary
    adjustment: AdjustedCase | None = None  # a strip or ring: adjustment.csv and adjustment.json


def case_dir(run_dir: Path, config: Config, case_index: int) -> Path:
    return run_dir / "cases" / config.cases[case_index].name


def _stamp(folder: Path, stage: str, record: dict) -> None:
    runfolder.write_text(folder / "stages" / f"{stage}.json", json.dumps(record, indent=2) + "\n")


def run_progress(run_dir: Path, config: Config) -> runfolder.RunProgress:
    """Where a run stands, read from the stamps (works for any executor): cases per finished stage, and the
    image-mode photographs detected against those to come. A case with known orientation has nothing to orient:
    it counts as oriented once detected (_stamp_of)."""
    stages = stages_of(config)
    counts = dict.fromkeys(stages, 0)
    done, repetitions, photos = 0, [], []
    for i, case in enumerate(config.cases):
        folder = case_dir(run_dir, config, i)
        stamps = folder / runfolder.STAGES_DIR
        for stage in stages:
            if (stamps / f"{_stamp_of(case, stage)}.json").is_file():
                counts[stage] += 1
        repetitions.append(1 if case.adjustment is not None else _decided_repetitions(config, stamps))
        photos.append(len(case.stations))
        done += sum(len(list((folder / cache.exposure_name(ei) / runfolder.STAGES_DIR).glob("detections*.json")))
                    for ei in range(len(case.stations)))  # fmt: skip
    total = None if None in repetitions else sum(n * r for n, r in zip(photos, repetitions))
    return runfolder.RunProgress(counts, done, total, tuple(repetitions))


def _decided_repetitions(config: Config, stamps: Path) -> int | None:
    """The case's image-mode repetitions: the config's number, or the one `image_repetitions: auto` chose once
    the first pair was detected (None before)."""
    if config.render.sensor.is_identity:
        return 1
    if config.compare.image_repetitions != "auto":
        return int(config.compare.image_repetitions)
    path = stamps / runfolder.REPETITIONS_JSON
    return int(json.loads(path.read_text(encoding="utf-8"))["image_repetitions"]) if path.is_file() else None


@functools.lru_cache(maxsize=4)
def _variant(requested: str) -> str:
    """The Mitsuba variant this process renders with (probed once per process)."""
    return choose_variant(requested).variant


def _stage_render(config: Config, ci: int, folder: Path, get_renderer) -> None:
    """Both exposures of a case; renders whose content hash matches are reused, and a render whose traced image
    is current but whose sensor changed only gets the new sensor. get_renderer: a cache.LazyRenderer."""
    variant = _variant(config.render.variant)
    for ei, exposure in enumerate(case_exposures(config, config.cases[ci])):
        cache.update_exposure(folder / cache.exposure_name(ei), config, ci, ei, exposure, variant,
                              config.render.roi, get_renderer)  # fmt: skip


class _Detector:
    """Detection of one case's images with the config's plate design and each camera's interior orientation."""

    def __init__(self, config: Config, ci: int):
        self.cameras = [e.camera for e in case_exposures(config, config.cases[ci])]
        self.layout = plate_layout(config.test_object)
        self.n_targets = len(build_test_object(config.test_object).target_id)

    def detect(self, image: np.ndarray, exposure_index: int):
        """(ImageDetections, detections.csv rows, seconds) of one photo of the case."""
        camera = self.cameras[exposure_index]
        t0 = time.perf_counter()
        result = detect_image(image, self.layout, self.n_targets, camera=camera)
        return result, detection_rows(result, camera), time.perf_counter() - t0


def image_repetitions(config: Config, ci: int, obs0, obj) -> int:
    """Image-mode repetitions for this case (config value, or enough for the target interval half-width)."""
    cc = config.compare
    if cc.image_repetitions != "auto":
        return int(cc.image_repetitions)
    ids, _, cov_film = obs0
    if len(ids) == 0:
        return 1
    e1, e2 = case_exposures(config, config.cases[ci])
    pts = obj.points_m[ids]
    cov = intersection_covariance_m2([e1.film_jacobian_mm_per_m(pts), e2.film_jacobian_mm_per_m(pts)], 1.0)
    # with the detector's covariances image mode predicts at them (chi-square); without, at sigma-hat from one
    # y-parallax residual per point and repetition (F(nu, nu_sigma))
    nu_sigma_one = None if np.all(np.isfinite(cov_film)) else float(len(ids))
    return repetitions_for(effective_dof(np.einsum("nii->ni", cov)), cc.target_halfwidth, cc.max_image_repetitions,
                           nu_sigma_one=nu_sigma_one)  # fmt: skip


@functools.lru_cache(maxsize=1)
def _detector_hash() -> str:
    """sha256 of the code that turns an image into detections: cached tables are reused only for the same."""
    return cache.code_hash(("detect/*.py", "camera/*.py", "testfield/plates.py"))


def _stage_detect(config: Config, ci: int, folder: Path, get_renderer) -> tuple[list, float]:
    """Detections of every repetition: repetition 0 on the rendered image.exr, the others on realisations
    (render.realisation_image: the rim pixels traced again and new sensor noise). Returns the observations
    (ids, film) per repetition and the seconds spent tracing realisations; tables are cached as
    detections[_repK].csv. get_renderer: a render.LazyRenderer, made only when a realisation is detected."""
    obj = build_test_object(config.test_object)
    names = [cache.exposure_name(ei) for ei in range(len(config.cases[ci].stations))]
    detector = None
    tracing_s = 0.0

    def table(name: str, rep: int) -> dict[str, np.ndarray]:
        nonlocal detector, tracing_s
        exp = folder / name
        path = exp / runfolder.realisation_detections_csv(rep)
        record = json.loads((exp / runfolder.RENDER_JSON).read_text(encoding="utf-8"))
        stamp = {"render": record["hash"], "detect": _detector_hash(), "table": runfolder.DETECTION_TABLE_FORMAT}
        if rep == 0:  # its precision.json is judged against truth.csv
            stamp["truth"] = record.get("truth_hash")
        key = exp / "stages" / f"{path.stem}.json"
        if path.is_file() and key.is_file():
            saved = json.loads(key.read_text(encoding="utf-8"))
            # the same inputs, and the table's bytes as written (a table edited or damaged on disk is redone)
            if saved.pop("sha256", None) == runfolder.file_sha256(path) and saved == stamp:
                return read_table(path)
        detector = detector or _Detector(config, ci)
        if rep == 0:
            image = read_exr(exp / runfolder.IMAGE_EXR)
        else:
            image, seconds = cache.realisation_image(exp, config, ci, names.index(name), rep, get_renderer)
            tracing_s += seconds
        result, rows, seconds = detector.detect(image, names.index(name))
        runfolder.write_table(path, rows, DETECTION_COLUMNS, exact=True)
        if rep == 0:
            # the detect stage's precision against truth (as `pipeline detect` reports it), kept per exposure
            # so that the run's detect_summary.csv needs no second detection
            runfolder.write_table(exp / runfolder.REJECTIONS_CSV, rejection_rows(result), REJECTION_COLUMNS)
            truth = read_truth(exp / runfolder.TRUTH_CSV)
            precision = {"case": config.cases[ci].name, "exposure": name, "image": runfolder.IMAGE_EXR,
                         "seconds": round(seconds, 3), "megapixels_per_s": image.size / 1e6 / seconds}  # fmt: skip
            if truth is not None:
                pitch_um = detector.cameras[names.index(name)].pixel_pitch_mm * 1e3
                precision.update(evaluate(result, truth, pitch_um, crlb_of(config)))
            precision["error"] = ""
            runfolder.write_text(exp / runfolder.PRECISION_JSON, json.dumps(precision, indent=1) + "\n")
        runfolder.write_text(key, json.dumps({**stamp, "sha256": runfolder.file_sha256(path)}) + "\n")
        return read_table(path)  # what a resumed run reads: the same floats either way

    if config.cases[ci].adjustment is not None:  # a strip or ring: the adjust stage reads the first repetition
        for n in names:
            table(n, 0)
        return [], tracing_s
    obs = [observations([table(n, 0) for n in names])]
    reps = 1 if config.render.sensor.is_identity else image_repetitions(config, ci, obs[0], obj)
    if config.compare.image_repetitions == "auto":  # for the run's progress (run_progress)
        runfolder.write_text(folder / runfolder.STAGES_DIR / runfolder.REPETITIONS_JSON,
                             json.dumps({"image_repetitions": reps}) + "\n")  # fmt: skip
    obs.extend(observations([table(n, k) for n in names]) for k in range(1, reps))
    return obs, tracing_s


def run_case(config: Config, case_index: int, run_dir: str, workers: int = 1) -> CaseOutcome:
    """Every stage of one case. Arguments are a (picklable) config, a path and numbers, so that any executor
    can ship them."""
    case = config.cases[case_index]
    folder = case_dir(Path(run_dir), config, case_index)
    outcome = CaseOutcome(name=case.name, ok=False)
    stage = "predict"
    try:
        t0 = time.perf_counter()
        obj = build_test_object(config.test_object)
        if case.adjustment is None:  # a strip or ring has no stereo prediction: its adjustments predict themselves
            outcome.prediction = predict_case(config, case, obj, case_seed(config, case_index), workers)
        _stamp(folder, "predict", {"seconds": time.perf_counter() - t0})
        get_renderer = cache.LazyRenderer(config)  # one scene build for the renders and the realisations
        for stage in stages_of(config)[1:]:
            if _stamp_of(case, stage) != stage:  # a stage this case does not have
                continue
            t0 = time.perf_counter()
            extra = {}
            if stage == "render":
                _stage_render(config, case_index, folder, get_renderer)
            elif stage == "detect":
                obs, tracing_s = _stage_detect(config, case_index, folder, get_renderer)
                extra = {"realisation_tracing_seconds": tracing_s}
            elif stage == ORIENT_STAGE:
                outcome.orientation, extra = orient.orient_case(config, case_index, folder, obj)
            elif stage == ADJUST_STAGE:
                outcome.adjustment, extra = adjust.adjust_case(config, case_index, folder, obj)
            else:
                _stage_compare(config, case_index, folder, obj, obs, outcome, workers)
            outcome.seconds[stage] = time.perf_counter() - t0
            _stamp(folder, stage, {"seconds": outcome.seconds[stage], **extra})
        outcome.ok = True
        (folder / runfolder.ERROR_TXT).unlink(missing_ok=True)  # from an earlier, failed attempt
    except Exception as exc:  # a failing case is reported; the others go on
        outcome.error = f"{stage}: {type(exc).__name__}: {exc}".replace("\n", " ")
        runfolder.write_text(folder / runfolder.ERROR_TXT, f"stage {stage}\n" + traceback.format_exc())
    return outcome


def _stage_compare(config: Config, ci: int, folder: Path, obj, obs, outcome: CaseOutcome, workers: int) -> None:
    if len(obs[0][0]) < 2:
        raise PipelineError(f"case {config.cases[ci].name}: expected targets detected on both photos, found "
                            f"{len(obs[0][0])}; fix: check the renders and detections of this case")  # fmt: skip
    image = modes.evaluate(config, ci, obj, obs, "image", None, workers)
    sigma_hat_mm = image.sigma_image_um * 1e-3
    cc = config.compare
    seed = np.random.SeedSequence(cc.seed, spawn_key=(ci,))
    sigma_c = cc.comparator_sigma_um * 1e-3
    comp_obs = modes.comparator_observations(obs[0], sigma_c, cc.comparator_repetitions, seed)
    # the detector's own error adds to the comparator's in quadrature
    comparator = modes.evaluate(config, ci, obj, comp_obs, "comparator", float(np.hypot(sigma_c, sigma_hat_mm)),
                                  workers)  # fmt: skip
    outcome.modes = {"image": image, "comparator": comparator}
    _count_check(config, folder, obj, obs[0][0], outcome)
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
    runfolder.write_csv(folder / runfolder.POINTS_CSV, rows)


def _rejection_reasons(exposure_folder: Path) -> dict[int, str]:
    path = exposure_folder / runfolder.REJECTIONS_CSV
    if not path.is_file():
        return {}
    with open(path, newline="", encoding="utf-8") as fh:
        return {int(r["target_id"]): r["reason"] for r in csv.DictReader(fh)}


def _count_check(config: Config, folder: Path, obj, detected_ids: np.ndarray, outcome: CaseOutcome) -> None:
    """Predicted measurable against detected on both photos, per plane, and each differing target with its
    reason: the detector's rejection, an undecoded marker, or the visibility test that predicted it hidden."""
    meas = outcome.prediction.measurable
    found = np.zeros(len(obj.points_m), dtype=bool)
    found[detected_ids] = True
    outcome.n_detected_per_plane = np.bincount(obj.plane[found], minlength=obj.n_planes)
    rejected = [_rejection_reasons(folder / cache.exposure_name(ei)) for ei in range(2)]
    diffs = []
    for t in np.flatnonzero(meas.measurable & ~found):
        why = [f"photo {ei + 1}: {rej[t]}" for ei, rej in enumerate(rejected) if int(t) in rej]
        diffs.append((int(t), "predicted measurable, not found: " + ("; ".join(why) or "marker not decoded")))
    for t in np.flatnonzero(found & ~meas.measurable):
        diffs.append((int(t), f"found, predicted not measurable ({REASONS[meas.reason[t]]})"))
    outcome.count_differences = sorted(diffs)
