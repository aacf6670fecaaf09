"""Intersection: object points from the ideal film coordinates of k photos. Pure numpy, no I/O.

Two estimators: the paper's normal-case equations 4-6 (`normal_case`) and the rigorous weighted least-squares
intersection of the collinearity rays for any exterior orientation (`intersect_lsq`), each point with its
covariance and image residuals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..accuracy.abdel_aziz import normal_case_intersection_m
from ..camera.exposure import Exposure


@dataclass(frozen=True)
class Intersection:
    """points_m: (N, 3); cov_m2: (N, 3, 3) a-priori covariance from the observations' covariances (unit weight
    when none were given); residuals_mm: (N, 2k) observed - projected film coordinates (x, z per photo);
    weighted_residuals: (N, 2k) the same whitened by the observations' covariances (sum of squares ~ chi2 with
    `redundancy` dof per point when they are right); redundancy: 2k - 3 per point."""

    points_m: np.ndarray
    cov_m2: np.ndarray
    residuals_mm: np.ndarray
    redundancy: int
    weighted_residuals: np.ndarray | None = None

    def variance_factor(self) -> float:
        """sigma0^2 = sum of squared weighted residuals / total redundancy: 1 when the observations' covariances
        are right; the factor they are off by otherwise."""
        w = self.weighted_residuals if self.weighted_residuals is not None else self.residuals_mm
        return float(np.sum(w * w) / (len(w) * self.redundancy))


def _whitener(n: int, k: int, sigma_mm, cov_mm2) -> np.ndarray:
    """(N, k, 2, 2) W with W C W^T = I for each observation's covariance C: the inverse Cholesky factor of
    cov_mm2 (N, k, 2, 2), or diag(1 / sigma) of sigma_mm (scalar or (N, k, 2))."""
    if cov_mm2 is not None:
        return np.linalg.inv(np.linalg.cholesky(np.asarray(cov_mm2, dtype=float)))
    sig = np.broadcast_to(np.asarray(sigma_mm, dtype=float), (n, k, 2))
    out = np.zeros((n, k, 2, 2))
    out[..., 0, 0], out[..., 1, 1] = 1.0 / sig[..., 0], 1.0 / sig[..., 1]
    return out


def _initial_midpoint(exposures: list[Exposure], film_mm: np.ndarray) -> np.ndarray:
    """(N, 3) midpoint of the closest approach of the rays of the first two photos."""
    dirs = []
    for j, e in enumerate(exposures[:2]):
        d_cam = e.camera.camera_from_film(film_mm[:, j])
        dirs.append(d_cam @ e.cam_from_object)  # object_from_cam = cam_from_object.T, applied to rows
    p1, p2 = exposures[0].position_m, exposures[1].position_m
    d1, d2 = dirs
    w = p1 - p2
    a, b, c = (d1 * d1).sum(1), (d1 * d2).sum(1), (d2 * d2).sum(1)
    d, e_ = d1 @ w, d2 @ w
    den = a * c - b * b
    s = (b * e_ - c * d) / den
    t = (a * e_ - b * d) / den
    return 0.5 * ((p1 + s[:, None] * d1) + (p2 + t[:, None] * d2))


def intersect_lsq(
    exposures: list[Exposure],
    film_mm: np.ndarray,
    sigma_mm: np.ndarray | float = 1.0,
    iterations: int = 10,
    tol_m: float = 1e-10,
    cov_mm2: np.ndarray | None = None,
) -> Intersection:
    """Weighted least-squares intersection of the rays of each point seen on k photos (Gauss-Newton on the
    collinearity equations).

    film_mm: (N, k, 2) observed film (x, z); weights from cov_mm2 (N, k, 2, 2), each observation's full 2 x 2
    covariance (the detector's), else from sigma_mm, a scalar or (N, k, 2) standard deviations. The start, the
    midpoint of the first two rays, lies within the noise of the solution, so a few iterations reach machine
    precision.
    """
    n, k, _ = film_mm.shape
    whiten = _whitener(n, k, sigma_mm, cov_mm2)
    obs = film_mm.reshape(n, 2 * k)
    pts = _initial_midpoint(exposures, film_mm)

    def linearise(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        proj = np.concatenate([e.project_film_mm(p)[0] for e in exposures], axis=1)  # (N, 2k)
        jac = np.concatenate([e.film_jacobian_mm_per_m(p) for e in exposures], axis=1)  # (N, 2k, 3)
        res = obs - proj
        aw = (whiten @ jac.reshape(n, k, 2, 3)).reshape(n, 2 * k, 3)  # stacked matmul: 3.5x einsum's speed here
        rw = np.einsum("nkab,nkb->nka", whiten, res.reshape(n, k, 2)).reshape(n, 2 * k)
        return res, aw, rw

    for _ in range(iterations):
        _, aw, rw = linearise(pts)
        normal = np.einsum("nki,nkj->nij", aw, aw)
        rhs = np.einsum("nki,nk->ni", aw, rw)
        step = np.linalg.solve(normal, rhs[..., None])[..., 0]
        pts = pts + step
        if np.abs(step).max() < tol_m:
            break
    res, aw, rw = linearise(pts)
    cov = np.linalg.inv(np.einsum("nki,nkj->nij", aw, aw))
    return Intersection(points_m=pts, cov_m2=cov, residuals_mm=res, redundancy=2 * k - 3, weighted_residuals=rw)


def normal_case(e1: Exposure, e2: Exposure, film1_mm: np.ndarray, film2_mm: np.ndarray) -> np.ndarray:
    """Equations 4-6 for a normal-case pair: (N, 3) object points from (N, 2) film coordinates per photo."""
    base_m = float(e2.position_m[0] - e1.position_m[0])
    rel = normal_case_intersection_m(film1_mm[:, 0], film1_mm[:, 1], film2_mm[:, 0], film2_mm[:, 1], base_m, e1.c_mm)
    s = e1.position_m
    return np.column_stack([s[0] + rel[0], s[1] - rel[1], s[2] + rel[2]])


def sandwich_covariance_m2(
    exposures: list[Exposure], points_m: np.ndarray, weight_cov_mm2: np.ndarray, true_cov_mm2: np.ndarray
) -> np.ndarray:
    """(N, 3, 3) covariance of the weighted least-squares intersection at points_m (N, 3) when its weights come
    from weight_cov_mm2 (N, k, 2, 2) but the observations' real covariance is true_cov_mm2 (N, 2k, 2k), the
    terms between photos included: G C Gᵀ with G = (Aᵀ W A)⁻¹ Aᵀ W, W the block-diagonal inverse of the weights.
    Equal to cov_m2 of `intersect_lsq` when true_cov_mm2 is the block diagonal of weight_cov_mm2."""
    n, k = weight_cov_mm2.shape[:2]
    jac = np.concatenate([e.film_jacobian_mm_per_m(points_m) for e in exposures], axis=1)  # (N, 2k, 3)
    w = np.zeros((n, 2 * k, 2 * k))
    inv = np.linalg.inv(weight_cov_mm2)
    for j in range(k):
        w[:, 2 * j : 2 * j + 2, 2 * j : 2 * j + 2] = inv[:, j]
    atw = np.einsum("nki,nkl->nil", jac, w)  # (N, 3, 2k)
    gain = np.linalg.solve(np.einsum("nil,nlj->nij", atw, jac), atw)
    return np.einsum("nik,nkl,njl->nij", gain, true_cov_mm2, gain)
