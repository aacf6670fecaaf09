"""The rigorous prediction: covariance of the least-squares intersection of rays, for any orientation."""

from __future__ import annotations

import numpy as np


def intersection_covariance_m2(jacobians_mm_per_m: list[np.ndarray], sigma_mm: float) -> np.ndarray:
    """Covariance of the least-squares intersection of rays: sigma^2 (A^T A)^-1 per point.

    jacobians_mm_per_m: one (N, 2, 3) array per photo, d(film x, z)/d(X, Y, Z). Returns (N, 3, 3) in m^2.
    Any exterior orientation; in the normal case its diagonal equals equations 7-9 squared.
    """
    a = np.concatenate(jacobians_mm_per_m, axis=1)  # (N, 2k, 3)
    normal = np.einsum("nki,nkj->nij", a, a)
    return sigma_mm**2 * np.linalg.inv(normal)


def weighted_intersection_covariance_m2(jacobians_mm_per_m: list[np.ndarray], cov_mm2: np.ndarray) -> np.ndarray:
    """Covariance (N, 3, 3) m^2 of the least-squares intersection weighted by each observation's own covariance:
    (A^T C^-1 A)^-1 with jacobians_mm_per_m one (N, 2, 3) per photo and cov_mm2 (N, k, 2, 2)."""
    a = np.stack(jacobians_mm_per_m, axis=1)  # (N, k, 2, 3)
    w = np.linalg.inv(cov_mm2)
    normal = np.einsum("nkai,nkab,nkbj->nij", a, w, a)
    return np.linalg.inv(normal)


def rms_sigma_m(covariances_m2: np.ndarray) -> np.ndarray:
    """(3,) RMS over points of the standard deviations in a stack of (N, 3, 3) covariances."""
    return np.sqrt(np.mean(np.diagonal(covariances_m2, axis1=1, axis2=2), axis=0))
