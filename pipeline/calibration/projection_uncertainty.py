"""How far the image of a fixed point in the camera frame moves when the interior orientation is redrawn from its
covariance: the calibration's projection uncertainty, the figure mrcal reports for a calibrated camera.

Two figures. `projection_uncertainty_px` holds the camera frame and redraws the interior orientation alone: it
counts, for instance, the principal point's whole sigma, although a shifted principal point with a rotated camera
images the field almost as well. `network_projection_uncertainty_px` fixes the point in the field instead, seen
through every photo of the camera, and averages: mrcal's "mean-frames" definition to first order. It carries the
strong correlation between the interior orientation and the photos' rotations, and is what a user of the
calibrated camera meets. Pure numpy/OpenCV.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..adjustment.self_calibration import (
    Network,
    SelfCalibration,
    intrinsics_columns,
    opencv_intrinsics,
    projection_blocks,
)


def intrinsics_jacobian(theta: np.ndarray, points_cam: np.ndarray) -> np.ndarray:
    """(N, 2, 12) d(pixel) / d(INTRINSICS) of camera-frame points (N, 3) (OpenCV's frame) with theta (12,)."""
    k, dist = opencv_intrinsics(theta)
    _, jac = cv2.projectPoints(points_cam.astype(np.float64), np.zeros(3), np.zeros(3), k, dist)
    return intrinsics_columns(jac.reshape(len(points_cam), 2, -1), theta)


def camera_points(theta: np.ndarray, uv_px: np.ndarray, distance: float | None) -> np.ndarray:
    """(N, 3) camera-frame points that image at uv_px (N, 2), at `distance` along the ray (None: far, 1e6)."""
    k, dist = opencv_intrinsics(theta)
    xy = cv2.undistortPoints(np.asarray(uv_px, dtype=np.float64).reshape(-1, 1, 2), k, dist).reshape(-1, 2)
    rays = np.column_stack([xy, np.ones(len(xy))])
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    return rays * (1e6 if distance is None else distance)


def projection_uncertainty_px(
    theta: np.ndarray, cov: np.ndarray, uv_px: np.ndarray, distance: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """(worst (N,), rms (N,)) in pixels at uv_px (N, 2): sqrt of the larger eigenvalue and sqrt(trace / 2) of
    J cov J^T, cov (12, 12) the INTRINSICS covariance (zero rows for fixed parameters)."""
    jac = intrinsics_jacobian(theta, camera_points(theta, uv_px, distance))
    return _worst_rms(jac @ cov @ jac.transpose(0, 2, 1))


def _worst_rms(c2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    eig = np.linalg.eigvalsh(c2)
    return np.sqrt(np.clip(eig[:, -1], 0, None)), np.sqrt(np.clip(np.trace(c2, axis1=1, axis2=2) / 2, 0, None))


def network_projection_uncertainty_px(
    sc: SelfCalibration, net: Network, camera: int, uv_px: np.ndarray, distance: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """(worst (N,), rms (N,)) in pixels at uv_px (N, 2) of camera `camera`: the point at `distance` along each
    pixel's ray is carried into the field through every photo of the camera, and the mean of its images over those
    photos is propagated with the adjustment's whole covariance (interior orientation, poses and their
    correlations)."""
    est, lay = sc.estimate, sc.layout
    theta = est.intrinsics[camera]
    p_cam = camera_points(theta, uv_px, distance)
    photos = [p for p in range(net.n_photos) if net.camera_of_photo[p] == camera and np.any(net.photo == p)]
    jac = np.zeros((len(p_cam), 2, lay.n))
    for p in photos:
        s, k = net.station_of_photo[p], net.member_of_photo[p]
        r, t = est.photo_pose(s, k)
        world = (p_cam - t) @ cv2.Rodrigues(r)[0]  # R^T (p - t), row-wise
        _, blocks, _ = projection_blocks(est, lay, s, k, camera, world)
        for block, columns in blocks:
            use = columns >= 0
            jac[:, :, columns[use]] += block[:, :, use]
    jac /= len(photos)
    return _worst_rms(jac @ sc.cov @ jac.transpose(0, 2, 1))
