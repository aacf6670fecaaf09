"""`python -m pipeline photos CONFIG --out RUN`: photographs of a test field through calibration, orientation and
the check points. The stage reads the config, the images and the side files, calls detection
(calibration/measure.py), the adjustment (calibration/) and, for the twin, the renderer (imaging/render/twin.py),
and writes the run folder:

  config.photos.yaml  versions.json  detections.csv  camera.yaml [camera_<name>.yaml, rig_<name>.yaml]
  orientations.csv  points.csv  check_points.csv  residuals.csv  summary.json  report.md  report.html  figures/
  [twin/<photo>.png  twin/summary.json  twin.csv]

The detections are written before the adjustment, so a network that cannot be adjusted still leaves what was
measured; every file is written atomically.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import yaml
from threadpoolctl import threadpool_limits

from .. import runfolder
from ..adjustment.self_calibration import INTRINSICS, intrinsics_from_opencv, opencv_intrinsics, short_dist
from ..calibration.calibrate import Calibration, calibrate, free_mask
from ..calibration.field import PhotoPoints, TestField, board_field, parse_points_csv, spread_subset
from ..calibration.measure import board_field_points, measure_board, measure_plates
from ..calibration.start import camera_start, network_start
from ..calibration.tables import (
    Names,
    check_rows,
    orientation_rows,
    point_rows,
    reprojection_rms_px,
    residual_rows,
    summary,
)
from ..calibration.twin_comparison import comparison_rows
from ..camera.model import CameraModel
from ..camera.opencv_file import camera_yaml_text, read_camera_file, rig_yaml_text
from ..config import SensorConfig
from ..config_photos import PhotoEntry, PhotosConfig, load_photos_config, photo_paths, side_file
from ..detect.images import load_image
from ..errors import AdjustmentError, ConfigError, PipelineError
from ..imaging.render.twin import plates_scenes, render_board_photo, render_plates_photo
from ..imaging.sensor import apply_sensor, full_scale
from ..imaging.variant import set_variant
from ..report.photos import Twin, overlay_image, photos_report
from ..testfield.board_image import board_image
from ..testfield.plates import plate_of_diameter

SUMMARY_JSON = "summary.json"
# What a run writes after the detections, as patterns under the run folder: a re-run with --overwrite removes
# them first, so that no earlier camera, rig member, figure or twin render survives beside this run's detections.
OUTPUTS = (
    "summary.json",
    "camera*.yaml",
    "rig_*.yaml",
    "orientations.csv",
    "points.csv",
    "check_points.csv",
    "residuals.csv",
    "report.md",
    "report.html",
    "twin.csv",
    "figures/*.png",
    "twin/*",
)
TWIN_DIR, TWIN_CSV = "twin", "twin.csv"
TWIN_PITCH_UM = 5.0  # a pitch for the twin's camera model when the config gives none: the render is in pixels
DETECTIONS_CSV = "detections.csv"
CONFIG_COPY = "config.photos.yaml"
# Fewer check points than this leave their ratio's interval too wide to tell anything (nu is about n per axis: at
# n = 6 the 95 % interval is already 0.45-1.55).
MIN_CHECK_POINTS = 6
MIN_PLANAR_PHOTOS = 3  # c, the principal point and the distortion are not separable from fewer views of a plane


def _field(config: PhotosConfig, base: Path) -> TestField:
    tf = config.test_field
    if tf.board is not None:
        field = board_field(*board_field_points(tf.board))
    else:
        path = side_file(base, tf.points_csv, "test_field.points_csv")
        field = parse_points_csv(path.read_text(encoding="utf-8", errors="strict"), str(path))
    if field.check.any():
        return field
    if config.check_points.ids is not None:
        pos = field.index_of(config.check_points.ids)
        if np.any(pos < 0):
            bad = [i for i, p in zip(config.check_points.ids, pos) if p < 0]
            raise ConfigError(f"check_points.ids: expected ids of the field, found {bad}; fix: use the field's ids")
        check = np.zeros(len(field.ids), dtype=bool)
        check[pos] = True
    else:
        check = np.zeros(len(field.ids), dtype=bool)
        share = config.check_points.share
        count = 0 if share == 0 else max(round(share * len(field.ids)), min(MIN_CHECK_POINTS, len(field.ids) // 4))
        check[spread_subset(field.world_m, count)] = True
    return dataclasses.replace(field, check=check)


def _start_camera(name: str, spec, base: Path, size: tuple[int, int]) -> tuple[np.ndarray | None, float | None]:
    """(INTRINSICS start (12,) or None to take them from the images, pixel pitch in mm or None)."""
    pitch = None if spec.pixel_pitch_um is None else spec.pixel_pitch_um * 1e-3
    if spec.block is not None:
        model = CameraModel.of(spec.block)
        if (model.width_px, model.height_px) != size:
            raise ConfigError(
                f"camera {name}: expected the block's image size to be the photos' {size[0]} x {size[1]} px, found "
                f"{model.width_px} x {model.height_px}; fix: check format_mm and pixel_pitch_um"
            )
        k, dist = model.to_opencv()
        return intrinsics_from_opencv(k, dist), pitch or model.pixel_pitch_mm
    if spec.file is not None:
        path = side_file(base, spec.file, f"camera {name}: file")
        k, dist, file_size = read_camera_file(path)
        if file_size != size:
            raise ConfigError(
                f"camera {name}: expected {path.name} for {size[0]} x {size[1]} px photos, found it for "
                f"{file_size[0]} x {file_size[1]}; fix: use the camera file of these photos"
            )
        if np.any(dist[8:] != 0):
            raise ConfigError(
                f"camera {name}: expected k1 k2 p1 p2 k3 [k4 k5 k6], found {dist.size} distortion coefficients with "
                "nonzero thin-prism or tilt terms; fix: calibrate with the 5- or 8-coefficient model (or calibrate: "
                "true)"
            )
        return intrinsics_from_opencv(k, dist), pitch
    return None, pitch


def display_names(paths: list[Path]) -> list[str]:
    """Each photo's name in the tables and the report: its file name, with as many of its folders in front as make
    it unique (cam0/0001.png and cam1/0001.png of a rig)."""
    depth = 1
    while True:
        names = ["/".join(p.parts[-depth:]) for p in paths]
        if len(set(names)) == len(names) or depth >= max(len(p.parts) for p in paths):
            return names
        depth += 1


def _measure(config, base, entries, field, show_progress: bool):
    """Every photo's points (PhotoPoints with camera/station still names), image sizes, and overlay images."""
    tf = config.test_field
    layout = None if tf.plates is None else plate_of_diameter(tf.plates.target_diameter_m)
    out, sizes, overlays = [], {}, {}
    names = display_names([path for path, _, _ in entries])
    with runfolder.progress_bar("photos measured", len(entries), show_progress) as advance:
        for (path, camera, station), name in zip(entries, names):
            image = load_image(path)
            size = (image.shape[1], image.shape[0])
            if sizes.setdefault(camera, size) != size:
                raise ConfigError(
                    f"{path.name}: expected {sizes[camera][0]} x {sizes[camera][1]} px like camera {camera}'s other "
                    f"photos, found {size[0]} x {size[1]}; fix: give it its own camera"
                )
            if layout is None:
                u8 = np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)
                m = measure_board(u8, tf.board, field)
            else:
                m = measure_plates(image, layout, field)
            reason = m.reason
            if not reason and len(m.positions) < config.min_points:
                reason = f"{len(m.positions)} points found, fewer than min_points = {config.min_points}"
            photo = PhotoPoints(name, camera, station, 0, m.positions, m.uv_px, reason)
            out.append((photo, m.rejected_uv_px))
            overlays[name] = overlay_image(image)
            advance(name)
    return out, sizes, overlays


def _indexed(config: PhotosConfig, measured: list[PhotoPoints]) -> tuple[list[PhotoPoints], Names]:
    """Cameras, stations and rig members as indices, over the used photos only."""
    cameras = tuple(config.cameras)
    used = [p for p in measured if not p.reason]
    if config.rig is not None:
        rig = config.rig.cameras
        outside = [p.name for p in used if p.camera not in rig]
        if outside:
            raise ConfigError(f"rig: expected every photo from a rig camera {list(rig)}, found {outside[:3]}")
        stations = tuple(dict.fromkeys(p.station for p in used))
        seen = set()
        for p in used:
            key = (p.station, p.camera)
            if key in seen:
                raise ConfigError(
                    f"rig: expected one photo per camera and station, found two of camera {p.camera} at station "
                    f"{p.station!r} ({p.name}); fix: give the photos `station:` names, or name the files by station"
                )
            seen.add(key)
        member = {c: k for k, c in enumerate(rig)}
    else:
        rig, stations, member = None, tuple(p.name for p in used), None
    out = []
    for i, p in enumerate(used):
        s = stations.index(p.station) if rig is not None else i
        k = member[p.camera] if member is not None else 0
        out.append(dataclasses.replace(p, camera=cameras.index(p.camera), station=s, member=k))
    return out, Names(cameras, stations, None if rig is None else tuple(rig))


def main(config_path: str | Path, out: Path, overwrite: bool = False, *, show_progress: bool = True) -> Path:
    """Run the photos command; returns the run folder. Refuses (ConfigError, AdjustmentError, DetectError) with
    nothing written when the config, a photo or a side file is bad."""
    config, base = load_photos_config(config_path)
    return run(config, base, out, overwrite, show_progress=show_progress)


@dataclasses.dataclass(frozen=True)
class Measurements:
    """What the photos gave: the field (check points chosen), every photo's points (cameras and stations still
    names), the detector's refused candidates per photo, the image size per camera, the report's photo copies."""

    field: TestField
    measured: list[PhotoPoints]
    refused: dict[str, np.ndarray]
    sizes: dict[str, tuple[int, int]]
    overlays: dict[str, tuple]


@dataclasses.dataclass(frozen=True)
class Adjusted:
    """The calibration of the used photos, the skipped ones, the names behind the indices, and summary.json."""

    cal: Calibration
    photos: list[PhotoPoints]
    skipped: list[PhotoPoints]
    names: Names
    summary: dict


def measure(config: PhotosConfig, base: Path, *, show_progress: bool = True) -> Measurements:
    """Read and measure every photo (the config's paths relative to `base`)."""
    entries = photo_paths(config, base)
    field = _field(config, base)
    pairs, sizes, overlays = _measure(config, base, entries, field, show_progress)
    return Measurements(field, [p for p, _ in pairs], {p.name: r for p, r in pairs}, sizes, overlays)


def adjust(config: PhotosConfig, base: Path, m: Measurements) -> Adjusted:
    """Start values and the self-calibrating bundle of the measured photos."""
    field, sizes = m.field, m.sizes
    photos, names = _indexed(config, m.measured)
    skipped = [p for p in m.measured if p.reason]
    if not photos:
        raise AdjustmentError(
            f"photos: expected the test field in at least one photo, found it in none ({skipped[0].reason}); fix: "
            "check the test_field description (board type, squares, dictionary) against the photos"
        )
    intrinsics, free, pitches = [], [], {}
    for c, name in enumerate(names.cameras):
        spec = config.cameras[name]
        mine = [p for p in photos if p.camera == c]
        if not mine:
            raise AdjustmentError(f"camera {name}: expected usable photos, found none; fix: check its photos")
        if spec.calibrate and field.planar and len(mine) < MIN_PLANAR_PHOTOS:
            raise AdjustmentError(
                f"camera {name}: expected at least {MIN_PLANAR_PHOTOS} usable photos of the planar field to "
                f"calibrate, found {len(mine)}; fix: add photos at other angles, or give the camera as a file"
            )
        theta, pitches[name] = _start_camera(name, spec, base, sizes[name])
        intrinsics.append(camera_start(field, mine, sizes[name]) if theta is None else theta)
        free.append(free_mask(spec.free) if spec.calibrate else np.zeros(len(INTRINSICS), dtype=bool))
    intrinsics, free = np.array(intrinsics), np.array(free)
    start = network_start(field, photos, intrinsics, len(names.stations), 1 if names.rig is None else len(names.rig))
    cal = calibrate(field, photos, start, free, sigma_px=config.image_sigma_px, rejection_k=config.rejection_k,
                    min_points=min(config.min_points, 4))  # fmt: skip
    result = summary(cal, photos, skipped, names)
    for name, px in pitches.items():
        if px is not None:
            result["cameras"][name]["c_mm"] = result["cameras"][name]["c_px"] * px
    return Adjusted(cal, photos, skipped, names, result)


def twin(config: PhotosConfig, base: Path, m: Measurements, a: Adjusted, folder: Path, *,
         show_progress: bool = True):  # fmt: skip
    """Render the estimated network (imaging/render/twin.py) into folder/<photo>.png and measure and adjust the
    renders as the photos were. Returns (the twin's Adjusted, "", {photo: overlay_image of its twin}) or (None,
    why it was not rendered, {})."""
    mi, choice = set_variant("auto")
    if choice.variant == "scalar_rgb":
        return None, "not rendered: the twin needs Mitsuba's llvm variant (libLLVM, scripts/setup.sh)", {}
    tw, est, field = config.twin, a.cal.result.estimate, m.field
    rational = [n for c, n in enumerate(a.names.cameras) if np.any(est.intrinsics[c][9:12])]
    if rational:
        return None, (f"not rendered: camera {', '.join(rational)} uses OpenCV's rational model (k4-k6), which the "
                      "renderer's camera model does not have"), {}  # fmt: skip
    sensor = SensorConfig(blur_sigma_px=tw.blur_sigma_px)
    face = board_image(config.test_field.board) if config.test_field.board is not None else None
    plates = None
    if face is None:  # one scene of the surveyed plates, re-aimed per photo
        layout = plate_of_diameter(config.test_field.plates.target_diameter_m)
        plates = plates_scenes(mi, field.world_m @ field.object_from_world.T, field.ids, layout)
    seeds = np.random.SeedSequence(tw.seed).spawn(len(a.photos))
    entries, shown = [], {}
    with runfolder.progress_bar("twin photos rendered", len(a.photos), show_progress) as advance:
        for p, seed in zip(a.photos, seeds):
            name = a.names.cameras[p.camera]
            k, dist = opencv_intrinsics(est.intrinsics[p.camera])
            pitch_um = config.cameras[name].pixel_pitch_um or TWIN_PITCH_UM
            camera = CameraModel.from_opencv(k, dist, *m.sizes[name], pitch_um * 1e-3, name=name)
            r, t = est.photo_pose(p.station, p.member)
            trace_seed = int(seed.generate_state(1)[0])
            if face is not None:
                linear = render_board_photo(mi, face, camera, r, t, tw.spp, trace_seed)
            else:
                linear = render_plates_photo(mi, plates, camera, r, t, tw.spp, trace_seed)
            image = apply_sensor(linear, sensor, np.random.default_rng(seed))
            u8 = np.clip(np.rint(image / full_scale(sensor) * 255.0), 0, 255).astype(np.uint8)
            out = folder / (Path(p.name.replace("/", "__")).stem + ".png")
            runfolder.write_bytes(out, cv2.imencode(".png", u8)[1].tobytes())
            # absolute: the variant keeps the config's folder for its side files (points_csv, camera files)
            entries.append(PhotoEntry(path=str(out.resolve()), camera=name, station=a.names.stations[p.station]))
            shown[p.name] = overlay_image(u8.astype(np.float32) / 255.0)
            advance(out.name)
    variant = config.model_copy(update={"photos": tuple(entries), "twin": None})
    try:
        return adjust(variant, base, measure(variant, base, show_progress=False)), "", shown
    except PipelineError as exc:  # the twin is a comparison: the real photos' results stand without it
        return None, f"rendered, but its adjustment failed: {exc}", shown


def run(config: PhotosConfig, base: Path, out: Path, overwrite: bool = False, *, show_progress: bool = True) -> Path:
    """`main` on a validated config whose paths are relative to `base` (a benchmark's variant of a config)."""
    runfolder.check_preparable(Path(out), overwrite)
    # Every photo is read and measured before the run folder is touched: a missing, unreadable or foreign file
    # stops the command with an earlier run in --out as it was.
    m = measure(config, base, show_progress=show_progress)
    run_dir = runfolder.prepare(out, overwrite=overwrite)
    with runfolder.locked(run_dir):
        for pattern in OUTPUTS:
            for old in run_dir.glob(pattern):
                if old.is_file() or old.is_symlink():
                    old.unlink()
        runfolder.write_text(run_dir / CONFIG_COPY, yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False))
        runfolder.write_text(run_dir / runfolder.VERSIONS_JSON, json.dumps(runfolder.versions(), indent=2) + "\n")
        field = m.field
        rows = [
            {"photo": p.name, "camera": p.camera, "station": p.station, "id": int(field.ids[i]), "u_px": float(u),
             "v_px": float(v)}
            for p in m.measured for i, (u, v) in zip(p.ids, p.uv_px)
        ]  # fmt: skip
        runfolder.write_csv(run_dir / DETECTIONS_CSV, rows, exact=True)
        # one BLAS thread: a multi-threaded reduction sums in another order and changes the files' last digits
        with threadpool_limits(limits=1, user_api="blas"):
            a = adjust(config, base, m)
        cal, photos, names = a.cal, a.photos, a.names
        _write_cameras(run_dir, cal, names, m.sizes, a.summary)
        runfolder.write_csv(run_dir / "orientations.csv", orientation_rows(cal, photos, field, names), exact=True)
        runfolder.write_csv(run_dir / "points.csv", point_rows(cal, field), exact=True)
        runfolder.write_csv(run_dir / "check_points.csv", check_rows(cal, field), exact=True)
        runfolder.write_csv(run_dir / "residuals.csv", residual_rows(cal, photos, field), exact=True)
        runfolder.write_text(run_dir / SUMMARY_JSON, json.dumps(a.summary, indent=2) + "\n")
        twin_rows, twin_note, twin_shown = None, "", {}
        if config.twin is not None:
            with threadpool_limits(limits=1, user_api="blas"):
                at, twin_note, twin_shown = twin(config, base, m, a, run_dir / TWIN_DIR, show_progress=show_progress)
            if at is not None:
                runfolder.write_text(run_dir / TWIN_DIR / SUMMARY_JSON, json.dumps(at.summary, indent=2) + "\n")
                twin_rows = comparison_rows(a.summary, at.summary)
                runfolder.write_csv(run_dir / TWIN_CSV, twin_rows)
        twin_part = Twin(twin_rows, twin_note, twin_shown)
        md, html_text, figures = photos_report(config, cal, photos, a.skipped, field, names, a.summary, m.sizes,
                                               m.overlays, m.refused, twin_part)  # fmt: skip
        for fname, data in figures.items():
            runfolder.write_bytes(run_dir / runfolder.FIGURES_DIR / fname, data)
        runfolder.write_text(run_dir / runfolder.REPORT_MD, md)
        runfolder.write_text(run_dir / runfolder.REPORT_HTML, html_text)
    return run_dir


def _write_cameras(run_dir: Path, cal, names: Names, sizes: dict, result: dict) -> None:
    """camera.yaml (the first camera, OpenCV FileStorage), camera_<name>.yaml for each camera when there are
    several, and rig_<name>.yaml per rig member (R, T, as cv2.stereoCalibrate returns them)."""
    for c, name in enumerate(names.cameras):
        k, dist = opencv_intrinsics(cal.result.estimate.intrinsics[c])
        dist = short_dist(dist)
        mine = cal.network.camera_of_photo[cal.network.photo] == c
        rms = reprojection_rms_px(cal.result.residuals_px[mine])
        text = camera_yaml_text(k, dist, *sizes[name], reprojection_rms_px=rms, camera_name=name)
        if c == 0:
            runfolder.write_text(run_dir / "camera.yaml", text)
        if len(names.cameras) > 1:
            runfolder.write_text(run_dir / f"camera_{name}.yaml", text)
    for member in result["rig"]:
        text = rig_yaml_text(member["reference"], member["camera"], np.array(member["R"]), np.array(member["T"]))
        runfolder.write_text(run_dir / f"rig_{member['camera']}.yaml", text)
