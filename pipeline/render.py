"""Render stage: photographs of the test object from every station, with exact truth (docs/render.md).

Pure core (no files): `film_geometry`, `truth_table`, `Renderer` (a Mitsuba scene per camera,
re-aimed per exposure). Thin wrapper `main` writes cases/<case>/<exposure>/{image.exr, image.png, truth.csv,
render.json} and skips exposures whose content hash is already on disk.

Frames, once (tested in tests/test_render_geometry.py):
- Object frame (paper): X along the base, Y depth towards the stations, Z up. With film x "right" this frame is
  left-handed, so the Mitsuba world is `WORLD_FROM_OBJECT = diag(1, -1, 1)` (right-handed: x right, y away
  from the stations, z up). A target with larger X appears further right, larger Z further up. The world is
  in millimetres (`WORLD_MM_PER_M`): the paper's coordinates are whole millimetres, exact in float32, where
  in metres a station at X = 11.4 m sat 0.38 um off and shifted its image by up to 0.0012 px.
- Camera (geometry.py): x_c along film x, y_c back towards the camera, z_c up; x = -c x_c / y_c, z = -c z_c / y_c.
  Mitsuba's camera looks along local +z with local +x to the image *left* and +y up, so
  mitsuba_to_world = WORLD_FROM_OBJECT @ [-r_x, r_z, -r_y] (columns), r_* the rows of cam_from_object.
- Pixels: OpenCV, centres at integers, u right, v down. Mitsuba pixel i covers [i, i+1): opencv = mitsuba - 0.5.
  u = cx + x_mm / pitch_mm, v = cy - z_mm / pitch_mm, cx = (W - 1) / 2 + ppx_mm / pitch_mm,
  cy = (H - 1) / 2 - ppz_mm / pitch_mm; the image spans the covered area (default: the format) centred on the
  format centre, (ppx, ppz) = camera.principal_point_mm is the principal point's offset from that centre.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import sensor
from .config import CameraConfig, Config, Distortion, RenderConfig
from .errors import ConfigError, PipelineError
from .geometry import Exposure, TestObject, build_test_object, case_exposures, in_format, project_film_mm
from .targets import SCENE_FILE, PlateLayout, marker_atlas, occlusion, plate_layout, scene_description

WORLD_FROM_OBJECT = np.diag([1.0, -1.0, 1.0])
WORLD_MM_PER_M = 1000.0  # Mitsuba world units per object metre
MITSUBA_TO_OPENCV_PX = -0.5  # add to a Mitsuba continuous pixel coordinate to get the OpenCV one
TRUTH_COLUMNS = (
    "target_id", "plane", "X_m", "Y_m", "Z_m", "u_px", "v_px", "visible",
    "in_format", "in_image", "disc_occluded", "marker_occluded", "depth_m",
)  # fmt: skip
# Clip planes in world units (mm): 1 cm to 10 km, far enough for any sweep (Mitsuba's default 1e4 would clip).
NEAR_CLIP_MM, FAR_CLIP_MM = 10.0, 1.0e7


# Samples traced per JIT kernel launch: bounds memory (~40 B per sample) and paces the progress bar.
CHUNK_SAMPLES = 1 << 23
# Mixed into the seed of the disc-rim pass so that its samples are independent of the first pass's.
EDGE_SEED_SALT = 0x2545F491


def _pcg(v):
    """PCG-RXS-M-XS 32-bit hash on Dr.Jit UInt32 arrays (wraps modulo 2^32)."""
    state = v * 747796405 + 2891336453
    word = ((state >> ((state >> 28) + 4)) ^ state) * 277803737
    return (word >> 22) ^ word


def _undistorted_position(fx, fy, film: FilmGeometry, dist: Distortion):
    """Film fractions of an imaged sample position -> film fractions of the pinhole ray that lands there."""
    u = fx * film.width_px + MITSUBA_TO_OPENCV_PX  # OpenCV pixel of the sample
    v = fy * film.height_px + MITSUBA_TO_OPENCV_PX
    x, z = undistort_film_mm((u - film.cx_px) * film.pitch_mm, (film.cy_px - v) * film.pitch_mm, dist)
    u_ideal, v_ideal = film.cx_px + x / film.pitch_mm, film.cy_px - z / film.pitch_mm
    return (u_ideal - MITSUBA_TO_OPENCV_PX) / film.width_px, (v_ideal - MITSUBA_TO_OPENCV_PX) / film.height_px


def _bit_reverse(v, bits: int):
    """The low `bits` bits of Dr.Jit UInt32 array v in reverse order (v < 2^bits)."""
    if bits == 0:
        return v & 0
    v = ((v >> 1) & 0x55555555) | ((v & 0x55555555) << 1)
    v = ((v >> 2) & 0x33333333) | ((v & 0x33333333) << 2)
    v = ((v >> 4) & 0x0F0F0F0F) | ((v & 0x0F0F0F0F) << 4)
    v = ((v >> 8) & 0x00FF00FF) | ((v & 0x00FF00FF) << 8)
    v = (v >> 16) | (v << 16)
    return v >> (32 - bits)


class RenderError(PipelineError):
    """A render that cannot be done as asked."""


# ----------------------------------------------------------------------------------------------- geometry


@dataclass(frozen=True)
class FilmGeometry:
    """The sampled image of an exposure. width_px, height_px: pixels; pitch_mm: square pixels;
    (cx_px, cy_px): principal point in OpenCV pixels."""

    width_px: int
    height_px: int
    pitch_mm: float
    cx_px: float
    cy_px: float

    def pixel_from_film(self, film_mm: np.ndarray) -> np.ndarray:
        """(N, 2) film (x_mm, z_mm) -> (N, 2) OpenCV (u_px, v_px)."""
        film_mm = np.asarray(film_mm, dtype=float)
        return np.column_stack([self.cx_px + film_mm[:, 0] / self.pitch_mm, self.cy_px - film_mm[:, 1] / self.pitch_mm])

    def film_from_pixel(self, uv_px: np.ndarray) -> np.ndarray:
        """(N, 2) OpenCV (u_px, v_px) -> (N, 2) film (x_mm, z_mm)."""
        uv_px = np.asarray(uv_px, dtype=float)
        return np.column_stack([(uv_px[:, 0] - self.cx_px) * self.pitch_mm, (self.cy_px - uv_px[:, 1]) * self.pitch_mm])


def film_geometry(camera: CameraConfig, coverage_mm: tuple[float, float] | None = None) -> FilmGeometry:
    """The image of `camera` spanning `coverage_mm` (default: its format), centred on the format centre."""
    w_mm, h_mm = coverage_mm if coverage_mm is not None else camera.format_mm
    pitch_mm = camera.pixel_pitch_um * 1e-3
    w_px, h_px = int(round(w_mm / pitch_mm)), int(round(h_mm / pitch_mm))
    if min(w_px, h_px) < 1:
        raise ConfigError(
            f"camera {camera.name}: expected an image of at least 1 x 1 pixel, found {w_mm} x {h_mm} mm at "
            f"{camera.pixel_pitch_um} um; fix: use a smaller pixel_pitch_um"
        )
    ppx, ppz = camera.principal_point_mm
    return FilmGeometry(w_px, h_px, pitch_mm, (w_px - 1) / 2 + ppx / pitch_mm, (h_px - 1) / 2 - ppz / pitch_mm)


def mitsuba_to_world(cam_from_object: np.ndarray) -> np.ndarray:
    """(3, 3) rotation from Mitsuba's camera frame (x left, y up, z forward) to the Mitsuba world."""
    r = np.asarray(cam_from_object, dtype=float)
    cols = np.column_stack([-r[0], r[2], -r[1]])  # left = -x_c, up = z_c, forward = -y_c, in object axes
    m = WORLD_FROM_OBJECT @ cols
    if not np.allclose(m.T @ m, np.eye(3), atol=1e-9) or np.linalg.det(m) < 0:
        raise ConfigError(
            f"station rotation: expected a proper rotation, found det {np.linalg.det(m):.6f}; fix: check rotation_deg"
        )
    return m


def world_mm_from_object_m(points_m: np.ndarray) -> np.ndarray:
    """Mitsuba world points (..., 3) in mm from object points (..., 3) in metres."""
    return (np.asarray(points_m, dtype=float) @ WORLD_FROM_OBJECT.T) * WORLD_MM_PER_M


def sensor_fields(camera: CameraConfig, film: FilmGeometry) -> dict:
    """Mitsuba perspective-sensor fields for the pinhole camera (fov along x from the *sampled* width)."""
    w_mm, h_mm = film.width_px * film.pitch_mm, film.height_px * film.pitch_mm
    fov_deg = math.degrees(2 * math.atan(w_mm / 2 / camera.principal_distance_mm))
    # Mitsuba: a positive offset moves the principal point left (x) / up (y), in fractions of the film size.
    ppx_mm = (film.cx_px - (film.width_px - 1) / 2) * film.pitch_mm
    ppz_mm = ((film.height_px - 1) / 2 - film.cy_px) * film.pitch_mm
    return {
        "fov": fov_deg,
        "fov_axis": "x",
        "principal_point_offset_x": -ppx_mm / w_mm,
        "principal_point_offset_y": ppz_mm / h_mm,
        "near_clip": NEAR_CLIP_MM,
        "far_clip": FAR_CLIP_MM,
    }


def has_distortion(camera: CameraConfig) -> bool:
    d = camera.distortion
    return any(v != 0 for v in (d.k1, d.k2, d.k3, d.p1, d.p2))


def distort_film_mm(x, z, dist: Distortion):
    """Brown–Conrady on film coordinates in mm from the principal point, ideal (pinhole) -> imaged:
    x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x z + p2 (r² + 2 x²), z_d = z (1 + ...) + p1 (r² + 2 z²) + 2 p2 x z,
    r² = x² + z² in mm² (k1 in mm⁻², k2 in mm⁻⁴, k3 in mm⁻⁶, p in mm⁻¹; OpenCV's form with z as its y).
    Written with + - * only, so it runs on numpy and Dr.Jit arrays alike."""
    r2 = x * x + z * z
    radial = 1.0 + r2 * (dist.k1 + r2 * (dist.k2 + r2 * dist.k3))
    xd = x * radial + 2.0 * dist.p1 * x * z + dist.p2 * (r2 + 2.0 * x * x)
    zd = z * radial + dist.p1 * (r2 + 2.0 * z * z) + 2.0 * dist.p2 * x * z
    return xd, zd


def undistort_film_mm(xd, zd, dist: Distortion, iterations: int = 12):
    """Inverse of `distort_film_mm` by fixed-point iteration (converges for the mild distortion of metric
    cameras; `test_distortion_round_trip` pins the residual). numpy or Dr.Jit arrays."""
    x, z = xd, zd
    for _ in range(iterations):
        r2 = x * x + z * z
        radial = 1.0 + r2 * (dist.k1 + r2 * (dist.k2 + r2 * dist.k3))
        x = (xd - 2.0 * dist.p1 * x * z - dist.p2 * (r2 + 2.0 * x * x)) / radial
        z = (zd - dist.p1 * (r2 + 2.0 * z * z) - 2.0 * dist.p2 * x * z) / radial
    return x, z


def check_camera(camera: CameraConfig, variant: str) -> None:
    if has_distortion(camera) and variant == "scalar_rgb":
        raise ConfigError(
            f"cameras.{camera.name}.distortion: expected all zero with scalar_rgb, found "
            f"{camera.distortion.model_dump()}; lens distortion is rendered by the JIT tracer only (mi.render's "
            "sensor is a pure pinhole); fix: install libLLVM 19 (see docs/render.md) or set the coefficients to 0"
        )


# ------------------------------------------------------------------------------------------------- truth


def _disc_rim_m(layout: PlateLayout, n: int = 64) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return layout.disc_radius_m * np.column_stack([np.cos(t), np.sin(t)])


def _rect_ab(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(4, 2) corners of the plate-frame rectangle [lo, hi] (2,), counter-clockwise from lo."""
    return np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])


def _footprint_ab_m(layout: PlateLayout) -> np.ndarray:
    """(K, 2) plate-frame points (a along X, b along Z) that must be in the image for a target to count."""
    return np.vstack([_disc_rim_m(layout), _rect_ab(layout.quiet_min_m, layout.quiet_max_m)])


def _pixel_of(uv: np.ndarray, film: FilmGeometry) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) int64 of the Mitsuba pixels holding OpenCV points uv (N, 2), those inside the frame only
    (OpenCV u = Mitsuba - 0.5: the pixel holding u is floor(u + 0.5))."""
    col = np.floor(uv[:, 0] + 0.5).astype(np.int64)
    row = np.floor(uv[:, 1] + 0.5).astype(np.int64)
    keep = (row >= 0) & (row < film.height_px) & (col >= 0) & (col < film.width_px)
    return row[keep], col[keep]


def _plate_points_m(points_m: np.ndarray, ab_m: np.ndarray, dy_m: float = 0.0) -> np.ndarray:
    """(N, K, 3) object points of plate offsets ab_m (K, 2) around each target (N, 3)."""
    out = np.repeat(points_m[:, None, :], len(ab_m), axis=1).copy()
    out[:, :, 0] += ab_m[None, :, 0]
    out[:, :, 2] += ab_m[None, :, 1]
    out[:, :, 1] += dy_m
    return out


def project_px(exposure: Exposure, film: FilmGeometry, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) object points -> (N, 2) OpenCV pixels (lens distortion included) and (N,) depth in metres."""
    film_mm, depth_m = project_film_mm(exposure, points_m)
    if has_distortion(exposure.camera):
        film_mm = np.column_stack(distort_film_mm(film_mm[:, 0], film_mm[:, 1], exposure.camera.distortion))
    return film.pixel_from_film(film_mm), depth_m


def truth_table(obj: TestObject, exposure: Exposure, film: FilmGeometry, layout: PlateLayout) -> dict[str, np.ndarray]:
    """Per target (N,) columns of truth.csv (TRUTH_COLUMNS).

    u_px, v_px: the projection of the target point (the disc centre), lens distortion included, OpenCV
    convention.
    in_image: the whole disc and marker quiet zone project inside the image, in front of the camera.
    disc_occluded / marker_occluded: a nearer plate hides some of it (exact, `targets.occlusion`).
    visible = in_image and neither occluded: the targets a detector must find and identify.
    in_format: the paper's coverage test (geometry.in_format) on the target point alone.
    """
    uv, depth = project_px(exposure, film, obj.points_m)
    film_mm, _ = project_film_mm(exposure, obj.points_m)
    fp = _plate_points_m(obj.points_m, _footprint_ab_m(layout))
    fuv, fdepth = project_px(exposure, film, fp.reshape(-1, 3))
    fuv = fuv.reshape(len(obj.points_m), -1, 2)
    fdepth = fdepth.reshape(len(obj.points_m), -1)
    with np.errstate(invalid="ignore"):
        inside = (
            (fuv[..., 0] >= 0) & (fuv[..., 0] <= film.width_px - 1)
            & (fuv[..., 1] >= 0) & (fuv[..., 1] <= film.height_px - 1) & (fdepth > 0)
        )  # fmt: skip
    in_image = inside.all(axis=1)
    disc_occ, marker_occ = occlusion(exposure.position_m, obj.points_m, obj.plane, obj.planes_y_m, layout)
    return {
        "target_id": obj.target_id,
        "plane": obj.plane + 1,  # planes numbered 1..P as in the paper
        "X_m": obj.points_m[:, 0],
        "Y_m": obj.points_m[:, 1],
        "Z_m": obj.points_m[:, 2],
        "u_px": uv[:, 0],
        "v_px": uv[:, 1],
        "visible": in_image & ~disc_occ & ~marker_occ,
        "in_format": in_format(exposure, film_mm, depth),
        "in_image": in_image,
        "disc_occluded": disc_occ,
        "marker_occluded": marker_occ,
        "depth_m": depth,
    }


def roi_windows(
    obj: TestObject, exposure: Exposure, film: FilmGeometry, layout: PlateLayout, margin_px: int
) -> list[tuple[int, int, int, int, int]]:
    """Film crop windows (x0, y0, width, height, target_id) in Mitsuba pixel indices, one per target whose
    plate reaches into the image; each covers the whole backing plate plus `margin_px`, clipped to the image.
    Overlapping windows are rendered as they are (the later one overwrites identical geometry)."""
    pts = _plate_points_m(obj.points_m, _rect_ab(layout.plate_min_m, layout.plate_max_m), dy_m=0.0)
    uv, depth = project_px(exposure, film, pts.reshape(-1, 3))
    uv = uv.reshape(len(obj.points_m), 4, 2)
    depth = depth.reshape(len(obj.points_m), 4)
    out = []
    for k in range(len(obj.points_m)):
        if not (depth[k] > 0).all():
            continue
        # Mitsuba pixel i covers [i, i+1) = OpenCV [i - 0.5, i + 0.5)
        x0 = int(math.floor(uv[k, :, 0].min() + 0.5)) - margin_px
        x1 = int(math.floor(uv[k, :, 0].max() + 0.5)) + margin_px + 1
        y0 = int(math.floor(uv[k, :, 1].min() + 0.5)) - margin_px
        y1 = int(math.floor(uv[k, :, 1].max() + 0.5)) + margin_px + 1
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, film.width_px), min(y1, film.height_px)
        if x1 > x0 and y1 > y0:
            out.append((x0, y0, x1 - x0, y1 - y0, int(obj.target_id[k])))
    return out


def disc_rim_pixels(
    obj: TestObject, exposure: Exposure, film: FilmGeometry, layout: PlateLayout, spacing_px: float = 1.0 / 16
) -> np.ndarray:
    """Flat Mitsuba pixel indices (n,) uint32, sorted, of the pixels a projected disc rim crosses (lens
    distortion included): the only pixels where a box-filtered render has sampling noise (a pixel wholly
    inside or outside a disc is exact at any spp) and where the centre information is. Rim points every
    `spacing_px` mark their pixel; a rim clipping a pixel corner along a shorter chord covers < spacing^2 / 2
    of it and is left at the base spp."""
    coarse = _plate_points_m(obj.points_m, _disc_rim_m(layout, 8))
    cuv, cdepth = project_px(exposure, film, coarse.reshape(-1, 3))
    cuv, cdepth = cuv.reshape(-1, 8, 2), cdepth.reshape(-1, 8)
    marks = []
    for k in range(len(obj.points_m)):
        if not (cdepth[k] > 0).all():
            continue
        lo, hi = cuv[k].min(axis=0), cuv[k].max(axis=0)
        if hi[0] < -1 or hi[1] < -1 or lo[0] > film.width_px or lo[1] > film.height_px:
            continue
        radius_px = 0.5 * float(np.max(hi - lo))
        n = int(min(max(64, math.ceil(2 * math.pi * radius_px / spacing_px)), 1 << 17))
        rim = _plate_points_m(obj.points_m[k : k + 1], _disc_rim_m(layout, n))[0]
        row, col = _pixel_of(project_px(exposure, film, rim)[0], film)
        marks.append(np.unique(row * film.width_px + col))
    if not marks:
        return np.zeros(0, dtype=np.uint32)
    return np.unique(np.concatenate(marks)).astype(np.uint32)


def plate_outline_pixels(obj: TestObject, exposure: Exposure, film: FilmGeometry, layout: PlateLayout) -> np.ndarray:
    """(H, W) bool: pixels within one pixel of a projected plate outline (black backing or white quiet square).
    Occlusion makes features of any width there: a far plate's white square peeking past a near backing can be
    a sliver that no sample of a 1-spp pass hits (measured: 8 pixels on the two P-31 frames of
    configs/quick.yaml), so the adaptive base pass always traces them at spp."""
    mask = np.zeros((film.height_px, film.width_px), dtype=bool)
    rects = [(layout.plate_min_m, layout.plate_max_m, -layout.backing_offset_m),
             (layout.quiet_min_m, layout.quiet_max_m, 0.0)]  # fmt: skip
    for lo, hi, dy in rects:
        corners = _rect_ab(lo, hi)
        cuv, cdepth = project_px(exposure, film, _plate_points_m(obj.points_m, corners, dy).reshape(-1, 3))
        cuv, cdepth = cuv.reshape(-1, 4, 2), cdepth.reshape(-1, 4)
        # points every <= 0.5 px along each edge mark their pixel; the 3 x 3 dilation below reaches the sliver
        n = int(np.clip(np.ceil(2 * np.max(np.abs(np.diff(cuv, axis=1, append=cuv[:, :1])), initial=1.0)), 2, 1 << 15))
        t = np.linspace(0.0, 1.0, n, endpoint=False)
        edges = np.concatenate([corners[k][None] * (1 - t[:, None]) + corners[(k + 1) % 4][None] * t[:, None]
                                for k in range(4)])  # fmt: skip
        front = (cdepth > 0).all(axis=1)
        uv, _ = project_px(exposure, film, _plate_points_m(obj.points_m[front], edges, dy).reshape(-1, 3))
        mask[_pixel_of(uv, film)] = True
    from scipy.ndimage import binary_dilation

    return binary_dilation(mask, structure=np.ones((3, 3), dtype=bool))


# ---------------------------------------------------------------------------------------------- sensor


# exposure_seed's children are (case, exposure, 0), the tracing, and (case, exposure, 1), the sensor noise, of the
# rendered image: realisations take their own branch so that no key is shared
REALISATION_BRANCH = 2


def realisation_seed(config: Config, case_index: int, exposure_index: int, k: int) -> np.random.SeedSequence:
    """The seed of image-mode realisation k >= 1 of an exposure (split like an exposure's by split_seed)."""
    return np.random.SeedSequence(config.render.seed, spawn_key=(case_index, exposure_index, REALISATION_BRANCH, k))


def realisation_image(
    folder: Path, config: Config, case_index: int, exposure_index: int, k: int, get_renderer
) -> tuple[np.ndarray, float]:
    """Image-mode realisation k >= 1 of an exposure rendered into `folder`: another photograph of the same scene.
    Returns (image (H, W) float32, seconds tracing); realisation 0 is image.exr itself.

    The disc-rim pixels of the kept noise-free render are traced again with the realisation's own seed and the
    sensor model is applied with its own noise. Only rim pixels carry sampling noise (a pixel wholly inside or
    outside a disc is exact at any spp), so this makes the realisations independent renders at the cost of a
    rim pass; a sensor-only realisation shared the render's noise (repetition correlation 0.05-0.2 on the paper
    renders, which capped case 16's 50 realisations at the worth of ~5). The scalar_rgb fallback cannot trace
    a pixel list: there the realisations share the traced image and only the sensor noise is new.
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


# ---------------------------------------------------------------------------------------------- renderer


@dataclass
class RenderResult:
    """image: (H, W) float32 linear after the sensor model; truth: TRUTH_COLUMNS arrays; windows: ROI crops
    (empty for full frame); seconds: time spent in mi.render; samples: camera samples traced."""

    image: np.ndarray
    truth: dict[str, np.ndarray]
    windows: list[tuple[int, int, int, int, int]]
    seconds_render: float
    samples: int
    extra: dict = field(default_factory=dict)


class Renderer:
    """One Mitsuba scene of the test object for a config, re-aimed and re-sized per exposure.

    The 600 plates are three shapes plus one analytic disk per target: a black backing mesh, a marker mesh
    whose emitter radiance is one atlas texture (nearest filter, one texel per module: sharp module edges at
    any image scale, so there is no texel-density limit), and white emitting disks (exact circles).
    """

    def __init__(self, config: Config, variant: str | None = None, warn=None):
        from . import variant as variant_mod

        self.config = config
        self.render_config: RenderConfig = config.render
        self.mi, self.choice = variant_mod.set_variant(variant or config.render.variant, warn=warn)
        self.description = scene_description()
        self.obj = build_test_object(config.test_object)
        self.layout = plate_layout(config.test_object, self.description)
        self._scenes: dict[tuple, tuple] = {}
        self._sampler = self.mi.load_dict({"type": "independent"})

    @property
    def variant(self) -> str:
        return self.choice.variant

    # -- scene content, shared by every exposure
    def _mesh(self, name: str, vertices_mm: np.ndarray, faces: np.ndarray, uv: np.ndarray | None, props):
        mi = self.mi
        mesh = mi.Mesh(name, len(vertices_mm), len(faces), props=props, has_vertex_normals=False,
                       has_vertex_texcoords=uv is not None)  # fmt: skip
        params = mi.traverse(mesh)

        # the buffers' own types: Dr.Jit arrays in JIT variants, dynamic scalar arrays in scalar_rgb
        def put(key: str, values: np.ndarray, dtype) -> None:
            params[key] = type(params[key])(np.ascontiguousarray(values, dtype=dtype).ravel())

        put("vertex_positions", vertices_mm, np.float32)
        put("faces", faces, np.uint32)
        if uv is not None:
            put("vertex_texcoords", uv, np.float32)
        params.update()
        return mesh

    def _quads(self, ab_min: np.ndarray, ab_max: np.ndarray, dy_m: float) -> tuple[np.ndarray, np.ndarray]:
        """World vertices (4N, 3) and faces (2N, 3) of one rectangle per target, facing the stations (+Y)."""
        p = self.obj.points_m
        v_obj = _plate_points_m(p, _rect_ab(ab_min, ab_max), dy_m).reshape(-1, 3)
        v_world = world_mm_from_object_m(v_obj)
        base = 4 * np.arange(len(p))[:, None]
        # (v1 - v0) x (v2 - v0) points along -y world = +Y object: front faces (which emit) face the stations
        faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
        return v_world, faces

    def _build_shapes(self) -> dict:
        mi, lay, rad = self.mi, self.layout, self.description["radiance"]
        black = mi.load_dict({"type": "diffuse", "reflectance": {"type": "rgb", "value": float(rad["black"])}})
        shapes: dict = {}
        # black backing plates (occluders; no emitter)
        v, f = self._quads(lay.plate_min_m, lay.plate_max_m, -lay.backing_offset_m)
        props = mi.Properties()
        props["bsdf"] = black
        shapes["backing"] = self._mesh("backing", v, f, None, props)
        self._vertices_mm = {"backing": v}
        # markers: one atlas, nearest filter so that each module is a sharp square at every scale
        atlas, cell = marker_atlas(lay, self.obj.target_id)
        t = lay.texture_modules
        h, w = atlas.shape
        v, f = self._quads(lay.quiet_min_m, lay.quiet_max_m, 0.0)
        u0, u1 = cell[:, 1] * t / w, (cell[:, 1] + 1) * t / w
        # Mitsuba's bitmap row 0 is v = 0; the atlas is flipped below so that v = 1 is its top row
        v_top, v_bot = 1 - cell[:, 0] * t / h, 1 - (cell[:, 0] + 1) * t / h
        uv = np.stack([np.column_stack([u0, v_bot]), np.column_stack([u1, v_bot]),
                       np.column_stack([u1, v_top]), np.column_stack([u0, v_top])], axis=1).reshape(-1, 2)  # fmt: skip
        white, blk = float(rad["white"]), float(rad["black"])
        texels = np.ascontiguousarray(np.flipud(blk + (white - blk) * atlas)[:, :, None], dtype=np.float32)
        props = mi.Properties()
        props["bsdf"] = black
        texture = {"type": "bitmap", "bitmap": mi.Bitmap(texels), "raw": True, "filter_type": "nearest",
                   "wrap_mode": "clamp"}  # fmt: skip
        props["emitter"] = mi.load_dict({"type": "area", "radiance": texture})
        shapes["markers"] = self._mesh("markers", v, f, uv, props)
        self._vertices_mm["markers"] = v
        # discs: analytic, radius exact, centred on the target point, normal towards the stations
        disk_from_local = np.column_stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]) * (
            lay.disc_radius_m * WORLD_MM_PER_M
        )
        self._disk_from_local = disk_from_local
        self._disc_centres_mm = world_mm_from_object_m(self.obj.points_m)
        for k, p in enumerate(self._disc_centres_mm):
            m = np.eye(4)
            m[:3, :3] = disk_from_local
            m[:3, 3] = p
            shapes[f"disc{k:04d}"] = {
                "type": "disk", "to_world": mi.ScalarTransform4f(m.tolist()), "bsdf": black,
                "emitter": {"type": "area", "radiance": {"type": "rgb", "value": white}},
            }  # fmt: skip
        return shapes

    def scene(self, camera: CameraConfig, film: FilmGeometry):
        """(scene, params) for a camera/film; cached, so exposures of the same camera reuse the scene."""
        key = (camera.model_dump_json(), film)
        if key not in self._scenes:
            mi, rc = self.mi, self.render_config
            rfilter = {"type": rc.rfilter}
            # scalar fallback renders through mi.render: the nearest Mitsuba sampler
            mi_sampler = {"net": "multijitter", "independent": "independent"}[rc.sampler]
            mi_sensor = {
                "type": "perspective",
                **sensor_fields(camera, film),
                "to_world": mi.ScalarTransform4f(np.eye(4).tolist()),
                "film": {"type": "hdrfilm", "width": film.width_px, "height": film.height_px,
                         "pixel_format": "luminance", "component_format": "float32", "rfilter": rfilter},
                "sampler": {"type": mi_sampler, "sample_count": rc.spp},
            }  # fmt: skip
            integ = dict(self.description["integrator"])
            # shapes per scene: aim() moves them, and a mesh shared by two scenes would move in both
            scene = mi.load_dict({"type": "scene", "integrator": integ, "sensor": mi_sensor, **self._build_shapes()})
            self._scenes[key] = (scene, mi.traverse(scene))
        return self._scenes[key]

    def aim(self, exposure: Exposure, film: FilmGeometry):
        """The scene of the exposure's camera with the sensor at its station. Returns (scene, params)."""
        check_camera(exposure.camera, self.variant)
        scene, params = self.scene(exposure.camera, film)
        self._camera = exposure.camera
        # The world origin is put at the station: in float32, a camera and targets 11 m from the origin saw their
        # discs 0.0002 px to the right (noise-free, every target, both photos), against 0.00003 px at 0 m — the
        # intersection subtracts large coordinates. Relative to the station the paper's coordinates stay whole
        # millimetres, so moving the scene is exact.
        self._world_origin_mm = world_mm_from_object_m(exposure.position_m)
        self._place_shapes(params, self._world_origin_mm)
        # the ray frame of trace_pixels: world direction = world_from_cam @ (x_px, -c_px, z_px), from the origin
        self._world_from_cam = WORLD_FROM_OBJECT @ np.asarray(exposure.cam_from_object, dtype=float).T
        m = np.eye(4)
        m[:3, :3] = mitsuba_to_world(exposure.cam_from_object)
        params["sensor.to_world"] = self.mi.ScalarTransform4f(m.tolist())
        params.update()
        return scene, params

    def world_mm(self, points_m: np.ndarray) -> np.ndarray:
        """(..., 3) Mitsuba world points in mm of object points (..., 3) m, for the exposure last aimed at."""
        return world_mm_from_object_m(points_m) - self._world_origin_mm

    def _place_shapes(self, params, origin_mm: np.ndarray) -> None:
        """Move every shape of a scene so that the world point origin_mm (3,) becomes the origin."""
        for name in ("backing", "markers"):
            key = f"{name}.vertex_positions"
            v = self._vertices_mm[name] - origin_mm
            params[key] = type(params[key])(np.ascontiguousarray(v, dtype=np.float32).ravel())
        for k, centre in enumerate(self._disc_centres_mm):
            m = np.eye(4)
            m[:3, :3] = self._disk_from_local
            m[:3, 3] = centre - origin_mm
            key = f"disc{k:04d}.to_world"
            params[key] = type(params[key])(m.tolist())

    def _crop(self, params, x0: int, y0: int, w: int, h: int) -> None:
        params["sensor.film.crop_offset"] = self.mi.ScalarPoint2u(x0, y0)
        params["sensor.film.crop_size"] = self.mi.ScalarVector2u(w, h)
        params.update()

    def render_linear(self, exposure: Exposure, film: FilmGeometry, seed: int, windows=None, progress=None):
        """(H, W) float32 linear radiance, before the sensor model; `windows` None = full frame.
        Returns (image, seconds tracing, samples traced).

        JIT variants (llvm, cuda) trace an explicit list of pixels (`trace_pixels`): the whole frame in
        chunks, or only the pixels of the ROI windows, in one compiled kernel, and a pixel's samples depend
        only on (seed, pixel), so ROI and full frame give bitwise-identical target pixels. The scalar
        fallback uses mi.render with film crop windows (no JIT there, so no recompilation per window).
        """
        scene, params = self.aim(exposure, film)
        if self.variant == "scalar_rgb":
            return self._render_scalar(scene, params, film, seed, windows, progress)
        pixels = window_pixels(film, windows)
        rc = self.render_config
        image = np.zeros(film.height_px * film.width_px, dtype=np.float32)
        n_pix = image.size if pixels is None else len(pixels)
        edge = self._rim_pixels(exposure, film, pixels) if rc.edge_spp > rc.spp else np.zeros(0, dtype=np.uint32)
        # Three passes, each replacing the last one's estimate of its pixels: every pixel at 1 spp; at spp only
        # the pixels near a radiance change in that image (a pixel whose 5 x 5 neighbourhood is one radiance
        # lies inside a flat region and is exact at any spp: the scene's features are >= 3 px across, the
        # smallest the marker modules at >= 6 px) or near a plate outline (occlusion slivers); the rim pixels
        # at edge_spp with their own seed. A pixel's
        # samples depend only on (seed, pixel, spp) and a flat pixel's mean of equal samples is that sample,
        # so the image is bitwise the one a full pass at spp gives (tested), for ~1/4 of the base samples.
        t_render, done = 0.0, 0
        total = n_pix * (1 + rc.spp) + len(edge) * rc.edge_spp  # until the second pass's size is known

        def trace(pix: np.ndarray | None, n: int, spp: int, pass_seed: int) -> None:
            nonlocal t_render, done
            chunk = max(1, CHUNK_SAMPLES // spp)
            for start in range(0, n, chunk):
                stop = min(start + chunk, n)
                idx = np.arange(start, stop, dtype=np.uint32) if pix is None else pix[start:stop]
                t0 = time.perf_counter()
                image[idx] = self.trace_pixels(scene, film, idx, pass_seed, spp)
                t_render += time.perf_counter() - t0
                done += (stop - start) * spp
                if progress is not None:
                    progress(min(done / total, 1.0))

        # ROI: the 1-spp pass also covers a 2-px ring around each window, so that the neighbourhood test sees
        # what a full frame would and ROI pixels stay bitwise the full frame's; the ring is cleared after it
        ring = None
        if pixels is not None and rc.spp > 1:
            grown = [(max(x0 - 2, 0), max(y0 - 2, 0), min(x0 + w + 2, film.width_px) - max(x0 - 2, 0),
                      min(y0 + h + 2, film.height_px) - max(y0 - 2, 0), t) for x0, y0, w, h, t in windows]  # fmt: skip
            wide = window_pixels(film, grown)
            ring = wide[~np.isin(wide, pixels, assume_unique=True)]
            trace(ring, len(ring), 1, seed)
        trace(pixels, n_pix, 1, seed)
        if rc.spp > 1:
            varied = near_radiance_change(image.reshape(film.height_px, film.width_px))
            varied |= plate_outline_pixels(self.obj, exposure, film, self.layout)
            varied = varied.reshape(-1)
            varied[edge] = False  # traced again below
            again = np.flatnonzero(varied).astype(np.uint32)
            if pixels is not None:
                again = again[np.isin(again, pixels, assume_unique=True)]
            total = done + len(again) * rc.spp + len(edge) * rc.edge_spp
            trace(again, len(again), rc.spp, seed)
            if ring is not None:
                image[ring] = 0.0
        if len(edge):
            trace(edge, len(edge), rc.edge_spp, seed ^ EDGE_SEED_SALT)
        return image.reshape(film.height_px, film.width_px), t_render, done

    def _rim_pixels(self, exposure: Exposure, film: FilmGeometry, pixels: np.ndarray | None) -> np.ndarray:
        """disc_rim_pixels (n,) uint32 of the exposure, restricted to `pixels` (None: the whole frame)."""
        edge = disc_rim_pixels(self.obj, exposure, film, self.layout)
        return edge if pixels is None else edge[np.isin(edge, pixels, assume_unique=True)]

    def retrace_rims(self, linear: np.ndarray, exposure: Exposure, windows, seed: int) -> float:
        """Trace the disc-rim pixels of `linear` (H, W) float32 again, in place, at the rim pass's spp (the base
        spp when the rim pass is off) with tracing seed `seed`; windows: ROI windows or None. Returns seconds."""
        rc = self.render_config
        film = film_geometry(exposure.camera, exposure.coverage_mm)
        scene, _ = self.aim(exposure, film)
        edge = self._rim_pixels(exposure, film, window_pixels(film, windows))
        t0 = time.perf_counter()
        spp = max(rc.spp, rc.edge_spp)
        linear.reshape(-1)[edge] = self.trace_pixels(scene, film, edge, seed ^ EDGE_SEED_SALT, spp)
        return time.perf_counter() - t0

    def trace_pixels(
        self, scene, film: FilmGeometry, pixel_index: np.ndarray, seed: int, spp: int | None = None
    ) -> np.ndarray:
        """(n,) float32 box-filtered radiance of the pixels with flat indices `pixel_index` (n,) uint32
        (index = row * width + column, Mitsuba pixel [col, col+1) x [row, row+1)).

        Sample positions: `spp` (a power of two) per pixel on a jittered Hammersley set, digit-scrambled per
        pixel (a (0, m, 2)-net: stratified along x, y and every elementary interval, so edge estimates converge
        ~1/spp like multijitter), from a counter-based hash of (seed, pixel, sample): nothing depends on where
        the pixel sits in the wavefront. `spp` defaults to the config's (the rim pass asks for edge_spp). One
        lane per sample, summed per pixel in a fixed order on the host (no atomics), so the result is bitwise
        reproducible.
        """
        import drjit as dr

        mi = self.mi
        spp = spp or self.render_config.spp
        bits = spp.bit_length() - 1
        u32, i32, f32 = mi.UInt32, mi.Int32, mi.Float
        dist = has_distortion(self._camera)
        to_unit = 1.0 / 16777216.0  # 24 random bits -> [0, 1)
        # Rays are made here, not by the perspective sensor: Mitsuba's float32 camera transform shrank the
        # image by 1.2e-7 (measured: 0.0007 px at 5700 px from the centre of a P-31 frame, the largest
        # systematic error left in the renders). In pixel units the pinhole ray through a sample is
        # (x_px, -c_px, z_px) in the camera frame, with c_px a whole number for these cameras and
        # x_px = (column - a0) + (sample offset - a1) summed from an exact integer and a small fraction.
        c_px = float(self._camera.principal_distance_mm / film.pitch_mm)
        a0 = math.floor(film.cx_px + 0.5)
        b0 = math.floor(film.cy_px + 0.5)
        a1, b1 = film.cx_px + 0.5 - a0, film.cy_px + 0.5 - b0
        rot = self._world_from_cam
        origin = mi.Point3f(0.0, 0.0, 0.0)  # the station: aim() put the world origin there
        out = np.zeros(len(pixel_index), dtype=np.float64)
        per_launch = max(1, CHUNK_SAMPLES // spp)
        # One lane per (pixel, sample), the sample number j a lane variable: one compiled kernel per launch
        # whatever spp is (with j a Python constant, 1024 spp meant 128 kernels of a few thousand lanes each,
        # 100x slower). Lane sums are taken in float64 in a fixed order, so the result is bitwise reproducible.
        for s0 in range(0, len(pixel_index), per_launch):
            chunk = np.ascontiguousarray(pixel_index[s0 : s0 + per_launch], dtype=np.uint32)
            lane = dr.arange(u32, len(chunk) * spp)
            j = lane & (spp - 1)
            p = dr.gather(u32, u32(chunk), lane >> bits)
            key = _pcg(p ^ _pcg(u32(seed)))
            col = p % film.width_px
            row = p // film.width_px
            h1 = _pcg(key + j)
            h2 = _pcg(h1 ^ u32(0x1B56C4E9))
            jx, jy = f32(h1 >> 8) * to_unit, f32(h2 >> 8) * to_unit
            if self.render_config.sampler == "net":
                scr_x = _pcg(key ^ u32(0x68E31DA4)) & (spp - 1)
                scr_y = _pcg(key ^ u32(0xB5297A4D)) & (spp - 1)
                sx = (f32(scr_x ^ j) + jx) / spp
                sy = (f32(scr_y ^ _bit_reverse(j, bits)) + jy) / spp
            else:  # independent
                sx, sy = jx, jy
            if dist:
                fx, fy = _undistorted_position((f32(col) + sx) / film.width_px, (f32(row) + sy) / film.height_px,
                                               film, self._camera.distortion)  # fmt: skip
                x_px = fx * film.width_px - (film.cx_px + 0.5)
                z_px = (film.cy_px + 0.5) - fy * film.height_px
            else:
                x_px = f32(i32(col) - a0) + (sx - a1)
                z_px = f32(b0 - i32(row)) + (b1 - sy)
            d = mi.Vector3f(
                rot[0, 0] * x_px - rot[0, 1] * c_px + rot[0, 2] * z_px,
                rot[1, 0] * x_px - rot[1, 1] * c_px + rot[1, 2] * z_px,
                rot[2, 0] * x_px - rot[2, 1] * c_px + rot[2, 2] * z_px,
            )
            ray = mi.Ray3f(origin, dr.normalize(d))
            # What the path integrator with max_depth 1 computes, without its unused machinery: the
            # radiance of the first surface hit (only emitters are bright; nothing is lit).
            si = scene.ray_intersect(ray)
            value = mi.luminance(si.emitter(scene).eval(si, si.is_valid()))
            dr.eval(value)
            out[s0 : s0 + len(chunk)] = value.numpy().astype(np.float64).reshape(len(chunk), spp).sum(axis=1)
        return (out / spp).astype(np.float32)

    def _render_scalar(self, scene, params, film, seed, windows, progress):
        mi, spp = self.mi, self.render_config.spp
        full = (0, 0, film.width_px, film.height_px, -1)
        boxes = [full] if windows is None else windows
        image = np.zeros((film.height_px, film.width_px), dtype=np.float32)
        t_render, samples = 0.0, 0
        try:
            for i, (x0, y0, w, h, _tid) in enumerate(boxes):
                self._crop(params, x0, y0, w, h)
                t0 = time.perf_counter()
                win = np.array(mi.render(scene, seed=seed + i, spp=spp), dtype=np.float32)[:, :, 0]
                t_render += time.perf_counter() - t0
                image[y0 : y0 + h, x0 : x0 + w] = win
                samples += w * h * spp
                if progress is not None:
                    progress((i + 1) / len(boxes))
        finally:
            self._crop(params, *full[:4])
        return image, t_render, samples

    def render(self, exposure: Exposure, seed_seq: np.random.SeedSequence, roi: bool | None = None, progress=None):
        """Render one exposure: linear image, sensor model, truth. Deterministic for a seed and variant."""
        rc = self.render_config
        roi = rc.roi if roi is None else roi
        film = film_geometry(exposure.camera, exposure.coverage_mm)
        mitsuba_seed, noise_seed = split_seed(seed_seq)
        seed = tracing_seed(mitsuba_seed)
        windows = roi_windows(self.obj, exposure, film, self.layout, rc.roi_margin_px) if roi else None
        linear, seconds, samples = self.render_linear(exposure, film, seed, windows, progress)
        image = linear
        if not rc.sensor.is_identity:
            image = sensor.sensor_image(linear, rc.sensor, np.random.default_rng(noise_seed), windows)
        truth = truth_table(self.obj, exposure, film, self.layout)
        extra = {"film": film, "seed": seed, "linear": linear}
        return RenderResult(image, truth, windows or [], seconds, samples, extra)


def exposure_seed(config: Config, case_index: int, exposure_index: int) -> np.random.SeedSequence:
    """The seed of one exposure: a child of render.seed keyed by its case and station position."""
    return np.random.SeedSequence(config.render.seed, spawn_key=(case_index, exposure_index))


def split_seed(seed_seq: np.random.SeedSequence) -> tuple[np.random.SeedSequence, np.random.SeedSequence]:
    """(tracing seed, sensor-noise seed) of an exposure's seed: one definition for the full render and for a
    sensor re-applied to a kept linear render, which must draw the same noise."""
    tracing, noise = seed_seq.spawn(2)
    return tracing, noise


def tracing_seed(seed_seq: np.random.SeedSequence) -> int:
    """The integer seed trace_pixels hashes: < 2^31, which leaves room for the scalar path's window offsets."""
    return int(seed_seq.generate_state(1, dtype=np.uint32)[0] >> 1)


def near_radiance_change(image: np.ndarray, reach_px: int = 2) -> np.ndarray:
    """(H, W) bool: pixels within `reach_px` (Chebyshev) of a pixel of another value in `image` (H, W)."""
    from scipy.ndimage import maximum_filter, minimum_filter

    size = 2 * reach_px + 1
    return maximum_filter(image, size=size, mode="nearest") != minimum_filter(image, size=size, mode="nearest")


def window_pixels(film: FilmGeometry, windows) -> np.ndarray | None:
    """Sorted flat pixel indices (n,) uint32 covered by ROI windows (x0, y0, w, h, target_id); None for None."""
    if windows is None:
        return None
    mask = np.zeros((film.height_px, film.width_px), dtype=bool)
    for x0, y0, w, h, _tid in windows:
        mask[y0 : y0 + h, x0 : x0 + w] = True
    return np.flatnonzero(mask).astype(np.uint32)


def exposure_name(exposure_index: int) -> str:
    return f"station{exposure_index + 1}"


# ------------------------------------------------------------------------------------------------ hashing

_SOURCES = ("render.py", "targets.py", "geometry.py")


def linear_hash(config: Config, case_index: int, exposure_index: int, variant: str, roi: bool) -> str:
    """sha256 of everything that affects this exposure's traced (noise-free) pixels and truth: test object,
    camera, station, coverage, render settings but the sensor, seed key, scene description, the code that builds
    the scene, variant and package versions."""
    from importlib import metadata

    case = config.cases[case_index]
    here = Path(__file__).resolve().parent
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
        "code": {name: hashlib.sha256((here / name).read_bytes()).hexdigest() for name in _SOURCES},
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def content_hash(config: Config, case_index: int, exposure_index: int, variant: str, roi: bool) -> str:
    """sha256 of everything that affects the exposure's image.exr: its linear_hash, the sensor settings and
    the sensor model's code."""
    here = Path(__file__).resolve().parent
    payload = {
        "linear": linear_hash(config, case_index, exposure_index, variant, roi),
        "sensor": config.render.sensor.model_dump(mode="json"),
        "code": hashlib.sha256((here / "sensor.py").read_bytes()).hexdigest(),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


# ---------------------------------------------------------------------------------------------------- I/O


def write_exr(path: Path, image: np.ndarray) -> None:
    """float32 single-channel ("Y") EXR, ZIP-compressed (lossless), written atomically."""
    import OpenEXR

    from .runfolder import atomic_path

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path) as tmp:
        with OpenEXR.File(header, {"Y": np.ascontiguousarray(image, dtype=np.float32)}) as f:
            f.write(str(tmp))


def read_exr(path: str | Path) -> np.ndarray:
    """(H, W) float32 from an image.exr written by this stage."""
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise RenderError(f"{path}: expected an EXR image, found nothing; fix: run `python -m pipeline render`")
    with OpenEXR.File(str(path)) as f:
        channels = f.channels()
        if "Y" not in channels:
            raise RenderError(f"{path}: expected a 'Y' channel, found {sorted(channels)}; fix: re-render it")
        return np.array(channels["Y"].pixels, dtype=np.float32)


def display_png(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 sRGB-encoded view of a linear image clipped to [0, 1] (for eyes, not for measurement).
    A 16-bit lookup table keeps this fast on 137-Mpixel frames."""
    x = np.linspace(0.0, 1.0, 65536)
    lut = np.round(255 * np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)).astype(np.uint8)
    idx = np.empty(image.shape, dtype=np.uint16)
    np.multiply(np.clip(image, 0.0, 1.0), 65535.0, out=idx, casting="unsafe")
    return lut[idx]


def write_png(path: Path, image: np.ndarray) -> None:
    import cv2

    from .runfolder import atomic_path

    with atomic_path(path, suffix=".png") as tmp:
        if not cv2.imwrite(str(tmp), display_png(image), [cv2.IMWRITE_PNG_COMPRESSION, 1]):
            raise RenderError(f"{path}: could not write the PNG view; fix: check the disk and permissions")


def truth_rows(truth: dict[str, np.ndarray]) -> list[dict[str, object]]:
    n = len(truth["target_id"])
    rows = []
    for i in range(n):
        row: dict[str, object] = {}
        for col in TRUTH_COLUMNS:
            v = truth[col][i]
            if v.dtype == bool:
                row[col] = int(v)
            elif np.issubdtype(v.dtype, np.integer):
                row[col] = int(v)
            else:
                row[col] = float(v)
        rows.append(row)
    return rows


def render_exposure_to(folder: Path, renderer: Renderer, exposure: Exposure, seed_seq, roi: bool, digest: str,
                       linear_digest: str, progress=None) -> dict:  # fmt: skip
    """Render one exposure into `folder` (image.exr, linear.exr unless the sensor is ideal, image.png,
    truth.csv, then render.json last, so a killed render leaves no stamp and is redone). Returns the
    render.json record."""
    from . import runfolder

    (folder / "render.json").unlink(missing_ok=True)
    t0 = time.perf_counter()
    res = renderer.render(exposure, seed_seq, roi=roi, progress=progress)
    t1 = time.perf_counter()
    linear_name = "image.exr"
    if res.image is not res.extra["linear"]:
        # the noise-free render: the run stage draws further sensor-noise realisations from it, and a change
        # of sensor settings re-applies the sensor to it without tracing again
        write_exr(folder / "linear.exr", res.extra["linear"])
        linear_name = "linear.exr"
    write_exr(folder / "image.exr", res.image)
    write_png(folder / "image.png", res.image)
    runfolder.write_csv(folder / "truth.csv", truth_rows(res.truth))
    if res.windows:
        rows = [
            {"target_id": t, "x0_px": x, "y0_px": y, "width_px": w, "height_px": h} for x, y, w, h, t in res.windows
        ]
        runfolder.write_csv(folder / "roi_windows.csv", rows)
    film: FilmGeometry = res.extra["film"]
    record = {
        "hash": digest,
        "linear_hash": linear_digest,
        "linear_file": linear_name,
        "variant": renderer.variant,
        "libllvm": renderer.choice.libllvm,
        "roi": roi,
        "width_px": film.width_px,
        "height_px": film.height_px,
        "pitch_um": film.pitch_mm * 1e3,
        "cx_px": film.cx_px,
        "cy_px": film.cy_px,
        "mitsuba_seed": res.extra["seed"],
        "samples": res.samples,
        "seconds_mi_render": round(res.seconds_render, 3),
        "seconds_render_total": round(t1 - t0, 3),
        "seconds_write": round(time.perf_counter() - t1, 3),
        "n_visible": int(res.truth["visible"].sum()),
    }
    runfolder.write_text(folder / "render.json", json.dumps(record, indent=2) + "\n")
    return record


def resensor_exposure_to(folder: Path, config: Config, case_index: int, exposure_index: int, digest: str) -> dict:
    """Apply the config's sensor to an exposure's kept linear render (no tracing): the image is the one a full
    render would give, the sensor's noise seed being the same. render.json is removed first and written last."""
    from . import runfolder

    record = _record(folder)
    linear_name = linear_file(folder)
    linear = read_exr(folder / linear_name)
    (folder / "render.json").unlink()
    t0 = time.perf_counter()
    sensor_cfg = config.render.sensor
    image = linear
    if not sensor_cfg.is_identity:
        noise_seed = split_seed(exposure_seed(config, case_index, exposure_index))[1]
        image = sensor.sensor_image(linear, sensor_cfg, np.random.default_rng(noise_seed), read_windows(folder))
        if linear_name == "image.exr":  # the linear image was the image itself: keep it before replacing that
            write_exr(folder / "linear.exr", linear)
            linear_name = "linear.exr"
    write_exr(folder / "image.exr", image)
    write_png(folder / "image.png", image)
    record.update(hash=digest, linear_file=linear_name, seconds_sensor=round(time.perf_counter() - t0, 3))
    runfolder.write_text(folder / "render.json", json.dumps(record, indent=2) + "\n")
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


def update_exposure(folder: Path, config: Config, case_index: int, exposure_index: int, exposure: Exposure,
                    variant: str, roi: bool, get_renderer, overwrite: bool = False, progress=None) -> str:  # fmt: skip
    """Bring one exposure's folder up to date: "current" (nothing to do), "sensor" (the traced image is
    current, only the sensor model is re-applied) or "rendered". get_renderer() gives the Renderer, made only
    when something has to be traced."""
    digest = content_hash(config, case_index, exposure_index, variant, roi)
    if not overwrite and is_current(folder, digest):
        return "current"
    linear_digest = linear_hash(config, case_index, exposure_index, variant, roi)
    if not overwrite and has_linear(folder, linear_digest):
        resensor_exposure_to(folder, config, case_index, exposure_index, digest)
        return "sensor"
    render_exposure_to(folder, get_renderer(), exposure, exposure_seed(config, case_index, exposure_index), roi,
                       digest, linear_digest, progress)  # fmt: skip
    return "rendered"


def _record(folder: Path) -> dict | None:
    stamp = folder / "render.json"
    if not stamp.is_file():
        return None
    try:
        return json.loads(stamp.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def linear_file(folder: Path) -> str:
    """Name of the exposure's noise-free render: linear.exr, or image.exr itself when the sensor was ideal."""
    record = _record(folder) or {}
    return record.get("linear_file", "linear.exr" if (folder / "linear.exr").is_file() else "image.exr")


def read_windows(folder: Path) -> list[tuple[int, int, int, int, int]]:
    """The ROI windows (x0, y0, w, h, target_id) of an exposure rendered in ROI mode; [] for a full frame."""
    roi_csv = folder / "roi_windows.csv"
    if not roi_csv.is_file():
        return []
    import csv

    with open(roi_csv, newline="", encoding="utf-8") as fh:
        cols = ("x0_px", "y0_px", "width_px", "height_px", "target_id")
        return [tuple(int(r[c]) for c in cols) for r in csv.DictReader(fh)]


def is_current(folder: Path, digest: str) -> bool:
    if not all((folder / n).is_file() for n in ("image.exr", "image.png", "truth.csv")):
        return False
    return (_record(folder) or {}).get("hash") == digest


def has_linear(folder: Path, linear_digest: str) -> bool:
    """Whether the folder keeps a noise-free render (and truth) of exactly these tracing inputs."""
    record = _record(folder)
    if record is None or record.get("linear_hash") != linear_digest:
        return False
    return (folder / linear_file(folder)).is_file() and (folder / "truth.csv").is_file()


def main(
    config_path: str | Path,
    out_dir: str | Path | None = None,
    overwrite: bool = False,
    roi: bool | None = None,
    cases: list[str] | None = None,
    show_progress: bool = True,
) -> Path:
    """Render every exposure of a config (or of `cases`) into the run folder. Returns the folder.

    An existing run folder is reused: exposures whose content hash matches are skipped (same inputs, same
    pixels), others are rendered; `overwrite` re-renders everything.
    """
    from . import runfolder
    from .config import load_config

    config = load_config(config_path)
    roi = config.render.roi if roi is None else roi
    selected = [i for i, c in enumerate(config.cases) if cases is None or c.name in cases]
    if cases is not None:
        unknown = sorted(set(cases) - {c.name for c in config.cases})
        if unknown:
            raise ConfigError(
                f"--case: expected case names from {config_path} ({', '.join(c.name for c in config.cases)}), "
                f"found {unknown}; fix: correct the names"
            )
    # the render stage adds to a run folder (it is the cache), so an existing folder is not an error
    run_dir = runfolder.prepare(out_dir, stem=f"render-{Path(config_path).stem}", overwrite=True)
    from .variant import choose_variant

    probed = choose_variant(config.render.variant)
    variant = probed.variant
    runfolder.write_inputs(run_dir, config)
    get_renderer = LazyRenderer(config)
    todo = []
    for ci in selected:
        for ei, exposure in enumerate(case_exposures(config, config.cases[ci])):
            folder = run_dir / "cases" / config.cases[ci].name / exposure_name(ei)
            if overwrite or not is_current(folder, content_hash(config, ci, ei, variant, roi)):
                todo.append((ci, ei, exposure, folder))
    skipped = 2 * len(selected) - len(todo)
    if skipped and show_progress:
        print(f"render: {skipped} exposure(s) up to date, {len(todo)} to render", flush=True)
    done = {"rendered": 0, "sensor": 0}
    for ci, ei, exposure, folder in todo:
        label = f"render case {config.cases[ci].name} {exposure_name(ei)}"
        with runfolder.fraction_bar(label, enabled=show_progress) as progress:
            how = update_exposure(folder, config, ci, ei, exposure, variant, roi, get_renderer, overwrite, progress)
        done[how] += 1
    choice = get_renderer.made.choice if get_renderer.made else probed
    runfolder.write_text(
        run_dir / "render.json",
        json.dumps(
            {
                "variant": choice.variant,
                "libllvm": choice.libllvm,
                "tried": choice.tried,
                "roi": roi,
                "exposures": 2 * len(selected),
                "rendered": done["rendered"],
                "sensor_only": done["sensor"],
            },
            indent=2,
        )
        + "\n",  # fmt: skip
    )
    return run_dir
