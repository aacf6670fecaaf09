"""Compare stage: measured against predicted accuracy, with the statistics that say whether a difference is real.
Pure numpy/scipy, no I/O.

Measured accuracy is the RMS of triangulated minus true coordinates over the points seen on both photos (pooled
over repetitions). Under the rigorous model each point's error on an axis is N(0, s_i^2), so the sum of squares
is a weighted chi-square; its distribution is approximated by s^2 chi^2_nu / nu with Satterthwaite's effective
degrees of freedom nu = (sum s_i^2)^2 / sum s_i^4, which gives the 95 % interval of measured / predicted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats


def rms_error_m(estimated_m: np.ndarray, true_m: np.ndarray) -> np.ndarray:
    """(3,) RMS over points (and any leading repetition axes) of estimated - true; inputs (..., 3)."""
    err = (estimated_m - true_m).reshape(-1, 3)
    return np.sqrt(np.mean(err**2, axis=0))


def sigma_from_residuals_mm(residuals_mm: np.ndarray, redundancy: int) -> float:
    """Image sigma without truth: sqrt(sum v^2 / (N r)) from intersection residuals (N, 2k) with r = 2k - 3
    redundant observations per point (the y-parallax in the normal case). Unit-weight residuals assumed."""
    n = residuals_mm.shape[0]
    return float(np.sqrt(np.sum(residuals_mm**2) / (n * redundancy)))


def sigma_from_truth_mm(observed_mm: np.ndarray, true_mm: np.ndarray) -> float:
    """Image sigma against truth: RMS of observed - true film coordinates over every coordinate."""
    return float(np.sqrt(np.mean((observed_mm - true_mm) ** 2)))


def effective_dof(per_point_var: np.ndarray, repetitions: int = 1) -> np.ndarray:
    """(3,) Satterthwaite degrees of freedom of a sum of squares of N(0, var_i) over points (N, 3), pooled over
    independent repetitions."""
    v = np.asarray(per_point_var, dtype=float)
    return repetitions * v.sum(axis=0) ** 2 / (v**2).sum(axis=0)


def ratio_interval(nu: np.ndarray, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Central `level` interval of measured RMS / predicted RMS when the prediction is right: sqrt(chi2_nu/nu)."""
    a = (1 - level) / 2
    nu = np.asarray(nu, dtype=float)
    return np.sqrt(stats.chi2.ppf(a, nu) / nu), np.sqrt(stats.chi2.ppf(1 - a, nu) / nu)


@dataclass(frozen=True)
class Verdict:
    """ratio: (3,) measured / predicted; lo, hi: (3,) its 95 % interval under the prediction; inside: (3,) bool."""

    ratio: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @property
    def inside(self) -> np.ndarray:
        return (self.ratio >= self.lo) & (self.ratio <= self.hi)

    @property
    def words(self) -> str:
        if np.all(self.inside):
            return "consistent"
        worse = self.ratio > self.hi
        better = self.ratio < self.lo
        axes = "XYZ"
        parts = []
        if worse.any():
            parts.append("worse than predicted in " + "".join(a for a, w in zip(axes, worse) if w))
        if better.any():
            parts.append("better than predicted in " + "".join(a for a, b in zip(axes, better) if b))
        return "; ".join(parts)


def judge(measured_m: np.ndarray, predicted_m: np.ndarray, nu: np.ndarray, level: float = 0.95) -> Verdict:
    lo, hi = ratio_interval(nu, level)
    return Verdict(ratio=np.asarray(measured_m) / np.asarray(predicted_m), lo=lo, hi=hi)
