"""Absolute orientation of a photogrammetric model: the 7-parameter similarity object_from_model fitted on control
points, and the rigorous covariance of every transformed point. Pure numpy, no I/O.

Errors are on both sides of the fit: the control's object coordinates carry their survey noise (N(0, sigma_c) per
coordinate), the model coordinates the relative orientation's errors. The fit weights each control point by the
sum, sigma_c^2 I + s^2 R C_j R^T with C_j its model covariance (the source's error mapped into the target frame,
adjustment/similarity.py), per point; the model points' correlation through the relative orientation is left out
of the weights -- the estimate stays unbiased -- and taken into the propagation, which is exact to first order for
the estimator used:

    P_j - P_j,true = s R dm_j + J_j dp,     dp = G (e - s R dm_C),     G = (A^T W A)^-1 A^T W

dm the model points' errors (joint covariance from the relative orientation, its parameters' error common to all),
e the control noise, A the similarity's Jacobian at the control, J_j at point j. The datum flows through it: the
model is in photo 1's camera frame with the base as unit length; the similarity brings scale, rotation and
translation from the control, so the object coordinates' errors are those of the relative orientation and of the
control together, with nothing fixed by the known stations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import AdjustmentError
from .relative import RelativeOrientation
from .similarity import Similarity, fit_similarity, similarity_jacobian

# Weight passes: the weights need s and R, which the first (unit-weight) fit gives to ~1e-4; one more pass makes
# the weights' own error second order.
_WEIGHT_PASSES = 2
# Gauss-Newton's stop (relative scale, rad, m per scale of the points): well above the ~1e-12 steps that
# rounding leaves with anisotropic weights, far below any error of an orientation.
_TOL = 1e-10
# The unit-weight fit's sigma0 against the weights' standard deviations beyond which the model cannot be the
# object's shape (a chi-square this far out has probability ~0 for any redundancy): a wrong relative orientation
# or a wrong control point, said plainly before Gauss-Newton diverges on it.
_MAX_SIGMA0 = 30.0


@dataclass(frozen=True)
class AbsoluteOrientation:
    """A model brought into the object frame by its control.

    object_from_model: the fitted Similarity; control_index: (n,) rows of the control among the model points;
    points_m: (N, 3) object coordinates of every model point; cov_m2: (3N, 3N) a-priori joint covariance of their
    errors, point-major (X, Y, Z of point 0, then point 1, ...), from the film covariances as the relative
    orientation took them (sigma0 = 1) and the control sigma; own_cov_m2: (N, 3, 3) each point's own intersection
    error in the object frame (the orientation held fixed), s^2 R C_own R^T: Hallert's pointing error i."""

    object_from_model: Similarity
    control_index: np.ndarray
    points_m: np.ndarray
    cov_m2: np.ndarray
    own_cov_m2: np.ndarray

    @property
    def sigma_m(self) -> np.ndarray:
        """(N, 3) standard deviations of X, Y, Z."""
        return np.sqrt(np.diag(self.cov_m2)).reshape(-1, 3)


def _blocks(matrix: np.ndarray, n: int) -> np.ndarray:
    """(3n, 3n) block-diagonal with the (3, 3) matrix n times."""
    return np.kron(np.eye(n), matrix)


def _check_fit(fit: Similarity, cov_m2: np.ndarray) -> None:
    """Refuse a model whose shape the control contradicts (module constant _MAX_SIGMA0)."""
    chi2 = float(np.einsum("na,nab,nb->", fit.residuals_m, np.linalg.inv(cov_m2), fit.residuals_m))
    sigma0 = np.sqrt(chi2 / fit.redundancy) if fit.redundancy > 0 else 0.0
    if sigma0 > _MAX_SIGMA0:
        worst = float(np.sqrt(np.max(np.sum(fit.residuals_m**2, axis=1))))
        raise AdjustmentError(
            f"absolute_orientation: expected the model to fit the control within its errors, found sigma0 "
            f"{sigma0:.3g} against the control and model covariances (largest residual {worst:.3g} m): the relative "
            "orientation did not find the photos' geometry -- with every measured point on one plane the "
            "coplanarity condition has a second solution, the base along the plane's normal -- or a control point "
            "is wrong; fix: measure points at several depths on both photos, and check the control ids"
        )


def absolute_orientation(
    relative: RelativeOrientation, control_index, control_m, control_sigma_m: float
) -> AbsoluteOrientation:
    """object_from_model fitted on the control and every model point transformed, with the joint covariance.

    relative: the pair's relative orientation (its model points and their covariance); control_index: (n,) rows of
    the control points among relative.model_points_m; control_m: (n, 3) their object coordinates as given (with
    their survey noise); control_sigma_m: that noise's standard deviation per coordinate (0: exact control).
    """
    model = relative.model_points_m
    idx = np.asarray(control_index, dtype=int)
    control = np.asarray(control_m, dtype=float)
    if idx.ndim != 1 or control.shape != (len(idx), 3) or len(np.unique(idx)) != len(idx):
        raise AdjustmentError(
            f"absolute_orientation: expected distinct control rows (n,) and their object coordinates (n, 3), found "
            f"{idx.shape} rows and {control.shape} coordinates; fix: one row per control point"
        )
    if not control_sigma_m >= 0:
        raise AdjustmentError(
            f"absolute_orientation: expected control_sigma_m >= 0, found {control_sigma_m}; fix: give the control's "
            "standard deviation per coordinate in m"
        )
    n, n_all = len(idx), len(model)
    joint = relative.joint_model_cov_prior_m2()
    rows = (3 * idx[:, None] + np.arange(3)).ravel()  # the control's rows in the joint covariance
    c_model = np.stack([joint[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] for k in idx])
    fit = fit_similarity(control, model[idx])
    for it in range(_WEIGHT_PASSES):
        sr = fit.scale * fit.target_from_source
        weights_cov = control_sigma_m**2 * np.eye(3) + sr @ c_model @ sr.T
        if it == 0:
            _check_fit(fit, weights_cov)
        fit = fit_similarity(control, model[idx], cov_m2=weights_cov, tol=_TOL)
    sr = fit.scale * fit.target_from_source
    a = similarity_jacobian(model[idx], fit.scale, fit.target_from_source, fit.source_centroid_m).reshape(3 * n, 7)
    w = np.zeros((3 * n, 3 * n))
    for k in range(n):
        w[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = np.linalg.inv(weights_cov[k])
    gain = np.linalg.solve(a.T @ w @ a, a.T @ w)  # (7, 3n): dp = gain (e - s R dm_C)
    jac = similarity_jacobian(model, fit.scale, fit.target_from_source, fit.source_centroid_m).reshape(3 * n_all, 7)
    from_model = _blocks(sr, n_all)
    from_model[:, rows] -= jac @ gain @ _blocks(sr, n)
    from_control = jac @ gain
    cov = from_model @ joint @ from_model.T + control_sigma_m**2 * from_control @ from_control.T
    own = sr @ relative.model_own_cov_prior_m2 @ sr.T
    return AbsoluteOrientation(
        object_from_model=fit,
        control_index=idx,
        points_m=fit.apply(model),
        cov_m2=0.5 * (cov + cov.T),
        own_cov_m2=own,
    )
