"""Rotations and frame conventions: object frame, our camera frame, OpenCV's camera frame and the right-handed world.

Object frame: X along the base, Y depth (stations at Y > 0 looking towards -Y), Z up; metres. Left-handed.
Camera frame (x_c, y_c, z_c): x_c along film x (right), z_c along film z (up), y_c from the scene back to the
camera, so a point in front has y_c < 0 and the collinearity equations read x = -c x_c / y_c, z = -c z_c / y_c.
OpenCV camera frame: X right, Y down, Z forward. The right-handed world handed to OpenCV (and to the renderer) is
`WORLD_FROM_OBJECT @ P_object`.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .model import CameraError

# Both matrices have determinant -1: each converts between our left-handed frames and a right-handed one.
CV_FROM_CAM = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]])
WORLD_FROM_OBJECT = np.diag([1.0, -1.0, 1.0])

_ORTHONORMAL_TOL = 1e-9


def cross_matrix(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) [v]x, with [v]x w = v x w: the derivative of a rotation, R [delta]x, and of a cross
    product by its first factor."""
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return out


def cam_from_object(rotation_deg) -> np.ndarray:
    """(3, 3) rotation taking object-frame vectors to camera-frame vectors.

    rotation_deg: (omega, phi, kappa) in degrees about the object X, Z and Y axes, applied in that order:
    cam_from_object = R_y(kappa) @ R_z(phi) @ R_x(omega). All zero is the normal case (optical axis along -Y).
    """
    om, ph, ka = (math.radians(float(a)) for a in rotation_deg)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(om), math.sin(om)], [0.0, -math.sin(om), math.cos(om)]])
    rz = np.array([[math.cos(ph), math.sin(ph), 0.0], [-math.sin(ph), math.cos(ph), 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[math.cos(ka), 0.0, -math.sin(ka)], [0.0, 1.0, 0.0], [math.sin(ka), 0.0, math.cos(ka)]])
    return ry @ rz @ rx


def _check_rotation(r: np.ndarray, what: str) -> np.ndarray:
    r = np.asarray(r, dtype=float)
    if r.shape != (3, 3):
        raise CameraError(f"{what}: expected a (3, 3) rotation matrix, found shape {r.shape}; fix: pass a 3 x 3 array")
    err = np.max(np.abs(r @ r.T - np.eye(3)))
    det = np.linalg.det(r)
    if not (err < _ORTHONORMAL_TOL and det > 0):
        raise CameraError(
            f"{what}: expected an orthonormal matrix with determinant +1, found |R R^T - I| = {err:.3g} and "
            f"det = {det:.6g}; fix: build it with cam_from_object(rotation_deg) or re-orthonormalise it"
        )
    return r


def rotation_deg_from(cam_from_object: np.ndarray) -> tuple[float, float, float]:
    """(omega, phi, kappa) in degrees with cam_from_object(...) equal to the given (3, 3) rotation.

    phi is returned in [-90, 90], omega and kappa in (-180, 180]. At phi = +-90 only omega + kappa (or their
    difference) is defined; kappa = 0 is chosen there.
    """
    r = _check_rotation(cam_from_object, "rotation_deg_from")
    # Row 1 of R_y R_z R_x is (-sin phi, cos phi cos omega, cos phi sin omega), column 0 is cos phi (cos ka, ., sin ka).
    cos_ph = math.hypot(r[1, 1], r[1, 2])
    phi = math.atan2(-r[1, 0], cos_ph)
    if cos_ph > 1e-12:
        omega = math.atan2(r[1, 2], r[1, 1])
        kappa = math.atan2(r[2, 0], r[0, 0])
    else:
        # Gimbal lock: with kappa = 0 row 2 is (0, -sin omega, cos omega).
        omega = math.atan2(-r[2, 1], r[2, 2])
        kappa = 0.0
    return math.degrees(omega), math.degrees(phi), math.degrees(kappa)


def opencv_pose(cam_from_object: np.ndarray, position_m) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV extrinsics of a camera at `position_m` (3,) in the object frame with rotation `cam_from_object` (3, 3).

    Returns (rvec (3,), tvec (3,)) such that cv2.projectPoints(WORLD_FROM_OBJECT @ P_object, rvec, tvec, K, dist)
    reproduces CameraModel.project(P_object, cam_from_object, position_m) for (K, dist) = CameraModel.to_opencv().
    tvec is in metres, like the points.
    """
    r = _check_rotation(cam_from_object, "opencv_pose")
    c = np.asarray(position_m, dtype=float).reshape(3)
    # P_cv = CV_FROM_CAM R (P - C) with P = WORLD_FROM_OBJECT P_world (the matrix is its own inverse).
    cv_from_world = CV_FROM_CAM @ r @ WORLD_FROM_OBJECT
    tvec = -cv_from_world @ (WORLD_FROM_OBJECT @ c)
    rvec, _ = cv2.Rodrigues(np.ascontiguousarray(cv_from_world))
    return rvec.reshape(3), tvec


def pose_from_opencv(rvec, tvec) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of `opencv_pose`: (rvec (3,), tvec (3,)) -> (cam_from_object (3, 3), position_m (3,))."""
    cv_from_world, _ = cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3, 1))
    # CV_FROM_CAM and WORLD_FROM_OBJECT are symmetric and orthogonal, hence their own inverses.
    r = CV_FROM_CAM @ cv_from_world @ WORLD_FROM_OBJECT
    position_m = -WORLD_FROM_OBJECT @ (cv_from_world.T @ np.asarray(tvec, dtype=float).reshape(3))
    return r, position_m
