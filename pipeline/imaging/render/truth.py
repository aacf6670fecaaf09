"""Render truth: per target, where it images and whether it is measurable (truth.csv), and the pixel sets the
tracer needs (ROI windows, disc-rim pixels, plate outlines). Pure numpy."""

from __future__ import annotations

import math

import numpy as np

from ...camera.exposure import Exposure
from ...camera.model import CameraModel
from ...detect.settings import DEFAULT_SETTINGS as DETECTOR  # whose margins decide what is measurable
from ...testfield.grid import TestObject
from ...testfield.plates import PlateLayout, disc_rim_m, plate_points_m, rect_ab
from ...testfield.visibility import REASONS, in_format, measurability

TRUTH_COLUMNS = (
    "target_id", "plane", "X_m", "Y_m", "Z_m", "u_px", "v_px", "visible",
    "in_format", "in_image", "disc_occluded", "marker_occluded", "depth_m", "decodable", "reason",
)  # fmt: skip


def _pixel_of(uv: np.ndarray, film: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) int64 of the Mitsuba pixels holding OpenCV points uv (N, 2), those inside the frame only
    (OpenCV u = Mitsuba - 0.5: the pixel holding u is floor(u + 0.5))."""
    col = np.floor(uv[:, 0] + 0.5).astype(np.int64)
    row = np.floor(uv[:, 1] + 0.5).astype(np.int64)
    keep = (row >= 0) & (row < film.height_px) & (col >= 0) & (col < film.width_px)
    return row[keep], col[keep]


def truth_table(obj: TestObject, exposure: Exposure, layout: PlateLayout) -> dict[str, np.ndarray]:
    """Per target (N,) columns of truth.csv (TRUTH_COLUMNS).

    u_px, v_px: the projection of the target point (the disc centre), lens distortion included, OpenCV
    convention. visible: measurable (testfield.visibility, with the detector's margins): the targets a detector
    must find and identify, the same set that predict counts; in_image, decodable, disc_occluded,
    marker_occluded: its parts, and reason: why a target is not measurable ("" when it is). in_format: the
    paper's coverage test on the target point alone.
    """
    uv, depth = exposure.project_px(obj.points_m)
    film_mm, _ = exposure.project_film_mm(obj.points_m)
    m = measurability(obj, exposure, layout, DETECTOR.edge_margin_px, DETECTOR.min_marker_side_px)
    reason = np.array([REASONS[k] if k >= 0 else "" for k in m.reason])
    return {
        "target_id": obj.target_id,
        "plane": obj.plane + 1,  # planes numbered 1..P as in the paper
        "X_m": obj.points_m[:, 0],
        "Y_m": obj.points_m[:, 1],
        "Z_m": obj.points_m[:, 2],
        "u_px": uv[:, 0],
        "v_px": uv[:, 1],
        "visible": m.measurable,
        "in_format": in_format(exposure, film_mm, depth),
        "in_image": m.in_image,
        "disc_occluded": m.disc_occluded,
        "marker_occluded": m.marker_occluded,
        "depth_m": depth,
        "decodable": m.decodable,
        "reason": reason,
    }


def roi_windows(
    obj: TestObject, exposure: Exposure, layout: PlateLayout, margin_px: int
) -> list[tuple[int, int, int, int, int]]:
    """Film crop windows (x0, y0, width, height, target_id) in Mitsuba pixel indices, one per target whose
    plate reaches into the image; each covers the whole backing plate plus `margin_px`, clipped to the image.
    Overlapping windows are rendered as they are (the later one overwrites identical geometry)."""
    pts = plate_points_m(obj.points_m, rect_ab(layout.plate_min_m, layout.plate_max_m), dy_m=0.0)
    uv, depth = exposure.project_px(pts.reshape(-1, 3))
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
        x1, y1 = min(x1, exposure.camera.width_px), min(y1, exposure.camera.height_px)
        if x1 > x0 and y1 > y0:
            out.append((x0, y0, x1 - x0, y1 - y0, int(obj.target_id[k])))
    return out


def disc_rim_pixels(
    obj: TestObject, exposure: Exposure, layout: PlateLayout, spacing_px: float = 1.0 / 16,
    discs: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """Flat Mitsuba pixel indices (n,) uint32, sorted, of the pixels a projected disc rim crosses (lens
    distortion included): the only pixels where a box-filtered render has sampling noise (a pixel wholly
    inside or outside a disc is exact at any spp) and where the centre information is. Rim points every
    `spacing_px` mark their pixel; a rim clipping a pixel corner along a shorter chord covers < spacing^2 / 2
    of it and is left at the base spp. discs: (N,) bool, the discs to take (None: all)."""
    coarse = plate_points_m(obj.points_m, disc_rim_m(layout, 8))
    cuv, cdepth = exposure.project_px(coarse.reshape(-1, 3))
    cuv, cdepth = cuv.reshape(-1, 8, 2), cdepth.reshape(-1, 8)
    marks = []
    for k in range(len(obj.points_m)) if discs is None else np.flatnonzero(discs):
        if not (cdepth[k] > 0).all():
            continue
        lo, hi = cuv[k].min(axis=0), cuv[k].max(axis=0)
        if hi[0] < -1 or hi[1] < -1 or lo[0] > exposure.camera.width_px or lo[1] > exposure.camera.height_px:
            continue
        radius_px = 0.5 * float(np.max(hi - lo))
        n = int(min(max(64, math.ceil(2 * math.pi * radius_px / spacing_px)), 1 << 17))
        rim = plate_points_m(obj.points_m[k : k + 1], disc_rim_m(layout, n))[0]
        row, col = _pixel_of(exposure.project_px(rim)[0], exposure.camera)
        marks.append(np.unique(row * exposure.camera.width_px + col))
    if not marks:
        return np.zeros(0, dtype=np.uint32)
    return np.unique(np.concatenate(marks)).astype(np.uint32)


def plate_outline_pixels(obj: TestObject, exposure: Exposure, layout: PlateLayout) -> np.ndarray:
    """(H, W) bool: pixels within one pixel of a projected plate outline (black backing or white quiet square).
    Occlusion makes features of any width there: a far plate's white square peeking past a near backing can be
    a sliver that no sample of a 1-spp pass hits (measured: 8 pixels on the two P-31 frames of
    configs/quick.yaml), so the adaptive base pass always traces them at spp."""
    mask = np.zeros((exposure.camera.height_px, exposure.camera.width_px), dtype=bool)
    rects = [(layout.plate_min_m, layout.plate_max_m, -layout.backing_offset_m),
             (layout.quiet_min_m, layout.quiet_max_m, 0.0)]  # fmt: skip
    for lo, hi, dy in rects:
        corners = rect_ab(lo, hi)
        cuv, cdepth = exposure.project_px(plate_points_m(obj.points_m, corners, dy).reshape(-1, 3))
        cuv, cdepth = cuv.reshape(-1, 4, 2), cdepth.reshape(-1, 4)
        # points every <= 0.5 px along each edge mark their pixel; the 3 x 3 dilation below reaches the sliver
        n = int(np.clip(np.ceil(2 * np.max(np.abs(np.diff(cuv, axis=1, append=cuv[:, :1])), initial=1.0)), 2, 1 << 15))
        t = np.linspace(0.0, 1.0, n, endpoint=False)
        edges = np.concatenate([corners[k][None] * (1 - t[:, None]) + corners[(k + 1) % 4][None] * t[:, None]
                                for k in range(4)])  # fmt: skip
        front = (cdepth > 0).all(axis=1)
        uv, _ = exposure.project_px(plate_points_m(obj.points_m[front], edges, dy).reshape(-1, 3))
        mask[_pixel_of(uv, exposure.camera)] = True
    from scipy.ndimage import binary_dilation

    return binary_dilation(mask, structure=np.ones((3, 3), dtype=bool))


def truth_rows(truth: dict[str, np.ndarray]) -> list[dict[str, object]]:
    n = len(truth["target_id"])
    rows = []
    for i in range(n):
        row: dict[str, object] = {}
        for col in TRUTH_COLUMNS:
            v = truth[col][i]
            if v.dtype == bool:
                row[col] = int(v)
            elif v.dtype.kind in "US":
                row[col] = str(v)
            elif np.issubdtype(v.dtype, np.integer):
                row[col] = int(v)
            else:
                row[col] = float(v)
        rows.append(row)
    return rows
