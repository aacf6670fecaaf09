"""Eq. 17 of seed 002 and its Table 11: the mean standard errors S_U, S_V, S_W, S_P of adjusted point coordinates
from the covariance diagonal, and the ratio RMSE / S at check points with its interval under "the covariance is
right". Pure numpy/scipy, no I/O. Coordinates in mm (any one unit works when used throughout).

Eq. 17: S_U = sqrt(sum S_hat_U,i / n_U), ..., S_P = sqrt(S_U^2 + S_V^2), with S_hat the diagonal elements of the
covariance matrix of the adjusted pass-point coordinates: variances, so S is the quadratic mean of the standard
errors (a square root of a mean of standard errors would not be a length). n_U, n_V, n_W differ when some
coordinates are not unknowns (control fixed in plan or height only).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from ..errors import AdjustmentError

_AXES = {"U": (0,), "V": (1,), "W": (2,), "P": (0, 1)}


@dataclass(frozen=True)
class Eq17Precision:
    S_U_mm: float
    S_V_mm: float
    S_W_mm: float
    S_P_mm: float
    n_U: int
    n_V: int
    n_W: int


def _checked(name: str, arr, shape: tuple[int, ...] | None = None, positive: bool = False) -> np.ndarray:
    a = np.asarray(arr, dtype=float)
    bad = a.ndim != 2 or a.shape[1] != 3 or a.shape[0] == 0 or (shape is not None and a.shape != shape)
    if bad or not np.all(np.isfinite(a)) or (positive and np.any(a <= 0)):
        want = f"shape {shape}" if shape is not None else "shape (n, 3)"
        raise AdjustmentError(
            f"check_point_precision: expected {name} of {want} (U, V, W per point) with finite"
            f"{' positive' if positive else ''} entries, found shape {a.shape}; fix: one row per point"
        )
    return a


def eq17_standard_errors_mm(cov_diag_mm2: np.ndarray) -> Eq17Precision:
    """Eq. 17 from the covariance diagonal (n, 3) of the adjusted points' U, V, W (mm^2); NaN marks a coordinate
    that was not an unknown, left out of its axis's n."""
    c = np.asarray(cov_diag_mm2, dtype=float)
    if c.ndim != 2 or c.shape[1] != 3 or np.any(c[np.isfinite(c)] < 0) or np.any(np.all(np.isnan(c), axis=0)):
        raise AdjustmentError(
            f"eq17_standard_errors_mm: expected variances (n, 3) >= 0 with at least one per axis (NaN = not an "
            f"unknown), found shape {c.shape}; fix: pass the diagonal of the points' covariance, in mm^2"
        )
    s = np.sqrt(np.nanmean(c, axis=0))
    n = np.sum(~np.isnan(c), axis=0)
    return Eq17Precision(float(s[0]), float(s[1]), float(s[2]), float(np.hypot(s[0], s[1])), *map(int, n))


@dataclass(frozen=True)
class CheckPointRatio:
    """One column of Table 11: the check points' RMSE (S-bar) over eq. 17's S at the same points."""

    axis: str  # "U", "V", "W", or "P" (plan: U and V together)
    S_mm: float
    rmse_mm: float
    ratio: float  # rmse / S
    lo: float  # interval of the ratio at `level` when the covariance is right
    hi: float
    dof: float  # Satterthwaite's (tr C)^2 / tr(C^2) of the sum of squares
    p: float  # two-sided, equal tails

    @property
    def inside(self) -> bool:
        return self.lo < self.ratio < self.hi


def check_point_ratios(
    errors_mm: np.ndarray, cov_diag_mm2: np.ndarray, level: float = 0.95, cov_mm2: np.ndarray | None = None
) -> dict[str, CheckPointRatio]:
    """Table 11's S-bar / S per axis U, V, W and in plan P, from check-point discrepancies errors_mm (n_c, 3)
    (adjusted minus given) and the covariance diagonal of the same points' adjusted coordinates (n_c, 3) -- plus
    the given coordinates' own variances where they are not errorless.

    Under "the covariance is right" each discrepancy is N(0, s_i^2) and RMSE^2 / S^2 = sum e^2 / sum s^2 is a
    weighted chi-square, approximated by chi2_nu / nu with nu = (sum s^2)^2 / sum s^4 (n_c per axis and 2 n_c in
    plan when the s_i are equal). Adjusted points are correlated (they share the orientations), which lowers nu:
    pass their joint covariance cov_mm2 (3 n_c, 3 n_c), point-major (U, V, W of point 0, then point 1, ...), and nu
    becomes (tr C)^2 / tr(C^2) of each axis's block. The seed compares S over all pass points with the RMSE at the
    check points ("not so rigorous"); here S is taken at the check points themselves, so the interval applies.

    Four intervals at 95 % all holding is not a 95 % event (U, V, W alone: ~86 % if independent): to ask "inside on
    every axis" at 5 %, use level = 0.95 ** (1 / 3) on U, V, W.
    """
    e = _checked("errors_mm", errors_mm)
    c = _checked("cov_diag_mm2", cov_diag_mm2, e.shape, positive=True)
    n = e.shape[0]
    if cov_mm2 is not None:
        full = np.asarray(cov_mm2, dtype=float)
        if full.shape != (3 * n, 3 * n) or not np.all(np.isfinite(full)):
            raise AdjustmentError(
                f"check_point_ratios: expected cov_mm2 of shape {(3 * n, 3 * n)}, found {full.shape}; fix: the joint "
                "covariance of the check points' U, V, W, point-major"
            )
    a = (1 - level) / 2
    out = {}
    for axis, cols in _AXES.items():
        s2 = c[:, cols].sum()
        if cov_mm2 is None:
            nu = s2**2 / np.sum(c[:, cols] ** 2)
        else:
            idx = (3 * np.arange(n)[:, None] + np.array(cols)[None, :]).ravel()
            block = full[np.ix_(idx, idx)]
            nu = np.trace(block) ** 2 / np.sum(block * block.T)
        r2 = np.sum(e[:, cols] ** 2) / s2
        lo, hi = np.sqrt(stats.chi2.ppf([a, 1 - a], nu) / nu)
        p = min(1.0, 2 * min(stats.chi2.cdf(r2 * nu, nu), stats.chi2.sf(r2 * nu, nu)))
        s = np.sqrt(s2 / n)
        out[axis] = CheckPointRatio(
            axis, float(s), float(np.sqrt(r2) * s), float(np.sqrt(r2)), float(lo), float(hi), float(nu), float(p)
        )
    return out
