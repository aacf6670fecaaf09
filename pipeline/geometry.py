"""Test object, collinearity projection and visibility. Pure numpy, no I/O.

Conventions (docs/dataflow.md): object frame as in the paper (X along the base, Y depth with stations at
Y0 > 0, Z up), metres. Film coordinates (x, z) in mm from the principal point, x along the camera's x_c axis
and z along z_c (in the normal case: x along X, z up). The camera frame's y_c points from the scene back to
the camera, so the collinearity equations read x = -c * x_c / y_c, z = -c * z_c / y_c, exactly as the paper's
equations 4-6 where the relative Y of an object point is negative.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import CameraConfig, CaseConfig, Config, StationConfig, TestObjectConfig


@dataclass(frozen=True)
class TestObject:
    """Targets of the test object.

    points_m: (N, 3) object coordinates; plane: (N,) plane index 0..P-1; target_id: (N,) 0..N-1, numbered
    plane by plane, then by Z row (bottom first), then by X column (left first).
    """

    points_m: np.ndarray
    plane: np.ndarray
    target_id: np.ndarray
    planes_y_m: np.ndarray

    @property
    def n_planes(self) -> int:
        return len(self.planes_y_m)


def build_test_object(spec: TestObjectConfig) -> TestObject:
    xs, zs = spec.x_m.values(), spec.z_m.values()
    zz, xx = np.meshgrid(zs, xs, indexing="ij")  # rows over Z, columns over X
    per_plane = []
    planes = []
    for k, y in enumerate(spec.planes_y_m):
        per_plane.append(np.column_stack([xx.ravel(), np.full(xx.size, y), zz.ravel()]))
        planes.append(np.full(xx.size, k))
    points = np.concatenate(per_plane)
    return TestObject(
        points_m=points,
        plane=np.concatenate(planes),
        target_id=np.arange(len(points)),
        planes_y_m=np.asarray(spec.planes_y_m, dtype=float),
    )


@dataclass(frozen=True)
class Exposure:
    """A camera at a station. position_m: (3,); cam_from_object: (3, 3) rotation."""

    camera: CameraConfig
    position_m: np.ndarray
    cam_from_object: np.ndarray
    coverage_mm: tuple[float, float]

    @classmethod
    def from_station(cls, camera: CameraConfig, station: StationConfig, coverage_mm: tuple[float, float] | None):
        return cls(
            camera=camera,
            position_m=np.asarray(station.position_m, dtype=float),
            cam_from_object=station.cam_from_object,
            coverage_mm=tuple(coverage_mm) if coverage_mm is not None else tuple(camera.format_mm),
        )

    @property
    def c_mm(self) -> float:
        return self.camera.principal_distance_mm


def case_exposures(config: Config, case: CaseConfig) -> tuple[Exposure, Exposure]:
    camera = config.camera(case.camera)
    e1, e2 = (Exposure.from_station(camera, s, case.coverage_mm) for s in case.stations)
    return e1, e2


def to_camera_m(exposure: Exposure, points_m: np.ndarray) -> np.ndarray:
    """(N, 3) object points -> (N, 3) camera-frame coordinates in metres."""
    return (points_m - exposure.position_m) @ exposure.cam_from_object.T


def project_film_mm(exposure: Exposure, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Collinearity projection.

    points_m: (N, 3). Returns film (N, 2) as (x_mm, z_mm) and depth_m (N,) = -y_c (positive in front).
    """
    pc = to_camera_m(exposure, points_m)
    depth_m = -pc[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        film = exposure.c_mm * pc[:, [0, 2]] / depth_m[:, None]
    return film, depth_m


def film_jacobian_mm_per_m(exposure: Exposure, points_m: np.ndarray) -> np.ndarray:
    """(N, 2, 3) derivative of the film coordinates (x_mm, z_mm) w.r.t. the object point (X, Y, Z) in m."""
    pc = to_camera_m(exposure, points_m)
    xc, yc, zc = pc[:, 0], pc[:, 1], pc[:, 2]
    c = exposure.c_mm
    # d/d(pc) of x = -c xc / yc and z = -c zc / yc
    d_cam = np.zeros((len(pc), 2, 3))
    d_cam[:, 0, 0] = -c / yc
    d_cam[:, 0, 1] = c * xc / yc**2
    d_cam[:, 1, 2] = -c / yc
    d_cam[:, 1, 1] = c * zc / yc**2
    return d_cam @ exposure.cam_from_object


def in_format(exposure: Exposure, film_mm: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
    """(N,) bool: in front of the camera and inside the covered film area (edges included).

    The covered area is centred on the principal point, as the paper's coverage tables assume.
    """
    half = np.asarray(exposure.coverage_mm) / 2.0
    # a point exactly on the edge counts as covered; the tolerance absorbs rounding of c * X / D
    tol_mm = 1e-9
    inside = np.all(np.abs(film_mm) <= half + tol_mm, axis=1)
    return inside & (depth_m > 0)


@dataclass(frozen=True)
class StereoView:
    """The targets seen on both photos of a case.

    visible: (N,) bool over all targets; film1_mm, film2_mm: (N, 2) film coordinates on each photo (all
    targets); n_per_plane: (P,) visible count on each plane.
    """

    visible: np.ndarray
    film1_mm: np.ndarray
    film2_mm: np.ndarray
    n_per_plane: np.ndarray


def stereo_view(obj: TestObject, e1: Exposure, e2: Exposure) -> StereoView:
    f1, d1 = project_film_mm(e1, obj.points_m)
    f2, d2 = project_film_mm(e2, obj.points_m)
    visible = in_format(e1, f1, d1) & in_format(e2, f2, d2)
    counts = np.bincount(obj.plane[visible], minlength=obj.n_planes)
    return StereoView(visible=visible, film1_mm=f1, film2_mm=f2, n_per_plane=counts)


def is_normal_case(e1: Exposure, e2: Exposure) -> bool:
    """True when both stations share Y and Z, the base runs along +X and neither camera is rotated.

    Only then do the paper's equations 1-18 (and the simulation through equations 4-6) apply.
    """
    eye = np.eye(3)
    same_level = abs(e1.position_m[1] - e2.position_m[1]) < 1e-9 and abs(e1.position_m[2] - e2.position_m[2]) < 1e-9
    return (
        same_level
        and e2.position_m[0] > e1.position_m[0]
        and np.allclose(e1.cam_from_object, eye, atol=1e-12)
        and np.allclose(e2.cam_from_object, eye, atol=1e-12)
        and e1.c_mm == e2.c_mm
    )
