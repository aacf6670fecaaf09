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


def quadratic_form_dof(cov: np.ndarray | list[np.ndarray]) -> float:
    """Satterthwaite degrees of freedom (tr C)^2 / tr(C^2) of a sum of squares of jointly normal errors with
    covariance C (n, n): its mean tr C and variance 2 tr(C^2) are those of tr C chi2_nu / nu. For uncorrelated
    errors (C diagonal) it is effective_dof; errors that share a component (check points after one similarity)
    are worth fewer. A list of covariances C_k (n_k, n_k) is independent blocks (repetitions) pooled into one sum:
    (sum tr C_k)^2 / sum tr(C_k^2), without building the block-diagonal matrix."""
    blocks = [np.asarray(c, dtype=float) for c in (cov if isinstance(cov, list) else [cov])]
    return float(sum(np.trace(c) for c in blocks) ** 2 / sum(np.sum(c * c.T) for c in blocks))


def quadratic_form_correlation(cov: np.ndarray | list[np.ndarray], groups: list) -> np.ndarray:
    """(g, g) correlation of the sums of squares over the index groups of jointly normal errors with covariance
    cov (n, n): Cov(S_a, S_b) = 2 ||C_ab||_F^2 (sum_of_squares_correlation for correlated points). A list of
    independent blocks C_k pools their sums (the groups then a list per block of the g index arrays)."""
    blocks = [np.asarray(c, dtype=float) for c in (cov if isinstance(cov, list) else [cov])]
    per_block = groups if isinstance(cov, list) else [groups]
    m = sum(np.array([[np.sum(c[np.ix_(a, b)] ** 2) for b in g] for a in g]) for c, g in zip(blocks, per_block))
    d = np.sqrt(np.diag(m))
    return m / np.outer(d, d)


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


def sidak_level(level: float, tests: int) -> float:
    """Per-test level whose `tests` independent tests hold jointly at `level`: level ** (1 / tests)."""
    return float(level ** (1.0 / tests))


# Normal draws for the joint null distribution of the three axes' ratios: fixed, so verdicts are reproducible
_JOINT_DRAWS = np.random.default_rng(20240614).standard_normal((100_000, 3))


def ratio_correlation(nu: np.ndarray, corr_ss: np.ndarray | None, nu_sigma: float | None) -> np.ndarray:
    """(3, 3) correlation of the axes' log ratios log(measured / predicted) under the prediction.

    nu: (3,) dof of the axes' sums of squares; corr_ss: (3, 3) correlation of those sums (None: independent);
    nu_sigma: dof of a sigma estimated for all three (None: known). To first order Var(log r_k) = 1 / (2 nu_k)
    + 1 / (2 nu_sigma) and Cov(log r_j, log r_k) = corr_ss_jk / (2 sqrt(nu_j nu_k)) + 1 / (2 nu_sigma): a shared
    estimated sigma correlates the axes strongly, which makes Šidák's independent-axes level conservative (3.0 %
    false alarms instead of 5 % on paper case 12 in image mode, tests/test_statistics.py)."""
    nu = np.asarray(nu, dtype=float)
    corr = np.eye(len(nu)) if corr_ss is None else np.asarray(corr_ss, dtype=float)
    shared = 0.0 if nu_sigma is None else 1.0 / (2.0 * nu_sigma)
    cov = corr / (2.0 * np.sqrt(np.outer(nu, nu))) + shared
    sd = np.sqrt(np.diag(cov))
    return cov / np.outer(sd, sd)


def _max_abs_normal(corr: np.ndarray) -> np.ndarray:
    """(draws,) max_k |Z_k| for Z ~ N(0, corr), from the fixed draws."""
    w, v = np.linalg.eigh(corr)
    root = v * np.sqrt(np.clip(w, 0.0, None))
    return np.abs(_JOINT_DRAWS[:, : len(corr)] @ root.T).max(axis=1)


def joint_axis_level(corr: np.ndarray, level: float = 0.95, max_abs: np.ndarray | None = None) -> float:
    """Per-axis two-sided level at which all axes inside holds with probability `level`, for axes whose normal
    scores have correlation `corr` (3, 3) (Gaussian copula on the exact per-axis distributions). Equals Šidák's
    level ** (1/3) for independent axes and `level` for perfectly correlated ones. max_abs: _max_abs_normal(corr)
    when already computed."""
    c = float(np.quantile(_max_abs_normal(corr) if max_abs is None else max_abs, level))
    return float(2.0 * stats.norm.cdf(c) - 1.0)


@dataclass(frozen=True)
class Verdict:
    """ratio: (3,) measured / predicted; lo, hi: (3,) its 95 % interval per axis under the prediction; p_value:
    (3,) two-sided p-value per axis; joint_lo, joint_hi: (3,) the per-axis intervals at the joint level (the
    axes' correlation taken into account: `joint_axis_level`), inside all three of which the ratio falls with
    probability 0.95 when the prediction is right; p_joint: the probability, under the prediction, of a smallest
    per-axis p-value at least this small. The verdict is that joint test: a case is "consistent" with probability
    0.95 under a right prediction (the three per-axis 95 % intervals together: 0.88-0.92)."""

    ratio: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    p_value: np.ndarray
    joint_lo: np.ndarray
    joint_hi: np.ndarray
    p_joint: float

    @property
    def inside(self) -> np.ndarray:
        """(3,) bool: inside the per-axis 95 % interval."""
        return (self.ratio >= self.lo) & (self.ratio <= self.hi)

    @property
    def inside_joint(self) -> np.ndarray:
        """(3,) bool: inside the axis's Šidák interval (all three: the joint 95 % test passes)."""
        return (self.ratio >= self.joint_lo) & (self.ratio <= self.joint_hi)

    @property
    def words(self) -> str:
        if np.all(self.inside_joint):
            return "consistent"
        worse = self.ratio > self.joint_hi
        better = self.ratio < self.joint_lo
        axes = "XYZ"
        parts = []
        if worse.any():
            parts.append("worse than predicted in " + "".join(a for a, w in zip(axes, worse) if w))
        if better.any():
            parts.append("better than predicted in " + "".join(a for a, b in zip(axes, better) if b))
        return "; ".join(parts)


def judge(
    measured_m: np.ndarray,
    predicted_m: np.ndarray,
    nu: np.ndarray,
    level: float = 0.95,
    nu_sigma: float | None = None,
    corr_ss: np.ndarray | None = None,
) -> Verdict:
    """The verdict on measured / predicted (3,) with nu (3,) degrees of freedom of the measured sums of squares,
    nu_sigma those of an estimated prediction sigma (F instead of chi-square), corr_ss (3, 3) the correlation of
    the axes' sums of squares (`sum_of_squares_correlation`; None: independent)."""
    ratio = np.asarray(measured_m) / np.asarray(predicted_m)
    lo, hi = ratio_interval(nu, level, nu_sigma)
    corr = ratio_correlation(nu, corr_ss, nu_sigma)
    max_abs = _max_abs_normal(corr)
    joint_lo, joint_hi = ratio_interval(nu, joint_axis_level(corr, level, max_abs), nu_sigma)
    p = ratio_p_value(ratio, nu, nu_sigma)
    p_joint = float(np.mean(max_abs >= stats.norm.isf(np.min(p) / 2.0)))
    return Verdict(ratio=ratio, lo=lo, hi=hi, p_value=p, joint_lo=joint_lo, joint_hi=joint_hi, p_joint=p_joint)


def sum_of_squares_correlation(cov_m2: np.ndarray) -> np.ndarray:
    """(3, 3) correlation of the axes' sums of squared errors over points with covariances cov_m2 (N, 3, 3) (one
    or more repetitions stacked): Cov(S_j, S_k) = 2 sum_i C_i,jk^2 for normal errors."""
    c2 = (np.asarray(cov_m2) ** 2).sum(axis=0)
    d = np.sqrt(np.diag(c2))
    return c2 / np.outer(d, d)


def repetitions_for(nu_one: np.ndarray, halfwidth: float, cap: int, level: float = 0.95,
                    nu_sigma_one: float | None = None) -> int:  # fmt: skip
    """Repetitions needed for the `level` interval of measured / predicted to be within +-halfwidth on every axis.

    nu_one: (3,) effective degrees of freedom of one repetition's measured sums of squares; nu_sigma_one: those of
    one repetition's estimate of the prediction's sigma when it is estimated (the F interval of image mode), None
    when it is known (chi-square). The ratio is a square root of chi2_nu / nu, or of F(nu, nu_sigma), whose
    standard deviation is ~ sqrt(1 / (2 nu) + 1 / (2 nu_sigma)): K repetitions divide both by K.
    """
    z = stats.norm.ppf(0.5 + level / 2)
    per_rep = 1.0 / (2.0 * np.min(nu_one)) + (0.0 if nu_sigma_one is None else 1.0 / (2.0 * nu_sigma_one))
    return int(min(cap, max(1, np.ceil(per_rep * (z / halfwidth) ** 2))))


def effective_repetitions(k: int, rho: float) -> float:
    """What K repetitions sharing a correlation rho are worth for a sum of squares about a known zero (an RMS
    against truth, or a sigma from residuals): K / (1 + (K - 1) rho^2). Var(e_k^2) = 2 s^4 and Cov(e_k^2, e_l^2)
    = 2 rho^2 s^4 for jointly normal errors, so Var(sum) = 2 K s^4 (1 + (K - 1) rho^2). (For a mean the effective
    size is K / (1 + (K - 1) rho).)"""
    return k / (1.0 + (k - 1) * rho * rho)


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
