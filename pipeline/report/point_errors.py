"""Per-point predicted covariances and the measured errors normalised by them: what the error ellipses and the
QQ plot show. Pure numpy."""

from __future__ import annotations

import numpy as np
from scipy import stats

from ..accuracy.covariance import intersection_covariance_m2, weighted_intersection_covariance_m2

MM2_PER_M2 = 1e6


def point_covariances_mm2(exposures, points_m: np.ndarray, film_cov_mm2: np.ndarray | None = None,
                          sigma_mm: float | None = None) -> np.ndarray:  # fmt: skip
    """(N, 3, 3) rigorous covariance in mm² of each point's least-squares intersection: weighted by the
    detector's film covariances film_cov_mm2 (N, k, 2, 2) when they are given and finite (image mode predicts at
    them), else at one image σ sigma_mm (comparator mode, or detections without covariances). The Jacobians are
    taken at the true points (N, 3): the intersection's own estimate differs by the error, ~1e-6 of it."""
    jac = [e.film_jacobian_mm_per_m(points_m) for e in exposures]
    if film_cov_mm2 is not None and np.all(np.isfinite(film_cov_mm2)):
        return weighted_intersection_covariance_m2(jac, film_cov_mm2) * MM2_PER_M2
    if sigma_mm is None:
        raise ValueError("point covariances: expected the film covariances or an image sigma, found neither")
    return intersection_covariance_m2(jac, sigma_mm) * MM2_PER_M2


def normalised_errors(errors_mm: np.ndarray, cov_mm2: np.ndarray) -> np.ndarray:
    """(N, 3) error / predicted σ per point and axis: N(0, 1) per entry when the prediction is right."""
    return errors_mm / np.sqrt(np.diagonal(cov_mm2, axis1=1, axis2=2))


def mahalanobis2(errors_mm: np.ndarray, cov_mm2: np.ndarray) -> np.ndarray:
    """(N,) e^T C^-1 e of errors (N, d) under covariances (N, d, d): chi²_d when the prediction is right."""
    return np.einsum("ni,ni->n", errors_mm, np.linalg.solve(cov_mm2, errors_mm[..., None])[..., 0])


def ellipse_axes(cov: np.ndarray, level: float = 0.95) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The `level` ellipses of 2-D covariances (N, 2, 2): full widths and heights (N,) along the major and minor
    axes, and the major axis's angle (N,) in degrees from the first coordinate towards the second."""
    values, vectors = np.linalg.eigh(cov)  # ascending: [:, 1] is the major axis
    k = stats.chi2.ppf(level, 2)
    width = 2 * np.sqrt(k * np.maximum(values[:, 1], 0.0))
    height = 2 * np.sqrt(k * np.maximum(values[:, 0], 0.0))
    angle = np.degrees(np.arctan2(vectors[:, 1, 1], vectors[:, 0, 1]))
    return width, height, angle


def normal_quantiles(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The standard normal's plotting positions for n sorted values (Blom: (i − 3/8) / (n + 1/4)) and the
    pointwise 95 % band of each order statistic (the i-th of n uniforms is Beta(i, n − i + 1)): three (n,)."""
    i = np.arange(1, n + 1)
    q = stats.norm.ppf((i - 0.375) / (n + 0.25))
    lo = stats.norm.ppf(stats.beta.ppf(0.025, i, n - i + 1))
    hi = stats.norm.ppf(stats.beta.ppf(0.975, i, n - i + 1))
    return q, lo, hi
