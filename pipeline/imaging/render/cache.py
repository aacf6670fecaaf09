"""The render stage's cache in the run folder: content hashes of what makes an exposure's pixels, and bringing
one exposure's folder up to date (current, sensor re-applied, or rendered)."""

from __future__ import annotations

import csv
import hashlib
import json
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from ... import runfolder
from ...camera.exposure import Exposure, case_exposures
from ...config import Config
from ...testfield.grid import build_test_object
from ...testfield.plates import SCENE_FILE, plate_layout
from .. import sensor
from ..exr import read_exr, write_exr, write_png
from .renderer import Renderer
from .seeds import exposure_seed, realisation_seed, split_seed, tracing_seed
from .truth import truth_rows, truth_table


def exposure_name(exposure_index: int) -> str:
    return f"station{exposure_index + 1}"


# ------------------------------------------------------------------------------------------------ hashing

PACKAGE = Path(__file__).resolve().parents[2]  # pipeline/
# the code whose change can change traced pixels or truth (the renderer, the camera model, the test field, the
# detector margins that decide what truth calls visible), and the sensor model's
TRACING_SOURCES = ("imaging/render/scene.py", "imaging/render/tracer.py", "imaging/render/renderer.py",
                   "imaging/render/truth.py", "imaging/render/seeds.py", "camera/*.py", "testfield/grid.py",
                   "testfield/plates.py")  # fmt: skip
SENSOR_SOURCES = ("imaging/sensor.py",)
# truth.csv alone also depends on what counts as measurable: a change there rewrites truth, not the pixels
TRUTH_SOURCES = ("testfield/visibility.py", "detect/settings.py")


def code_hash(patterns: tuple[str, ...]) -> str:
    """sha256 over the files of pipeline/ matching `patterns` (sorted paths and contents)."""
    h = hashlib.sha256()
    for path in sorted({p for pat in patterns for p in PACKAGE.glob(pat)}):
        h.update(str(path.relative_to(PACKAGE)).encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


def linear_hash(config: Config, case_index: int, exposure_index: int, variant: str, roi: bool) -> str:
    """sha256 of everything that affects this exposure's traced (noise-free) pixels and truth: test object,
    camera, station, coverage, render settings but the sensor, seed key, scene description, the code that builds
    the scene, variant and package versions."""
    case = config.cases[case_index]
    versions = {}
    for pkg in ("mitsuba", "drjit", "numpy", "scipy", "opencv-contrib-python-headless"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    payload = {
        "test_object": config.test_object.model_dump(mode="json"),
        "camera": config.camera(case.camera).model_dump(mode="json"),
        "station": case.stations[exposure_index].model_dump(mode="json"),
        "coverage_mm": case.coverage_mm,
        "render": config.render.model_dump(mode="json", exclude={"sensor"}) | {"roi": roi},
        "seed_key": [config.render.seed, case_index, exposure_index],
        "variant": variant,
        "versions": versions,
        "scene": hashlib.sha256(SCENE_FILE.read_bytes()).hexdigest(),
        "code": code_hash(TRACING_SOURCES),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def content_hash(config: Config, case_index: int, exposure_index: int, variant: str, roi: bool) -> str:
    """sha256 of everything that affects the exposure's image.exr: its linear_hash, the sensor settings and
    the sensor model's code."""
    payload = {
        "linear": linear_hash(config, case_index, exposure_index, variant, roi),
        "sensor": config.render.sensor.model_dump(mode="json"),
        "code": code_hash(SENSOR_SOURCES),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def render_exposure_to(folder: Path, renderer: Renderer, exposure: Exposure, seed_seq, roi: bool, digest: str,
                       linear_digest: str, truth_digest: str, progress=None) -> dict:  # fmt: skip
    """Render one exposure into `folder` (image.exr, linear.exr unless the sensor is ideal, image.png,
    truth.csv, then render.json last, so a killed render leaves no stamp and is redone). Returns the
    render.json record."""
    (folder / runfolder.RENDER_JSON).unlink(missing_ok=True)
    t0 = time.perf_counter()
    res = renderer.render(exposure, seed_seq, roi=roi, progress=progress)
    t1 = time.perf_counter()
    linear_name = runfolder.IMAGE_EXR
    if res.image is not res.extra["linear"]:
        # the noise-free render: the run stage draws further sensor-noise realisations from it, and a change
        # of sensor settings re-applies the sensor to it without tracing again
        write_exr(folder / runfolder.LINEAR_EXR, res.extra["linear"])
        linear_name = runfolder.LINEAR_EXR
    write_exr(folder / runfolder.IMAGE_EXR, res.image)
    write_png(folder / runfolder.IMAGE_PNG, res.image)
    runfolder.write_csv(folder / runfolder.TRUTH_CSV, truth_rows(res.truth))
    if res.windows:
        rows = [
            {"target_id": t, "x0_px": x, "y0_px": y, "width_px": w, "height_px": h} for x, y, w, h, t in res.windows
        ]
        runfolder.write_csv(folder / runfolder.ROI_WINDOWS_CSV, rows)
    film = exposure.camera
    record = {
        "hash": digest,
        "linear_hash": linear_digest,
        "truth_hash": truth_digest,
        "linear_file": linear_name,
        "variant": renderer.variant,
        "libllvm": renderer.choice.libllvm,
        "roi": roi,
        "width_px": film.width_px,
        "height_px": film.height_px,
        "pitch_um": film.pixel_pitch_mm * 1e3,
        "cx_px": film.cx_px,
        "cy_px": film.cy_px,
        "mitsuba_seed": res.extra["seed"],
        "samples": res.samples,
        "seconds_mi_render": round(res.seconds_render, 3),
        "seconds_render_total": round(t1 - t0, 3),
        "seconds_write": round(time.perf_counter() - t1, 3),
        "n_visible": int(res.truth["visible"].sum()),
    }
    _write_record(folder, record)
    return record


def resensor_exposure_to(folder: Path, config: Config, case_index: int, exposure_index: int, digest: str) -> dict:
    """Apply the config's sensor to an exposure's kept linear render (no tracing): the image is the one a full
    render would give, the sensor's noise seed being the same. render.json is removed first and written last."""
    record = _record(folder)
    linear_name = linear_file(folder)
    linear = read_exr(folder / linear_name)
    (folder / runfolder.RENDER_JSON).unlink()
    t0 = time.perf_counter()
    sensor_cfg = config.render.sensor
    image = linear
    written = (runfolder.IMAGE_EXR, runfolder.IMAGE_PNG)
    if not sensor_cfg.is_identity:
        noise_seed = split_seed(exposure_seed(config, case_index, exposure_index))[1]
        image = sensor.sensor_image(linear, sensor_cfg, np.random.default_rng(noise_seed), read_windows(folder))
        if linear_name == runfolder.IMAGE_EXR:  # the linear image was the image itself: keep it before replacing that
            write_exr(folder / runfolder.LINEAR_EXR, linear)
            linear_name = runfolder.LINEAR_EXR
            written += (runfolder.LINEAR_EXR,)
    write_exr(folder / runfolder.IMAGE_EXR, image)
    write_png(folder / runfolder.IMAGE_PNG, image)
    record.update(hash=digest, linear_file=linear_name, seconds_sensor=round(time.perf_counter() - t0, 3))
    _write_record(folder, record, written)
    return record


class LazyRenderer:
    """get_renderer for update_exposure: the Renderer (a Mitsuba scene build) is made on the first call only,
    so that exposures that are current, or need only the sensor, never build one. `made`: it, or None."""

    def __init__(self, config: Config):
        self.config = config
        self.made: Renderer | None = None

    def __call__(self) -> Renderer:
        if self.made is None:
            self.made = Renderer(self.config)
        return self.made


def truth_hash(config: Config, case_index: int, exposure_index: int, variant: str, roi: bool) -> str:
    """sha256 of what truth.csv depends on: the traced inputs (linear_hash) and the visibility code."""
    payload = {"linear": linear_hash(config, case_index, exposure_index, variant, roi),
               "code": code_hash(TRUTH_SOURCES)}  # fmt: skip
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def rewrite_truth(folder: Path, config: Config, exposure: Exposure, digest: str) -> None:
    """truth.csv again from the current visibility code (the pixels are current); render.json records it."""
    record = _record(folder)
    obj = build_test_object(config.test_object)
    truth = truth_table(obj, exposure, plate_layout(config.test_object))
    runfolder.write_csv(folder / runfolder.TRUTH_CSV, truth_rows(truth))
    record.update(truth_hash=digest, n_visible=int(truth["visible"].sum()))
    _write_record(folder, record, (runfolder.TRUTH_CSV,))


def update_exposure(folder: Path, config: Config, case_index: int, exposure_index: int, exposure: Exposure,
                    variant: str, roi: bool, get_renderer, overwrite: bool = False, progress=None) -> str:  # fmt: skip
    """Bring one exposure's folder up to date: "current" (nothing to do), "sensor" (the traced image is
    current, only the sensor model is re-applied) or "rendered". get_renderer() gives the Renderer, made only
    when something has to be traced."""
    digest = content_hash(config, case_index, exposure_index, variant, roi)
    truth_digest = truth_hash(config, case_index, exposure_index, variant, roi)
    if not overwrite and is_current(folder, digest):
        if (_record(folder) or {}).get("truth_hash") != truth_digest:
            rewrite_truth(folder, config, exposure, truth_digest)
            return "truth"
        return "current"
    linear_digest = linear_hash(config, case_index, exposure_index, variant, roi)
    if not overwrite and has_linear(folder, linear_digest):
        resensor_exposure_to(folder, config, case_index, exposure_index, digest)
        if (_record(folder) or {}).get("truth_hash") != truth_digest:  # truth.csv kept from the earlier render
            rewrite_truth(folder, config, exposure, truth_digest)
        return "sensor"
    # the render writes truth.csv from the current visibility code: its record carries the truth hash already
    render_exposure_to(folder, get_renderer(), exposure, exposure_seed(config, case_index, exposure_index), roi,
                       digest, linear_digest, truth_digest, progress)  # fmt: skip
    return "rendered"


# The files of an exposure whose content render.json vouches for: a resume re-makes any whose bytes changed.
_STAMPED_FILES = (runfolder.IMAGE_EXR, runfolder.LINEAR_EXR, runfolder.IMAGE_PNG, runfolder.TRUTH_CSV,
                  runfolder.ROI_WINDOWS_CSV)  # fmt: skip


def _write_record(folder: Path, record: dict, written: tuple[str, ...] = _STAMPED_FILES) -> None:
    """render.json, last: the record with the sha256 of the exposure's files. Those in `written` are hashed as
    they now are; the others keep the hash the record holds (checked by is_current or has_linear just before,
    so a sensor or truth update does not read gigabytes of unchanged renders again)."""
    files = dict(record.get("files", {}))
    for name in written:
        if (folder / name).is_file():
            files[name] = runfolder.file_sha256(folder / name)
        else:
            files.pop(name, None)
    record["files"] = {n: files[n] for n in _STAMPED_FILES if n in files}
    runfolder.write_text(folder / runfolder.RENDER_JSON, json.dumps(record, indent=2) + "\n")


def _intact(folder: Path, record: dict, names: tuple[str, ...] | None = None) -> bool:
    """Whether the files `names` (default: all the record lists) still have the bytes render.json recorded. A
    record without file hashes (an older render) vouches for nothing."""
    files = record.get("files")
    if not isinstance(files, dict):
        return False
    for name in files if names is None else names:
        if name not in files or runfolder.file_sha256(folder / name) != files[name]:
            return False
    return True


def _record(folder: Path) -> dict | None:
    stamp = folder / runfolder.RENDER_JSON
    if not stamp.is_file():
        return None
    try:
        return json.loads(stamp.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def linear_file(folder: Path) -> str:
    """Name of the exposure's noise-free render: linear.exr, or image.exr itself when the sensor was ideal."""
    record = _record(folder) or {}
    return record.get(
        "linear_file", runfolder.LINEAR_EXR if (folder / runfolder.LINEAR_EXR).is_file() else runfolder.IMAGE_EXR
    )


def read_windows(folder: Path) -> list[tuple[int, int, int, int, int]]:
    """The ROI windows (x0, y0, w, h, target_id) of an exposure rendered in ROI mode; [] for a full frame."""
    roi_csv = folder / runfolder.ROI_WINDOWS_CSV
    if not roi_csv.is_file():
        return []
    with open(roi_csv, newline="", encoding="utf-8") as fh:
        cols = ("x0_px", "y0_px", "width_px", "height_px", "target_id")
        return [tuple(int(r[c]) for c in cols) for r in csv.DictReader(fh)]


def is_current(folder: Path, digest: str) -> bool:
    """Whether the exposure was rendered from exactly these inputs and its files are as written (a file changed
    on disk, even by one pixel, makes it stale)."""
    if not all((folder / n).is_file() for n in (runfolder.IMAGE_EXR, runfolder.IMAGE_PNG, runfolder.TRUTH_CSV)):
        return False
    record = _record(folder) or {}
    return record.get("hash") == digest and _intact(folder, record)


def has_linear(folder: Path, linear_digest: str) -> bool:
    """Whether the folder keeps a noise-free render (and truth) of exactly these tracing inputs."""
    record = _record(folder)
    if record is None or record.get("linear_hash") != linear_digest:
        return False
    name = linear_file(folder)
    if not ((folder / name).is_file() and (folder / runfolder.TRUTH_CSV).is_file()):
        return False
    return _intact(folder, record, (name,))


def realisation_image(
    folder: Path, config: Config, case_index: int, exposure_index: int, k: int, get_renderer
) -> tuple[np.ndarray, float]:
    """Image-mode realisation k >= 1 of an exposure rendered into `folder`: another photograph of the same scene.
    Returns (image (H, W) float32, seconds tracing); realisation 0 is image.exr itself.

    The traced disc-rim pixels of the kept noise-free render (all of them with rim: traced; with rim: exact only
    the measurable discs' rim pixels beside a plate outline: RimPlan.retrace_index) are traced again with the
    realisation's own seed and the sensor model is applied with its own noise. Only rim pixels carry sampling
    noise (a pixel wholly inside or outside a disc is exact at any spp, an exact rim pixel has none), so this
    makes the realisations independent renders; a sensor-only realisation of a traced render shared its noise
    (repetition correlation 0.05-0.2 on the paper renders, which capped case 16's 50 realisations at the worth
    of ~5). The scalar_rgb fallback cannot trace a pixel list: there the realisations share the traced image
    and only the sensor noise is new.
    get_renderer() gives the Renderer (LazyRenderer)."""
    tracing, noise = split_seed(realisation_seed(config, case_index, exposure_index, k))
    linear = read_exr(folder / linear_file(folder))
    windows = read_windows(folder)
    seconds = 0.0
    renderer = get_renderer()
    if renderer.variant != "scalar_rgb":
        exposure = case_exposures(config, config.cases[case_index])[exposure_index]
        seconds = renderer.retrace_rims(linear, exposure, windows or None, tracing_seed(tracing))
    return sensor.sensor_image(linear, config.render.sensor, np.random.default_rng(noise), windows), seconds
