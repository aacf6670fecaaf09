"""The collinearity equations of a bundle: ideal film coordinates of object points on photos with their
derivatives by each photo's exterior orientation and by the points. Pure numpy, no I/O.

A photo's rotation is cam_from_object = R_y(kappa) R_z(phi) R_x(omega) (camera/frames.py). The adjustment
linearises it not in (omega, phi, kappa) but in a small rotation delta (rad) about the object axes,
R -> R exp([delta]x): phi = +-90 deg (a camera looking along +-X, two photos of every convergent ring) is a gimbal
lock of the angles, where omega and kappa turn about the same axis and the normal equations lose a rank, while
delta is regular everywhere. The angles are recovered from R (frames.rotation_deg_from), and a covariance is
carried over to them by d(omega, phi, kappa) / d delta (`angles_from_delta`). The six photo elements of the
normal equations are therefore (delta_x, delta_y, delta_z, X0, Y0, Z0).

With J = D R the derivative by the point (D = d film / d p_c):

    p_c = R exp([delta]x) (P - C),   d film / dP = J,   d film / dC = -J,   d film / d delta = -J [P - C]x.

The projection is CameraModel.film_from_camera. J is CameraModel.film_jacobian_mm_per_m's, written out here for
all photos at once: the model's takes one photo at a time, and a loop over the photos cost as much as the rest
of an iteration. The tests hold the two equal, and the other derivatives to finite differences.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..camera.frames import cam_from_object, cross_matrix
from ..camera.model import CameraModel

N_EXTERIOR = 6  # delta_x, delta_y, delta_z (rad), X0, Y0, Z0 (m)

# R^T dR/dangle for the elementary rotations of frames.cam_from_object, as axis vectors g ([g]x = R^T dR/dangle):
# omega about object X at the right end of the product, phi about Z after R_x, kappa about Y after both.
_GX = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
_GZ = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
_GY = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])


def rotation_increment(delta_rad: np.ndarray) -> np.ndarray:
    """(P, 3) rotation vectors -> (P, 3, 3) exp([delta]x) (Rodrigues), exact for any size."""
    theta = np.linalg.norm(delta_rad, axis=1)
    k = cross_matrix(delta_rad)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a[:, None, None] * k + b[:, None, None] * (k @ k)


def rotation_matrices(angles_rad: np.ndarray) -> np.ndarray:
    """(P, 3) (omega, phi, kappa) in rad -> (P, 3, 3) cam_from_object."""
    return np.stack([cam_from_object(np.degrees(a)) for a in np.asarray(angles_rad, dtype=float)]).reshape(-1, 3, 3)


def angles_from_delta(angles_rad: np.ndarray) -> np.ndarray:
    """(P, 3) angles -> (P, 3, 3) d(omega, phi, kappa) / d delta at each photo's attitude; inf/NaN entries at the
    gimbal lock phi = +-90 deg, where the angles have no covariance."""
    m = np.empty((len(angles_rad), 3, 3))  # d delta / d angles: column i is g_i
    for j, (om, ph, ka) in enumerate(np.asarray(angles_rad, dtype=float)):
        rx = cam_from_object((np.degrees(om), 0.0, 0.0))
        r = cam_from_object(np.degrees((om, ph, ka)))
        for i, g in enumerate((_GX, rx.T @ _GZ @ rx, r.T @ _GY @ r)):
            m[j, :, i] = (g[2, 1], g[0, 2], g[1, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        det = np.linalg.det(m)
        out = np.full_like(m, np.nan)
        ok = np.abs(det) > 1e-12
        out[ok] = np.linalg.inv(m[ok])
    return out


def project_with_jacobians(
    cameras: Sequence[CameraModel],
    cam_from_object: np.ndarray,
    position_m: np.ndarray,
    points_m: np.ndarray,
    obs_photo: np.ndarray,
    obs_point: np.ndarray,
    jacobians: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Ideal film coordinates of every observation and their derivatives.

    cameras: one CameraModel per photo; cam_from_object: (P, 3, 3); position_m: (P, 3); points_m: (N, 3);
    obs_photo, obs_point: (M,) the photo and point of each observation. Returns film_mm (M, 2), depth_m (M,)
    (> 0 in front) and, when `jacobians`, d film / d (delta, C) (M, 2, 6) in mm per rad and mm per m and d film / d
    point (M, 2, 3) in mm per m; else None, None. The projection is each camera's `film_from_camera`, once per
    distinct camera model.
    """
    rot = cam_from_object[obs_photo]  # (M, 3, 3)
    rel = points_m[obs_point] - position_m[obs_photo]
    pc = (rot @ rel[:, :, None])[:, :, 0]
    film = np.empty((len(pc), 2))
    depth = np.empty(len(pc))
    c = np.empty(len(pc))
    for cam, photos in _by_camera(cameras).items():
        idx = np.flatnonzero(np.isin(obs_photo, photos)) if len(photos) < len(cameras) else slice(None)
        film[idx], depth[idx] = cam.film_from_camera(pc[idx])
        c[idx] = cam.principal_distance_mm
    if not jacobians:
        return film, depth, None, None
    # d film / dP = D R with D = d film / d p_c = (-c / y_c) [[1, -x_c / y_c, 0], [0, -z_c / y_c, 1]]: written out
    # on the rows of R, twice as fast as stacked (2, 3) @ (3, 3) products
    x, y, z = pc.T
    s = (-c / y)[:, None]
    jac_pt = np.empty((len(pc), 2, 3))
    jac_pt[:, 0] = s * (rot[:, 0] - (x / y)[:, None] * rot[:, 1])
    jac_pt[:, 1] = s * (rot[:, 2] - (z / y)[:, None] * rot[:, 1])
    jac_ext = np.empty((len(pc), 2, N_EXTERIOR))
    for r in range(2):
        jac_ext[:, r, :3] = np.cross(rel, jac_pt[:, r])  # row r of -J [P - C]x is (P - C) x J_r
    jac_ext[:, :, 3:] = -jac_pt  # moving the station moves the image opposite to moving the point
    return film, depth, jac_ext, jac_pt


def _by_camera(cameras: Sequence[CameraModel]) -> dict[CameraModel, list[int]]:
    """The photos of each distinct camera model (equal models share a key)."""
    out: dict[CameraModel, list[int]] = {}
    for j, cam in enumerate(cameras):
        out.setdefault(cam, []).append(j)
    return out
