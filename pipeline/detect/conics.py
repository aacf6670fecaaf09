"""Conics of imaged circles: the ellipse of a plate circle under a homography, the two plane normals whose
sections of the viewing cone are circles, and the image of the circle's centre as the pole of the plate's
vanishing line (projective geometry: the perspective eccentricity, exact). Camera matrices are the ideal
(undistorted) pinhole K of `camera.model.CameraModel.k_matrix`."""

from __future__ import annotations

import math

import numpy as np

from .markers import apply_h


def circle_image_conic(image_from_plate: np.ndarray, radius_m: float) -> np.ndarray:
    """(3, 3) image conic (x^T C x = 0, homogeneous pixels) of the plate circle of radius_m about (0, 0)."""
    c_plate = np.diag([1.0, 1.0, -(radius_m**2)])
    hinv = np.linalg.inv(image_from_plate)
    return hinv.T @ c_plate @ hinv


def ellipse_from_conic(conic: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre (2,) and symmetric positive-definite M (2, 2) with ellipse = {centre + M n : |n| = 1}."""
    a = conic[:2, :2]
    centre = -np.linalg.solve(a, conic[:2, 2])
    k = -(conic[2, 2] + conic[:2, 2] @ centre)  # (x - c)^T A (x - c) = k
    q = a / k  # (x - c)^T Q (x - c) = 1, Q = M^-2
    w, v = np.linalg.eigh(q)
    if w.min() <= 0:
        raise ValueError("not an ellipse")
    m = v @ np.diag(1.0 / np.sqrt(w)) @ v.T
    return centre, m


def conic_from_ellipse(centre: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(3, 3) conic of {centre + M n : |n| = 1}."""
    n = np.linalg.inv(m)
    q = n.T @ n
    t = np.eye(3)
    t[:2, 2] = -centre
    c = np.zeros((3, 3))
    c[:2, :2] = q
    c[2, 2] = -1.0
    return t.T @ c @ t


def circle_normals(conic: np.ndarray, k_matrix: np.ndarray) -> np.ndarray:
    """(2, 3) the two unit normals (OpenCV camera frame) of planes whose sections of the cone through the image
    conic (3, 3) are circles: n = a e1 ± b e3 from the eigen-decomposition l1 >= l2 > 0 > l3 of K^T C K, with
    a = sqrt((l1 - l2) / (l1 - l3)), b = sqrt((l2 - l3) / (l1 - l3)). Checked against known poses in tests."""
    k = k_matrix
    q = k.T @ conic @ k
    w, vec = np.linalg.eigh(q)
    if (w > 0).sum() == 1:
        w = -w
    order = np.argsort(w)[::-1]
    w, vec = w[order], vec[:, order]
    l1, l2, l3 = w
    a = math.sqrt(max(l1 - l2, 0.0) / (l1 - l3))
    b = math.sqrt(max(l2 - l3, 0.0) / (l1 - l3))
    return np.array([a * vec[:, 0] + b * vec[:, 2], a * vec[:, 0] - b * vec[:, 2]])


def centre_from_normal(conic: np.ndarray, k_matrix: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(2,) image of a circle's centre: the pole, w.r.t. its image conic, of the vanishing line K^-T n of its
    plane (a circle's centre is the pole of the line at infinity; projection keeps poles and polars)."""
    line = np.linalg.inv(k_matrix).T @ normal
    p = np.linalg.solve(conic, line)
    return p[:2] / p[2]


def eccentricity_px(image_from_plate: np.ndarray, radius_m: float) -> np.ndarray:
    """(2,) centre of the image ellipse of the plate circle minus the image of the circle's centre: what a
    fitted ellipse centre must be corrected by. Zero when the plate is parallel to the image plane."""
    centre, _ = ellipse_from_conic(circle_image_conic(image_from_plate, radius_m))
    return centre - apply_h(image_from_plate, np.zeros((1, 2)))[0]
