"""Statistical validation of a least-squares adjustment (seed 002, step 4): the variance factor sigma0_hat^2 and its
chi-square interval (eq. 12A) with a p-value, the F tests between two variance factors, the residual-mean test, the
chi-square goodness of fit of the residuals against the normal distribution, and the power of the chi-square test.
Pure numpy/scipy, no I/O. Gross errors (the seed's 4 sigma0_hat rule, Baarda's data snooping, injected errors, the
Table 6 summary) are in gross_errors.py; eq. 17 and the check-point ratios of Table 11 in check_point_precision.py.

Input contract (any adjustment of this package: bundle, independent models): an AdjustmentResiduals -- the residuals
v of every observation the adjustment used, their weights (the diagonal of P = Q_ll^-1), the redundancy and, for the
w-test, the diagonal of the residuals' cofactor matrix Q_vv. The observations' covariance is sigma0^2 Q_ll with
sigma0^2 the a-priori variance of unit weight (eq. 7A); sigma0_hat^2 = v^T P v / df estimates it.

Units: image-coordinate residuals in um and variances in um^2, as the seed's Tables 5 and 7 give them. Nothing is
converted, so any other unit works when it is used throughout (the names then lie; the arithmetic does not).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from ..errors import AdjustmentError

# Sum of the redundancy numbers against the redundancy: tr(P Q_vv) = df exactly for a least-squares adjustment, so
# a miss beyond rounding says Q_vv came in another scale (sigma0^2 Q_vv, a covariance, instead of the cofactor) or
# observations (weighted control) were left out of v.
_REDUNDANCY_RTOL = 1e-3


@dataclass(frozen=True)
class AdjustmentResiduals:
    """What an adjustment hands to the tests: one entry per observation it used, in the order of its rows.

    v_um (n,): residuals v = A x_hat + w (eq. 3) of every observation in the adjustment, weighted control
        (pseudo-observations) included, so that v^T P v is the whole quadratic form.
    dof: the redundancy r = n - u + (number of conditions), the degrees of freedom of sigma0_hat^2.
    weights (n,): diagonal of P = Q_ll^-1, dimensionless, relative to unit weight; None = ones (the seed's Case 7,
        Q_Y the unit matrix). Observation i has the a-priori sigma sigma0 / sqrt(p_i).
    qvv_diag (n,) or None: diagonal of Q_vv = Q_ll - A (A^T P A)^-1 A^T, in the scale of Q_ll (without sigma0^2);
        needed by the w-test and the minimal detectable bias. Its redundancy numbers r_i = p_i q_vv,ii lie in
        [0, 1] and sum to dof; both are checked.

    Correlated observations (a full P, e.g. weighting case 1 of Table 2 with eq. 9C) come in whitened: v' = R v
    with R^T R = P, weights one, q_vv' = diag(R Q_vv R^T). sigma0_hat^2 is unchanged; a w-test then tests a
    whitened observation, not an original one.
    """

    v_um: np.ndarray
    dof: int
    weights: np.ndarray | None = None
    qvv_diag: np.ndarray | None = None

    def __post_init__(self):
        # The boundary between an adjustment and the tests: everything downstream trusts these arrays.
        v = np.asarray(self.v_um, dtype=float)
        where = "AdjustmentResiduals"
        if v.ndim != 1 or v.size == 0 or not np.all(np.isfinite(v)):
            raise AdjustmentError(
                f"{where}: expected residuals v_um of shape (n,) with finite entries, found shape {v.shape}; fix: "
                "pass one residual per observation"
            )
        if int(self.dof) != self.dof or not 1 <= self.dof <= v.size:
            raise AdjustmentError(
                f"{where}: expected a redundancy 1 <= dof <= n = {v.size}, found {self.dof}; fix: dof = n - unknowns "
                "+ conditions, and an adjustment without redundancy cannot be tested"
            )
        p = np.ones_like(v) if self.weights is None else np.asarray(self.weights, dtype=float)
        if p.shape != v.shape or not np.all(np.isfinite(p)) or np.any(p <= 0):
            raise AdjustmentError(
                f"{where}: expected positive finite weights of shape {v.shape}, found shape {p.shape}; fix: pass "
                "the diagonal of P = Q_ll^-1 (whiten correlated observations first)"
            )
        object.__setattr__(self, "v_um", v)
        object.__setattr__(self, "dof", int(self.dof))
        object.__setattr__(self, "weights", p)
        if self.qvv_diag is None:
            return
        q = np.asarray(self.qvv_diag, dtype=float)
        r = p * q if q.shape == v.shape else None
        if r is None or not np.all(np.isfinite(q)) or np.any(r < -1e-9) or np.any(r > 1 + 1e-9):
            raise AdjustmentError(
                f"{where}: expected qvv_diag of shape {v.shape} with redundancy numbers p_i q_vv,ii in [0, 1], found "
                f"shape {q.shape}; fix: pass the diagonal of the cofactor Q_vv, not of sigma0^2 Q_vv"
            )
        if abs(r.sum() - self.dof) > _REDUNDANCY_RTOL * self.dof + 1e-9:
            raise AdjustmentError(
                f"{where}: the redundancy numbers sum to {r.sum():.6g}, not to dof = {self.dof}; fix: pass Q_vv in "
                "the scale of Q_ll = 1/weights and include every observation (weighted control too) in v"
            )
        object.__setattr__(self, "qvv_diag", q)

    @property
    def sigma0_sq_hat_um2(self) -> float:
        """v^T P v / df: the estimated variance of unit weight (the seed's appendix)."""
        return variance_factor_um2(self.v_um, self.weights, self.dof)

    @property
    def redundancy_numbers(self) -> np.ndarray | None:
        """(n,) r_i = p_i q_vv,ii: the share of an error in observation i that shows in its own residual."""
        return None if self.qvv_diag is None else self.weights * self.qvv_diag


def variance_factor_um2(v_um: np.ndarray, weights: np.ndarray, dof: int) -> float:
    """sigma0_hat^2 = v^T P v / df (um^2) from residuals v (n,) and P given as its diagonal (n,) or whole (n, n)."""
    p = np.asarray(weights, dtype=float)
    vtpv = v_um @ (p @ v_um) if p.ndim == 2 else np.sum(p * v_um**2)
    return float(vtpv / dof)


def residual_cofactor_diagonal(design: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(n,) diagonal of Q_vv = P^-1 - A N^-1 A^T, N = A^T P A, for a dense design matrix A (n, u) and weights (n,).
    For small adjustments and tests; a sparse bundle computes it from its own factorisation."""
    x = np.linalg.solve(design.T @ (weights[:, None] * design), design.T)  # columns N^-1 a_i^T
    return 1.0 / weights - np.sum(design.T * x, axis=0)


def chi2_quantiles(dof: int, alpha: float = 0.05) -> tuple[float, float]:
    """Lower-tail quantiles (chi2_{df, alpha/2}, chi2_{df, 1 - alpha/2}): 88.08 and 147.70 for df = 116, where the
    seed's Table 7 prints 87.87 and 150.13."""
    lo, hi = stats.chi2.ppf([alpha / 2, 1 - alpha / 2], dof)
    return float(lo), float(hi)


def sigma0_sq_interval_um2(
    sigma0_sq_hat_um2, dof: int, alpha: float = 0.05, quantiles: tuple[float, float] | None = None
) -> tuple:
    """Eq. 12A: the (1 - alpha) interval for sigma0^2, (sigma0_hat^2 df / chi2_hi, sigma0_hat^2 df / chi2_lo).

    The seed writes the lower bound with chi2_{df, alpha/2} and the upper with chi2_{df, 1 - alpha/2}, which is
    right when the subscript is an upper-tail probability; its Table 7 labels the lower-tail quantiles that way
    (chi2_{116, 0.025} = 87.87), and with those labels eq. 12A as printed is upside down (108.6 < sigma0^2 < 63.5).
    Eq. 12B gives the lower bound first, so the intent is the interval here: the larger quantile makes the lower
    bound. quantiles = (lower, upper) tabulated values replace the exact ones (e.g. the seed's 87.87, 150.13: 63.5
    to 108.6; exact: 64.6 to 108.3; the printed 63.83 < 66.89 < 110.88 follows from neither). sigma0_sq_hat_um2
    may be an array; the bounds then are too.
    """
    q_lo, q_hi = chi2_quantiles(dof, alpha) if quantiles is None else quantiles
    s = np.asarray(sigma0_sq_hat_um2, dtype=float) * dof
    return s / q_hi, s / q_lo


@dataclass(frozen=True)
class VarianceFactorTest:
    """Eq. 12A's test of sigma0_hat^2 against an a-priori sigma0^2 (eq. 7B: 49 + 4.23^2 = 66.89 um^2)."""

    sigma0_sq_hat_um2: float
    dof: int
    sigma0_sq_um2: float
    alpha: float
    lo_um2: float  # eq. 12A interval for sigma0^2
    hi_um2: float
    statistic: float  # sigma0_hat^2 df / sigma0^2, chi2_df when the a-priori sigma0 is right
    p: float  # two-sided, equal tails: p < alpha exactly when sigma0^2 is outside the exact interval

    @property
    def accepted(self) -> bool:
        """sigma0^2 inside the interval (with tabulated quantiles this may differ from p >= alpha)."""
        return self.lo_um2 < self.sigma0_sq_um2 < self.hi_um2


def chi2_two_sided_p(statistic, dof: int):
    """2 min(F, 1 - F) of a chi2_df statistic: the equal-tails test that eq. 12A's interval inverts."""
    return np.minimum(1.0, 2 * np.minimum(stats.chi2.cdf(statistic, dof), stats.chi2.sf(statistic, dof)))


def chi2_variance_test(
    sigma0_sq_hat_um2: float,
    dof: int,
    sigma0_sq_um2: float,
    alpha: float = 0.05,
    quantiles: tuple[float, float] | None = None,
) -> VarianceFactorTest:
    """Eq. 12A: interval for sigma0^2 from sigma0_hat^2 with df, and the p-value of the a-priori sigma0^2. For the
    seed's Table 7 (82.23 um^2, 116, 66.89 um^2): 64.6 < 66.89 < 108.3 (exact quantiles), p = 0.095."""
    lo, hi = sigma0_sq_interval_um2(sigma0_sq_hat_um2, dof, alpha, quantiles)
    t = sigma0_sq_hat_um2 * dof / sigma0_sq_um2
    return VarianceFactorTest(
        float(sigma0_sq_hat_um2),
        dof,
        float(sigma0_sq_um2),
        alpha,
        float(lo),
        float(hi),
        float(t),
        float(chi2_two_sided_p(t, dof)),
    )


def chi2_power_variance_ratio(
    dof: int, variance_ratio, alpha: float = 0.05, quantiles: tuple[float, float] | None = None
):
    """Power (1 - beta, type-II error beta) of eq. 12A's two-sided test when the true variance is sigma1^2 =
    variance_ratio * sigma0^2: the statistic is then variance_ratio * chi2_df, and the test accepts while it lies in
    (chi2_lo, chi2_hi). The seed's beta = 60 % reads as the alternative sigma1^2 = sigma0_hat^2 (82.23 / 66.89,
    df 116): beta = 0.62 with exact quantiles, 0.67 with its printed ones (Hamilton p. 83 is not at hand)."""
    q_lo, q_hi = chi2_quantiles(dof, alpha) if quantiles is None else quantiles
    lam = np.asarray(variance_ratio, dtype=float)
    return 1.0 - (stats.chi2.cdf(q_hi / lam, dof) - stats.chi2.cdf(q_lo / lam, dof))


def chi2_power_noncentral(dof: int, noncentrality, alpha: float = 0.05, quantiles: tuple[float, float] | None = None):
    """Power of the same test when the model is biased rather than the variance wrong: biases b (n,) on the
    observations make v^T P v / sigma0^2 a non-central chi2_df with noncentrality b^T P Q_vv P b / sigma0^2."""
    q_lo, q_hi = chi2_quantiles(dof, alpha) if quantiles is None else quantiles
    nc = np.asarray(noncentrality, dtype=float)
    return 1.0 - (stats.ncx2.cdf(q_hi, dof, nc) - stats.ncx2.cdf(q_lo, dof, nc))


@dataclass(frozen=True)
class FTest:
    """An F statistic with its degrees of freedom, its p-value and the acceptance interval at alpha."""

    statistic: float
    dof1: int
    dof2: int
    p: float
    lo: float
    hi: float
    alpha: float

    @property
    def accepted(self) -> bool:
        return self.lo < self.statistic < self.hi


def f_test(var1_um2: float, dof1: int, var2_um2: float, dof2: int, alpha: float = 0.05) -> FTest:
    """Two-sided F test of var1 / var2 ~ F(dof1, dof2) for two *independent* variance estimates (two strips, two
    test fields, two instruments). Two approaches or weighting cases on the same observations (the seed's Tables
    4C and 5) are not independent: their sigma0_hat^2 share the observations' errors, so this F only ranks them
    (its p is far too large); for nested approaches use nested_f_test."""
    f = var1_um2 / var2_um2
    p = min(1.0, 2 * min(stats.f.cdf(f, dof1, dof2), stats.f.sf(f, dof1, dof2)))
    lo, hi = stats.f.ppf([alpha / 2, 1 - alpha / 2], dof1, dof2)
    return FTest(float(f), dof1, dof2, float(p), float(lo), float(hi), alpha)


def nested_f_test(
    vtpv_restricted_um2: float, dof_restricted: int, vtpv_full_um2: float, dof_full: int, alpha: float = 0.05
) -> FTest:
    """One-sided F test of a restricted approach against the full one on the same observations, e.g. A (one set of
    rotations per photo) inside D (one per half-photo; E = A by its conditions): F = ((Omega_A - Omega_D) / (r_A -
    r_D)) / (Omega_D / r_D) ~ F(r_A - r_D, r_D) when the restriction holds, Omega = v^T P v. Exact for a linear
    Gaussian model; the restriction can only raise Omega, so only large F rejects (lo = 0)."""
    q = dof_restricted - dof_full
    f = ((vtpv_restricted_um2 - vtpv_full_um2) / q) / (vtpv_full_um2 / dof_full)
    return FTest(
        float(f), q, dof_full, float(stats.f.sf(f, q, dof_full)), 0.0, float(stats.f.isf(alpha, q, dof_full)), alpha
    )


@dataclass(frozen=True)
class MeanTest:
    """The test of one group's mean residual against 0; dof None for the normal (z) test with a known sigma."""

    group: object
    n: int
    mean_um: float
    se_um: float
    statistic: float
    dof: int | None
    p: float


def residual_mean_test(v_um: np.ndarray, groups: np.ndarray | None = None, sigma_um: float | None = None):
    """Mean residual against 0 per group (e.g. x and y image coordinates, or per photo): list of MeanTest in the
    order of np.unique(groups). With sigma_um (the a-priori sigma of one residual) it is the seed's normal test, se
    = sigma / sqrt(n); without, a t test on the sample's own scatter, n - 1 dof. Pass v sqrt(p) for unequal weights.

    Least-squares residuals are correlated (Q_vv) and scatter less than the observations (sigma^2 q_vv,ii), so both
    are approximate; the z test with the observations' sigma is conservative when the group's residuals are
    independent enough (n >> unknowns). A group whose mean is a free parameter (a shift per photo) has mean 0 by
    construction and tells nothing."""
    v = np.asarray(v_um, dtype=float)
    labels = np.zeros(v.size, dtype=int) if groups is None else np.asarray(groups)
    out = []
    for g in np.unique(labels):
        x = v[labels == g]
        n, mean = x.size, float(x.mean())
        if sigma_um is None:
            se = float(x.std(ddof=1) / np.sqrt(n))
            t, dof = mean / se, n - 1
            p = float(2 * stats.t.sf(abs(t), dof))
        else:
            se = sigma_um / np.sqrt(n)
            t, dof = mean / se, None
            p = float(2 * stats.norm.sf(abs(t)))
        out.append(MeanTest(g.item() if hasattr(g, "item") else g, n, mean, float(se), float(t), dof, p))
    return out


@dataclass(frozen=True)
class NormalityTest:
    """Chi-square goodness of fit of a residual histogram against the normal distribution."""

    statistic: float
    dof: int
    p: float
    edges: np.ndarray  # (k + 1,) bin edges in the standardized residuals' unit, -inf and inf at the ends
    observed: np.ndarray  # (k,) counts
    expected: np.ndarray  # (k,) counts, each >= min_expected
    n_estimated: int  # parameters taken from the residuals (mean, scale)


def normality_chi2_test(
    z: np.ndarray, n_bins: int | None = None, fit_mean: bool = True, fit_scale: bool = True, min_expected: float = 5.0
) -> NormalityTest:
    """Chi-square test of standardized residuals z (n,) (v sqrt(p) / sigma0, or the w statistics) against a normal
    distribution: N(0, 1) itself, or with its mean and/or scale fitted to z (each fitted parameter costs a degree of
    freedom: dof = k - 1 - n_estimated).

    The k bins are equiprobable under the fitted normal, so every expected count is n / k; k defaults to Moore's
    2 n^(2/5), capped so that n / k >= min_expected. With the mean and scale from the ungrouped residuals the
    statistic lies between chi2_{k-1-m} and chi2_{k-1} (Chernoff and Lehmann), so the p-value is slightly small. The
    seed finds its residuals normal "with modulated structure" (Romanowski), which a large sample will reject.
    """
    x = np.asarray(z, dtype=float)
    n, m = x.size, int(fit_mean) + int(fit_scale)
    k_max = int(n // min_expected)
    k = min(k_max, max(m + 3, round(2 * n**0.4))) if n_bins is None else n_bins
    if k < m + 2 or k > k_max:
        raise AdjustmentError(
            f"normality_chi2_test: {n} residuals allow at most {k_max} bins with {min_expected} expected each, and the "
            f"test needs {m + 2} or more (asked: {k}); fix: test more residuals or fewer bins"
        )
    loc = x.mean() if fit_mean else 0.0
    scale = x.std() if fit_scale else 1.0  # ddof = 0: the maximum-likelihood scale Chernoff-Lehmann is about
    edges = stats.norm.ppf(np.linspace(0.0, 1.0, k + 1))
    observed = np.bincount(np.searchsorted(edges[1:-1], (x - loc) / scale, side="right"), minlength=k)
    expected = np.full(k, n / k)
    stat = float(np.sum((observed - expected) ** 2 / expected))
    dof = k - 1 - m
    return NormalityTest(stat, dof, float(stats.chi2.sf(stat, dof)), edges, observed, expected, m)
