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
    """points_m: (N, 3); cov_m2: (N, 3, 3) a-priori covariance from the observation sigmas; residuals_mm:
    (N, 2k) observed - projected film coordinates (x, z per photo); redundancy: 2k - 3 per point."""

    points_m: np.ndarray
    cov_m2: np.ndarray
    residuals_mm: np.ndarray
    redundancy: int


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
) -> Intersection:
    """Weighted least-squares intersection of the rays of each point seen on k photos (Gauss-Newton on the
    collinearity equations).

    film_mm: (N, k, 2) observed film (x, z); sigma_mm: scalar or (N, k, 2) standard deviations of the
    observations (weights 1/sigma^2). The start, the midpoint of the first two rays, lies within the noise of
    the solution, so a few iterations reach machine precision.
    """
    n, k, _ = film_mm.shape
    sig = np.broadcast_to(np.asarray(sigma_mm, dtype=float), (n, k, 2)).reshape(n, 2 * k)
    obs = film_mm.reshape(n, 2 * k)
    pts = _initial_midpoint(exposures, film_mm)

    def linearise(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        proj = np.concatenate([e.project_film_mm(p)[0] for e in exposures], axis=1)  # (N, 2k)
        jac = np.concatenate([e.film_jacobian_mm_per_m(p) for e in exposures], axis=1)  # (N, 2k, 3)
        return obs - proj, jac

    for _ in range(iterations):
        res, jac = linearise(pts)
        aw = jac / sig[..., None]
        normal = np.einsum("nki,nkj->nij", aw, aw)
        rhs = np.einsum("nki,nk->ni", aw, res / sig)
        step = np.linalg.solve(normal, rhs[..., None])[..., 0]
        pts = pts + step
        if np.abs(step).max() < tol_m:
            break
    res, jac = linearise(pts)
    aw = jac / sig[..., None]
    cov = np.linalg.inv(np.einsum("nki,nkj->nij", aw, aw))
    return Intersection(points_m=pts, cov_m2=cov, residuals_mm=res, redundancy=2 * k - 3)


def normal_case(e1: Exposure, e2: Exposure, film1_mm: np.ndarray, film2_mm: np.ndarray) -> np.ndarray:
    """Equations 4-6 for a normal-case pair: (N, 3) object points from (N, 2) film coordinates per photo."""
    base_m = float(e2.position_m[0] - e1.position_m[0])
    rel = normal_case_intersection_m(film1_mm[:, 0], film1_mm[:, 1], film2_mm[:, 0], film2_mm[:, 1], base_m, e1.c_mm)
    s = e1.position_m
    return np.column_stack([s[0] + rel[0], s[1] - rel[1], s[2] + rel[2]])
