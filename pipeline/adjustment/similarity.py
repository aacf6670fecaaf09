"""Least-squares 3-D similarity (absolute orientation of a model): target ~ s R source + t. Pure numpy/scipy.

Seven parameters, reduced to the weighted centre of gravity c of the source control points as Hallert does:

    target = s R (source - c) + t_c,        t = t_c - s R c

p = (s, delta_x, delta_y, delta_z, t_cx, t_cy, t_cz): the scale (1), a rotation vector delta (rad) applied on
the target side at the solution (R -> exp([delta]x) R, so its covariance is that of a small rotation about the
estimate, with no gimbal lock as Euler angles would have), and t_c (m), the image of the centre of gravity.
[delta]x is the algebraic cross-product matrix: nothing depends on the frames' handedness (the object and model
frames here are left-handed, see camera/frames.py). With isotropic weights the normal matrix is block diagonal in
(s), (delta), (t_c) -- the reason for reducing to the centre of gravity: the translation is then uncorrelated
with scale and rotation, and var(t_c) = sigma^2 / n.

The target coordinates carry the error (Gauss-Markov). When the source carries it instead (model coordinates
measured, control given), weight with its covariance mapped into the target frame, s^2 R C R^T (for isotropic
model errors just sigma_m = s sigma_model): to first order that is the same adjustment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..camera.frames import cross_matrix
from ..errors import AdjustmentError
from .checks import checked_covariances

N_PARAMETERS = 7
# The second singular value of the centred control points below this fraction of the first: collinear, the
# rotation about their line is undetermined (a relative test, so it holds at any scale).
_COLLINEAR_RATIO = 1e-8


@dataclass(frozen=True)
class Similarity:
    """target = scale * target_from_source @ (source - source_centroid_m) + target_centroid_m.

    scale: s; target_from_source: (3, 3) rotation R; source_centroid_m: (3,) the weighted centre of gravity c of
    the source control points; target_centroid_m: (3,) t_c, its image; cov_prior: (7, 7) covariance of
    (s, delta (3) rad, t_c (3) m) from the given weights (sigma0 = 1); sigma0: a-posteriori standard deviation of
    unit weight, sqrt(sum of weighted squared residuals / redundancy); redundancy: 3n - 7; residuals_m: (n, 3)
    target - fitted at the control points; iterations: Gauss-Newton steps taken (0 for the closed form alone).
    """

    scale: float
    target_from_source: np.ndarray
    source_centroid_m: np.ndarray
    target_centroid_m: np.ndarray
    cov_prior: np.ndarray
    sigma0: float
    redundancy: int
    residuals_m: np.ndarray
    iterations: int = 0

    @property
    def translation_m(self) -> np.ndarray:
        """(3,) t of target = s R source + t."""
        return self.target_centroid_m - self.scale * self.target_from_source @ self.source_centroid_m

    @property
    def cov(self) -> np.ndarray:
        """(7, 7) a-posteriori covariance of (s, delta, t_c): sigma0^2 cov_prior."""
        return self.sigma0**2 * self.cov_prior

    def apply(self, source_m) -> np.ndarray:
        """(M, 3) source points -> (M, 3) target points."""
        p = _points(source_m, "apply: source_m")
        return self.scale * (p - self.source_centroid_m) @ self.target_from_source.T + self.target_centroid_m


def _points(a, what: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise AdjustmentError(f"{what}: expected an (N, 3) array, found shape {arr.shape}; fix: reshape to (-1, 3)")
    if not np.all(np.isfinite(arr)):
        bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
        raise AdjustmentError(
            f"{what}: expected finite coordinates, found NaN or inf in rows {bad[:10].tolist()}; fix: drop those "
            "points (unmeasured or failed intersections) before the fit"
        )
    return arr


def _weight_matrices(n: int, sigma_m, cov_m2) -> tuple[np.ndarray, bool]:
    """(n, 3, 3) weight matrices C^-1 and whether every one is a multiple of the identity (closed form exact)."""
    if cov_m2 is not None:
        cov = checked_covariances(cov_m2, (n, 3, 3), "fit_similarity", "cov_m2", "control point (3 x 3)")
        w = np.linalg.inv(cov)
        iso = np.allclose(w, np.trace(w, axis1=1, axis2=2)[:, None, None] / 3 * np.eye(3), rtol=1e-12, atol=0)
        return w, bool(iso)
    sig = np.asarray(sigma_m, dtype=float)
    if sig.ndim == 0 or sig.shape == (n,):
        sig = np.broadcast_to(sig.reshape(-1, 1) if sig.ndim else sig, (n, 3))
    if sig.shape != (n, 3) or not np.all(np.isfinite(sig)) or np.any(sig <= 0):
        raise AdjustmentError(
            f"fit_similarity: expected sigma_m a positive scalar, ({n},) or ({n}, 3), found shape {sig.shape} with "
            f"values {np.ravel(sig)[:6].tolist()}; fix: pass positive standard deviations in m"
        )
    w = np.zeros((n, 3, 3))
    w[:, [0, 1, 2], [0, 1, 2]] = 1.0 / sig**2
    return w, bool(np.all(sig == sig[:, :1]))


def similarity_jacobian(source_m, scale: float, target_from_source, source_centroid_m) -> np.ndarray:
    """(M, 3, 7) d(target)/d(s, delta, t_c) at (M, 3) source points, for the parameterisation of this module."""
    p = _points(source_m, "similarity_jacobian: source_m")
    u = (p - np.asarray(source_centroid_m, dtype=float)) @ np.asarray(target_from_source, dtype=float).T
    jac = np.zeros((len(p), 3, N_PARAMETERS))
    jac[:, :, 0] = u
    jac[:, :, 1:4] = -scale * cross_matrix(u)  # d(delta x s u)/d delta
    jac[:, :, 4:7] = np.eye(3)
    return jac


def _closed_form(target: np.ndarray, source: np.ndarray, w: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Weighted Umeyama/Horn about the weighted centres of gravity: (s, R, t_c), exact for scalar weights w (n,)."""
    ws = w / w.sum()
    a = source - ws @ source
    b = target - ws @ target
    u, sv, vt = np.linalg.svd((b * ws[:, None]).T @ a)
    d = np.array([1.0, 1.0, 1.0 if np.linalg.det(u @ vt) >= 0 else -1.0])  # proper even if a reflection fits best
    rot = (u * d) @ vt
    scale = float(sv @ d / np.sum(ws * np.sum(a * a, axis=1)))
    return scale, rot, ws @ target


def fit_similarity(
    target_m,
    source_m,
    sigma_m: np.ndarray | float = 1.0,
    cov_m2: np.ndarray | None = None,
    iterations: int = 20,
    tol: float = 1e-13,
) -> Similarity:
    """Least squares target ~ s R source + t about the weighted centre of gravity; source/target (n, 3), n >= 3.

    Weights: cov_m2 (n, 3, 3) the covariance of each target point (full 3 x 3), else sigma_m a scalar, (n,) or
    (n, 3) standard deviations (m). Isotropic weights (scalar or (n,) sigma, or covariances that are multiples of
    the identity) are solved in closed form (weighted Umeyama), which is then the exact minimum; otherwise
    Gauss-Newton on (s, delta, t_c) starts from the closed form with the mean variances as scalar weights and
    stops when the largest step is below tol (relative for s, rad for delta, m / scale of the points for t_c).
    The weighted centre of gravity uses those scalar weights (trace of each weight matrix / 3).
    """
    target = _points(target_m, "fit_similarity: target_m")
    source = _points(source_m, "fit_similarity: source_m")
    n = len(source)
    if target.shape != source.shape:
        raise AdjustmentError(
            f"fit_similarity: expected target and source with the same shape, found {target.shape} and "
            f"{source.shape}; fix: pass the same control points, in the same order, in both frames"
        )
    if n < 3:
        raise AdjustmentError(
            f"fit_similarity: expected at least 3 control points for the 7 parameters (3 fix them, more give "
            f"redundancy), found {n}; fix: add control points"
        )
    weights, isotropic = _weight_matrices(n, sigma_m, cov_m2)
    w_scalar = np.trace(weights, axis1=1, axis2=2) / 3.0
    centred = source - (w_scalar / w_scalar.sum()) @ source
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[0] == 0.0 or sv[1] < _COLLINEAR_RATIO * sv[0]:
        ratio = sv[1] / sv[0] if sv[0] > 0 else 0.0
        raise AdjustmentError(
            f"fit_similarity: expected control points not all on one line (the rotation about it is undetermined), "
            f"found them collinear (second singular value of the centred source points {ratio:.3g} x the first); "
            "fix: add a control point off the line"
        )

    scale, rot, t_c = _closed_form(target, source, w_scalar)
    centroid = (w_scalar / w_scalar.sum()) @ source
    extent_m = float(sv[0] / np.sqrt(n))
    steps = 0
    if not isotropic:
        for it in range(1, iterations + 1):
            steps = it
            jac = similarity_jacobian(source, scale, rot, centroid)
            res = target - (scale * (source - centroid) @ rot.T + t_c)
            normal = np.einsum("nai,nab,nbj->ij", jac, weights, jac)
            step = np.linalg.solve(normal, np.einsum("nai,nab,nb->i", jac, weights, res))
            scale += step[0]
            rot = Rotation.from_rotvec(step[1:4]).as_matrix() @ rot
            t_c = t_c + step[4:]
            size = np.abs(np.concatenate([[step[0] / scale], step[1:4], step[4:] / (scale * extent_m)]))
            if size.max() < tol:
                break
        else:
            raise AdjustmentError(
                f"fit_similarity: expected Gauss-Newton to converge within {iterations} iterations, found steps still "
                f"{size.max():.3g}; fix: check the weights for extreme anisotropy or gross errors in the control points"
            )
    jac = similarity_jacobian(source, scale, rot, centroid)
    res = target - (scale * (source - centroid) @ rot.T + t_c)
    normal = np.einsum("nai,nab,nbj->ij", jac, weights, jac)
    redundancy = 3 * n - N_PARAMETERS
    omega = float(np.einsum("na,nab,nb->", res, weights, res))
    return Similarity(
        scale=float(scale),
        target_from_source=rot,
        source_centroid_m=centroid,
        target_centroid_m=t_c,
        cov_prior=np.linalg.inv(normal),
        sigma0=float(np.sqrt(omega / redundancy)),
        redundancy=redundancy,
        residuals_m=res,
        iterations=steps,
    )


def transformed_covariance_m2(
    similarity: Similarity, source_m, source_cov_m2: np.ndarray | None = None, a_posteriori: bool = True
) -> np.ndarray:
    """(M, 3, 3) covariance of similarity.apply(source_m) for (M, 3) points not among the control points.

    J C_p J^T from the parameters (a-posteriori sigma0^2 cov_prior, or cov_prior with a_posteriori=False) plus
    s^2 R C R^T from the points' own model covariance source_cov_m2 (M, 3, 3), taken as given (not rescaled) and
    independent of the control points' errors. Check points that were also control points are correlated with
    the parameters; this ignores that.
    """
    p = _points(source_m, "transformed_covariance_m2: source_m")
    jac = similarity_jacobian(p, similarity.scale, similarity.target_from_source, similarity.source_centroid_m)
    cov_p = similarity.cov if a_posteriori else similarity.cov_prior
    out = jac @ cov_p @ jac.transpose(0, 2, 1)
    if source_cov_m2 is not None:
        c = np.asarray(source_cov_m2, dtype=float)
        if c.shape != (len(p), 3, 3):
            raise AdjustmentError(
                f"transformed_covariance_m2: expected source_cov_m2 of shape ({len(p)}, 3, 3), found {c.shape}; "
                "fix: pass one 3 x 3 covariance per point, or None"
            )
        r = similarity.target_from_source
        out = out + similarity.scale**2 * (r @ c @ r.T)
    return out
