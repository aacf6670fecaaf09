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


def ratio_interval(nu: np.ndarray, level: float = 0.95, nu_sigma: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Central `level` interval of measured RMS / predicted RMS when the prediction is right.

    With a known image sigma the squared ratio is chi2_nu / nu. When the prediction uses a sigma estimated from
    nu_sigma independent residuals (the y-parallaxes, independent of the x-parallax and z-sum errors that make
    the measured error), the squared ratio is F(nu, nu_sigma) instead.
    """
    a = (1 - level) / 2
    nu = np.asarray(nu, dtype=float)
    if nu_sigma is None:
        return np.sqrt(stats.chi2.ppf(a, nu) / nu), np.sqrt(stats.chi2.ppf(1 - a, nu) / nu)
    return np.sqrt(stats.f.ppf(a, nu, nu_sigma)), np.sqrt(stats.f.ppf(1 - a, nu, nu_sigma))


def ratio_p_value(ratio: np.ndarray, nu: np.ndarray, nu_sigma: float | None = None) -> np.ndarray:
    """Two-sided p-value (3,) of measured / predicted under the prediction: how often a ratio at least this far
    from 1 (in the distribution's own tails) arises when the prediction is right. chi2_nu / nu, or F(nu, nu_sigma)
    when the prediction's sigma was estimated (see ratio_interval)."""
    r2 = np.asarray(ratio, dtype=float) ** 2
    nu = np.asarray(nu, dtype=float)
    if nu_sigma is None:
        cdf, sf = stats.chi2.cdf(r2 * nu, nu), stats.chi2.sf(r2 * nu, nu)
    else:
        cdf, sf = stats.f.cdf(r2, nu, nu_sigma), stats.f.sf(r2, nu, nu_sigma)
    return np.minimum(1.0, 2.0 * np.minimum(cdf, sf))


def calibration(p_values: np.ndarray, level: float = 0.95) -> dict[str, object]:
    """Across cases, whether the verdicts as a whole behave as they should when every prediction is right.

    p_values: (cases, 3). Per axis the cases are independent, so their p-values are uniform under the
    predictions: `outside` (3,) counts p < 1 - level (expected (1 - level) x cases each, binomial tail
    `p_outside` (3,)), and `p_uniform` (3,) is the Kolmogorov-Smirnov test of uniformity. The three axes of
    one case share the parallax error, so they are not pooled."""
    p = np.asarray(p_values, dtype=float)
    n = p.shape[0]
    outside = (p < 1 - level).sum(axis=0)
    return {
        "cases": n,
        "outside": outside,
        "expected": (1 - level) * n,
        "p_outside": stats.binom.sf(outside - 1, n, 1 - level),
        "p_uniform": np.array([stats.kstest(p[:, k], "uniform").pvalue for k in range(p.shape[1])]),
    }


@dataclass(frozen=True)
class Verdict:
    """ratio: (3,) measured / predicted; lo, hi: (3,) its 95 % interval under the prediction; inside: (3,) bool;
    p_value: (3,) two-sided p-value of the ratio under the prediction."""

    ratio: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    p_value: np.ndarray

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


def judge(
    measured_m: np.ndarray, predicted_m: np.ndarray, nu: np.ndarray, level: float = 0.95, nu_sigma: float | None = None
) -> Verdict:
    lo, hi = ratio_interval(nu, level, nu_sigma)
    ratio = np.asarray(measured_m) / np.asarray(predicted_m)
    return Verdict(ratio=ratio, lo=lo, hi=hi, p_value=ratio_p_value(ratio, nu, nu_sigma))


def repetitions_for(nu_one: np.ndarray, halfwidth: float, cap: int, level: float = 0.95) -> int:
    """Repetitions needed for the `level` interval of measured / predicted to be within +-halfwidth on every axis.

    nu_one: (3,) effective degrees of freedom of one repetition. Half-width ~ z / sqrt(2 nu).
    """
    z = stats.norm.ppf(0.5 + level / 2)
    need = (z / halfwidth) ** 2 / 2
    return int(min(cap, max(1, np.ceil(need / np.min(nu_one)))))


def repetition_correlation(residuals_mm: list[np.ndarray], ids: list[np.ndarray]) -> float:
    """Fraction of the residual variance that the repetitions share (intra-class correlation, >= 0), from the
    intersection residuals (N_k, 2k) of each repetition over the points measured in all of them.

    Image-mode repetitions are new sensor-noise realisations of one render: the render's remaining sampling
    noise and the detector's deterministic residue are the same in each, so K repetitions are worth
    K / (1 + (K - 1) rho) independent ones. The residual of a point is one number in the normal case (the
    y-parallax) spread over its coordinates; it is taken along the residuals' main direction. One-way ANOVA:
    rho = (MSB - MSW) / (MSB + (K - 1) MSW)."""
    k = len(residuals_mm)
    if k < 2:
        return 0.0
    common = ids[0]
    for i in ids[1:]:
        common = np.intersect1d(common, i)
    if len(common) < 3:
        return 0.0
    rows = []
    for r, i in zip(residuals_mm, ids):
        pos = {int(t): j for j, t in enumerate(i)}
        rows.append(r[[pos[int(t)] for t in common]])
    _, _, vt = np.linalg.svd(np.concatenate(rows), full_matrices=False)
    s = np.stack([r @ vt[0] for r in rows], axis=1)  # (N, K)
    n = len(common)
    msb = k * np.var(s.mean(axis=1), ddof=1)
    msw = np.sum((s - s.mean(axis=1, keepdims=True)) ** 2) / (n * (k - 1))
    return float(max(0.0, (msb - msw) / (msb + (k - 1) * msw)))
