"""An exposure: a camera model plus an exterior orientation (projection centre, rotation). The normal case is
one orientation among others, not a special path. Pure numpy.

Conventions (docs/dataflow.md): object frame as in the paper (X along the base, Y depth with stations at
Y0 > 0, Z up), metres. Ideal film coordinates (x, z) in mm from the principal point along the camera's x_c and
z_c axes; collinearity x = -c x_c / y_c, z = -c z_c / y_c, as the paper's equations 4-6.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import CameraConfig, CaseConfig, Config, StationConfig
from .model import CameraModel


@dataclass(frozen=True)
class Exposure:
    """A camera at a station. camera: its interior orientation, imaged over the case's coverage (the image's
    width and height); position_m: (3,); cam_from_object: (3, 3) rotation; coverage_mm: the film area the
    paper's coverage test counts, centred on the principal point."""

    camera: CameraModel
    position_m: np.ndarray
    cam_from_object: np.ndarray
    coverage_mm: tuple[float, float]

    @classmethod
    def from_station(cls, camera: CameraConfig, station: StationConfig, coverage_mm: tuple[float, float] | None):
        return cls(
            camera=CameraModel.of(camera, coverage_mm),
            position_m=np.asarray(station.position_m, dtype=float),
            cam_from_object=station.cam_from_object,
            coverage_mm=tuple(coverage_mm) if coverage_mm is not None else tuple(camera.format_mm),
        )

    @property
    def c_mm(self) -> float:
        return self.camera.principal_distance_mm

    def project_film_mm(self, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Collinearity: (N, 3) object points -> ideal film (N, 2) (x_mm, z_mm) and depth_m (N,) = -y_c
        (positive in front)."""
        return self.camera.film_from_camera((points_m - self.position_m) @ self.cam_from_object.T)

    def project_px(self, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) object points -> (N, 2) OpenCV pixels where they image (distortion included), (N,) depth_m."""
        film_mm, depth_m = self.project_film_mm(points_m)
        return self.camera.pixel_from_ideal(film_mm), depth_m

    def film_jacobian_mm_per_m(self, points_m: np.ndarray) -> np.ndarray:
        """(N, 2, 3) d(ideal film x_mm, z_mm) / d(object X, Y, Z) in m."""
        return self.camera.film_jacobian_mm_per_m(points_m, self.cam_from_object, self.position_m)


def case_exposures(config: Config, case: CaseConfig) -> tuple[Exposure, ...]:
    """One Exposure per station of the case, in order (two for a stereo case)."""
    camera = config.camera(case.camera)
    return tuple(Exposure.from_station(camera, s, case.coverage_mm) for s in case.stations)


def is_normal_case(e1: Exposure, e2: Exposure) -> bool:
    """True when both stations share Y and Z, the base runs along +X, neither camera is rotated and the lens is
    the same. Only then do the paper's equations 1-18 (and the simulation through equations 4-6) apply."""
    eye = np.eye(3)
    same_level = abs(e1.position_m[1] - e2.position_m[1]) < 1e-9 and abs(e1.position_m[2] - e2.position_m[2]) < 1e-9
    return (
        same_level
        and e2.position_m[0] > e1.position_m[0]
        and np.allclose(e1.cam_from_object, eye, atol=1e-12)
        and np.allclose(e2.cam_from_object, eye, atol=1e-12)
        and e1.c_mm == e2.c_mm
    )
