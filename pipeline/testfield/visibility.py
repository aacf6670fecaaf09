"""What a camera can measure of the test field: the one visibility test that render truth, predict and the run
report share (visibility = measurability), and the paper's coverage test that its tables use.

A target is *measurable* on a photo when, in front of the camera,
- its disc, grown by the detector's fitting band (`edge_margin_px`), and its marker square (black border
  included) image inside the real sensor (the pixel grid of `camera.model.CameraModel`, centred on the format
  centre, lens distortion included, so a principal-point offset moves what is seen). The white quiet ring may be
  cut: the detector decodes a marker exactly when its square is inside the image (detect/markers.py);
- its marker is large enough to decode (`min_marker_side_px`);
- no nearer plate hides any of the disc or of the marker square (exact occlusion, `occlusion`).
The paper counted points, not plates: its coverage test (`in_format`) takes the target centre alone against a
covered film area centred on the principal point, and stays as the paper's convention for equations 1-18.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera.exposure import Exposure
from .grid import TestObject
from .plates import PlateLayout, disc_rim_m, plate_points_m, rect_ab

# Why a target is not measurable, in the order they are tested (the first that applies is reported).
REASONS = ("behind the camera", "outside the sensor", "marker too small to decode", "disc occluded",
           "marker occluded")  # fmt: skip


def in_format(exposure: Exposure, film_mm: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
    """(N,) bool: in front of the camera and inside the covered film area (edges included), the paper's test.

    The covered area is centred on the principal point, as the paper's coverage tables assume.
    """
    half = np.asarray(exposure.coverage_mm) / 2.0
    # a point exactly on the edge counts as covered; the tolerance absorbs rounding of c * X / D
    tol_mm = 1e-9
    inside = np.all(np.abs(film_mm) <= half + tol_mm, axis=1)
    return inside & (depth_m > 0)


@dataclass(frozen=True)
class StereoView:
    """The targets covered on both photos of a case (the paper's convention).

    visible: (N,) bool over all targets; film1_mm, film2_mm: (N, 2) film coordinates on each photo (all
    targets); n_per_plane: (P,) visible count on each plane.
    """

    visible: np.ndarray
    film1_mm: np.ndarray
    film2_mm: np.ndarray
    n_per_plane: np.ndarray


def stereo_view(obj: TestObject, e1: Exposure, e2: Exposure) -> StereoView:
    f1, d1 = e1.project_film_mm(obj.points_m)
    f2, d2 = e2.project_film_mm(obj.points_m)
    visible = in_format(e1, f1, d1) & in_format(e2, f2, d2)
    counts = np.bincount(obj.plane[visible], minlength=obj.n_planes)
    return StereoView(visible=visible, film1_mm=f1, film2_mm=f2, n_per_plane=counts)


@dataclass(frozen=True)
class Measurability:
    """Per target (N,) of one photo: in_front, in_image (disc + band and marker square on the sensor), decodable
    (marker side >= the minimum), disc_occluded, marker_occluded; measurable = all of it and neither occluded;
    reason: (N,) index into REASONS of the first failed test, -1 when measurable."""

    in_front: np.ndarray
    in_image: np.ndarray
    decodable: np.ndarray
    disc_occluded: np.ndarray
    marker_occluded: np.ndarray

    @property
    def measurable(self) -> np.ndarray:
        return self.in_front & self.in_image & self.decodable & ~self.disc_occluded & ~self.marker_occluded

    @property
    def reason(self) -> np.ndarray:
        fails = np.stack([~self.in_front, ~self.in_image, ~self.decodable, self.disc_occluded, self.marker_occluded])
        first = np.argmax(fails, axis=0)
        return np.where(fails.any(axis=0), first, -1)


@dataclass(frozen=True)
class StereoMeasurability:
    """The targets measurable on both photos of a case: measurable (N,) bool; reason (N,) index into REASONS of
    the first failed test (photo 1's, else photo 2's), -1 when measurable; n_per_plane (P,)."""

    measurable: np.ndarray
    reason: np.ndarray
    n_per_plane: np.ndarray

    def reason_counts(self, plane: np.ndarray, n_planes: int) -> dict[str, np.ndarray]:
        """REASONS -> (P,) how many targets of each plane fail for that reason (plane (N,) the target planes)."""
        return {r: np.bincount(plane[self.reason == k], minlength=n_planes) for k, r in enumerate(REASONS)}


def stereo_measurability(obj: TestObject, e1: Exposure, e2: Exposure, layout: PlateLayout, edge_margin_px: float,
                         min_marker_side_px: float) -> StereoMeasurability:  # fmt: skip
    m1 = measurability(obj, e1, layout, edge_margin_px, min_marker_side_px)
    m2 = measurability(obj, e2, layout, edge_margin_px, min_marker_side_px)
    both = m1.measurable & m2.measurable
    r1, r2 = m1.reason, m2.reason
    reason = np.where(r1 >= 0, r1, r2)
    return StereoMeasurability(both, reason, np.bincount(obj.plane[both], minlength=obj.n_planes))


def measurability(
    obj: TestObject, exposure: Exposure, layout: PlateLayout, edge_margin_px: float = 0.0,
    min_marker_side_px: float = 0.0,
) -> Measurability:  # fmt: skip
    """Which targets one photo can measure (module docstring). edge_margin_px: how far inside the image the disc
    rim must stay (the detector's fitting band); min_marker_side_px: the smallest marker that decodes."""
    cam = exposure.camera
    n = len(obj.points_m)
    rim = plate_points_m(obj.points_m, disc_rim_m(layout))
    border = layout.quiet_zone_modules * layout.module_m
    quiet = plate_points_m(obj.points_m, rect_ab(layout.quiet_min_m + border, layout.quiet_max_m - border))
    ruv, rdepth = exposure.project_px(rim.reshape(-1, 3))
    quv, qdepth = exposure.project_px(quiet.reshape(-1, 3))
    ruv, quv = ruv.reshape(n, -1, 2), quv.reshape(n, 4, 2)
    in_front = (rdepth.reshape(n, -1) > 0).all(axis=1) & (qdepth.reshape(n, -1) > 0).all(axis=1)

    def inside(uv: np.ndarray, margin: float) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            return ((uv[..., 0] >= margin) & (uv[..., 0] <= cam.width_px - 1 - margin)
                    & (uv[..., 1] >= margin) & (uv[..., 1] <= cam.height_px - 1 - margin)).all(axis=1)  # fmt: skip

    in_image = in_front & inside(ruv, edge_margin_px) & inside(quv, 0.0)
    sides = np.linalg.norm(np.diff(quv, axis=1, append=quv[:, :1]), axis=2)
    with np.errstate(invalid="ignore"):
        decodable = np.nan_to_num(sides.min(axis=1), nan=0.0) >= min_marker_side_px
    disc_occ, marker_occ = occlusion(exposure.position_m, obj.points_m, obj.plane, obj.planes_y_m, layout)
    return Measurability(in_front, in_image, decodable, disc_occ, marker_occ)


def occluders_on_target_plane(
    centre_m: np.ndarray, plate_y_m: float, plate_min_xz_m: np.ndarray, plate_max_xz_m: np.ndarray, target_y_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Central projection from `centre_m` (3,) of axis-aligned rectangles on the plane Y = plate_y_m onto
    the plane Y = target_y_m.

    Between parallel planes the projection from a point is a homothety about that point, whatever the camera's
    rotation, so a rectangle maps exactly to an axis-aligned rectangle. plate_min/max_xz_m: (M, 2) corners as
    (X, Z). Returns the projected corners (M, 2), (M, 2).
    """
    s = (target_y_m - centre_m[1]) / (plate_y_m - centre_m[1])
    c = centre_m[[0, 2]]
    a = c + s * (plate_min_xz_m - c)
    b = c + s * (plate_max_xz_m - c)
    return np.minimum(a, b), np.maximum(a, b)


def occlusion(
    centre_m: np.ndarray, points_m: np.ndarray, plane: np.ndarray, planes_y_m: np.ndarray, layout: PlateLayout
) -> tuple[np.ndarray, np.ndarray]:
    """Which targets are hidden, in part or whole, by a plate nearer to the projection centre.

    centre_m: (3,) projection centre; points_m: (N, 3) target points; plane: (N,) plane index. Exact for plates
    in planes Y = const (see `occluders_on_target_plane`): the disc is hidden when the nearest point of a
    projected occluding backing plate lies within its radius, the marker when a projected plate overlaps the
    marker square itself (black border included). A plate that reaches only into the white quiet ring usually
    leaves the marker usable: on the 24 MP renders of configs/modern_camera.yaml all 21 markers whose quiet square
    was covered by 1.4-3.6 % (the ring only) were measured, and none of the 36 whose marker square was touched; on
    paper cases 1-8 this rule predicted the measured counts exactly in six cases, where counting ring overlaps as
    occlusion missed 10-49 measured targets in six. The exception: on paper cases 6 and 7 four of eight
    ring-covered markers had their corners moved by the black occluder and their discs rejected (the run report
    lists them with the rejection). Returns disc_occluded (N,), marker_occluded (N,) bool.
    """
    n = len(points_m)
    disc = np.zeros(n, dtype=bool)
    marker = np.zeros(n, dtype=bool)
    for p, y_target in enumerate(planes_y_m):
        on = plane == p
        if not on.any():
            continue
        txz = points_m[on][:, [0, 2]]
        for q, y_plane in enumerate(planes_y_m):
            y_occ = y_plane - layout.backing_offset_m  # the backing is the largest footprint of a plate
            # an occluder lies strictly between the target and the projection centre
            if q == p or not (y_occ - y_target) * (centre_m[1] - y_occ) > 0:
                continue
            oxz = points_m[plane == q][:, [0, 2]]
            lo, hi = occluders_on_target_plane(
                centre_m, y_occ, oxz + layout.plate_min_m, oxz + layout.plate_max_m, y_target
            )
            # (targets, occluders) pairs: nearest point of each projected rectangle to each disc centre
            nearest = np.clip(txz[:, None, :], lo[None], hi[None])
            dist = np.linalg.norm(nearest - txz[:, None, :], axis=2)
            disc[np.flatnonzero(on)] |= (dist < layout.disc_radius_m).any(axis=1)
            border = layout.quiet_zone_modules * layout.module_m
            qmin = txz + layout.quiet_min_m + border
            qmax = txz + layout.quiet_max_m - border
            overlap = np.all((qmin[:, None] < hi[None]) & (lo[None] < qmax[:, None]), axis=2)
            marker[np.flatnonzero(on)] |= overlap.any(axis=1)
    return disc, marker
