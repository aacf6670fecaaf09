"""Gross errors in a least-squares adjustment (seed 002, step 4): the seed's rejection of residuals beyond
4 sigma0_hat, Baarda's data snooping (w-test) with the B-method's link between alpha0, beta0 and the minimal
detectable bias, seeded injection of gross errors, and the Table 6 summary. Pure numpy/scipy, no I/O.

Rejection iterates: the caller's adjustment is a callable adjust(keep) -> AdjustmentResiduals, keep a boolean mask
(N,) over all N observations, the result's arrays one entry per kept observation in the order of
np.flatnonzero(keep). A selection function picks, from one result, the observations to drop before the next
adjustment. Units as in statistical_tests.py (um).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache, partial

import numpy as np
from scipy import optimize, stats

from ..errors import AdjustmentError
from .statistical_tests import AdjustmentResiduals

# A redundancy number below this is an observation the adjustment cannot check (r_i = 0: its own residual never
# shows its error); its w is undefined (NaN) and its minimal detectable bias infinite.
_R_UNCONTROLLED = 1e-10
# More rejections than this share of the observations say the model, not the data, is wrong (the seed rejects
# 0.3-2 %, Table 6); the iteration stops there unless the caller asks for more.
_MAX_REJECTED_SHARE = 0.10


def standardized_residuals(result: AdjustmentResiduals, sigma0_um: float | None = None) -> np.ndarray:
    """(n,) v_i sqrt(p_i) / sigma0: each residual over its observation's sigma (not its residual's), with the
    a-priori sigma0 or, when None, sigma0_hat (the seed's 4 sigma0_hat rule)."""
    s0 = math.sqrt(result.sigma0_sq_hat_um2) if sigma0_um is None else sigma0_um
    return result.v_um * np.sqrt(result.weights) / s0


def select_4sigma(result: AdjustmentResiduals, k: float = 4.0, one_at_a_time: bool = True) -> np.ndarray:
    """Positions in result with |v_i| sqrt(p_i) > k sigma0_hat (the seed: "larger than 4 sigma0_hat"): the largest
    one only (one_at_a_time, default: one gross error spreads into its neighbours' residuals, so dropping every
    flagged residual at once drops good observations with it), or all of them.

    The rule tests the residual against the observation's sigma, but a residual shows only r_i of an error (r_i the
    redundancy number, 0.40 on average in the seed's approach D: 122 dof over 304 observations), so it finds errors
    beyond ~k sigma / r_i -- about 10 sigma there -- where the w-test finds ~4.1 sigma / sqrt(r_i)."""
    s = np.abs(standardized_residuals(result))
    flagged = np.flatnonzero(s > k)
    if one_at_a_time and flagged.size:
        return flagged[[np.argmax(s[flagged])]]
    return flagged


def w_statistics(result: AdjustmentResiduals, sigma0_um: float) -> np.ndarray:
    """(n,) Baarda's w_i = v_i / (sigma0 sqrt(q_vv,ii)): N(0, 1) for every observation when the model and the
    a-priori sigma0 are right, N(delta_i, 1) with delta_i = bias_i sqrt(r_i) / sigma_i for a bias in observation i.
    NaN where r_i = 0 (an uncontrolled observation)."""
    if result.qvv_diag is None:
        raise AdjustmentError(
            "w_statistics: the w-test needs the diagonal of Q_vv, and the adjustment passed none; fix: give "
            "AdjustmentResiduals its qvv_diag"
        )
    q = result.qvv_diag
    ok = result.weights * q > _R_UNCONTROLLED
    return np.where(ok, result.v_um / (sigma0_um * np.sqrt(np.where(ok, q, 1.0))), np.nan)


@lru_cache(maxsize=64)  # snooping asks once per adjustment; scipy's isf costs more than the test
def w_critical_value(alpha0: float = 0.001) -> float:
    """The two-sided critical value of the w-test at level alpha0: 3.29 for Baarda's 0.001."""
    return float(stats.norm.isf(alpha0 / 2))


def w_test_power(delta, alpha0: float = 0.001):
    """P(|w| > k) for w ~ N(delta, 1): the probability the w-test flags a bias of delta (in w's unit)."""
    k = w_critical_value(alpha0)
    d = np.asarray(delta, dtype=float)
    return stats.norm.sf(k - d) + stats.norm.cdf(-k - d)


def select_w_test(result: AdjustmentResiduals, sigma0_um: float, alpha0: float = 0.001) -> np.ndarray:
    """The position of the largest |w| when it exceeds the critical value (data snooping drops one observation per
    adjustment: the others' w change once it is gone), else none."""
    aw = np.abs(w_statistics(result, sigma0_um))
    if np.all(np.isnan(aw)):
        return np.array([], dtype=int)
    i = int(np.nanargmax(aw))
    return np.array([i]) if aw[i] > w_critical_value(alpha0) else np.array([], dtype=int)


def noncentrality_for(alpha: float, beta: float, dof: int = 1) -> float:
    """The noncentrality lambda at which the one-sided chi2_dof test at level alpha has power 1 - beta: Baarda's
    lambda0 (dof = 1 is the w-test; sqrt(lambda0) = delta0 = 4.13 for alpha0 = 0.001, beta0 = 0.20)."""
    crit = stats.chi2.isf(alpha, dof)
    f = lambda lam: stats.ncx2.sf(crit, dof, lam) - (1 - beta)  # noqa: E731
    hi = 1.0
    while f(hi) < 0:  # power grows with lambda; bracket before the root search
        hi *= 2
    return float(optimize.brentq(f, 0.0, hi, xtol=1e-12))


@dataclass(frozen=True)
class BMethod:
    """Baarda's B-method: the w-test (alpha0) and the global test on dof degrees of freedom (alpha) detect the same
    bias, lambda0, with the same power 1 - beta0."""

    alpha0: float
    beta0: float
    lambda0: float
    delta0: float  # sqrt(lambda0): the lower bound of a bias the w-test finds with power 1 - beta0, in w's unit
    dof: int
    alpha: float  # the one-sided global chi2_dof test's level (Baarda's global test is one-sided, eq. 12A is not)


def b_method(dof: int, alpha0: float = 0.001, beta0: float = 0.20) -> BMethod:
    """alpha0 and beta0 of the w-test -> lambda0 -> the level alpha of the global test with dof = the redundancy at
    which it has the same power against lambda0."""
    lam = noncentrality_for(alpha0, beta0, 1)
    g = lambda la: stats.ncx2.sf(stats.chi2.isf(math.exp(la), dof), dof, lam) - (1 - beta0)  # noqa: E731
    alpha = math.exp(optimize.brentq(g, math.log(1e-15), math.log(1 - 1e-12), xtol=1e-12))
    return BMethod(alpha0, beta0, lam, math.sqrt(lam), dof, alpha)


def minimal_detectable_bias_um(
    result: AdjustmentResiduals, sigma0_um: float, alpha0: float = 0.001, beta0: float = 0.20
) -> np.ndarray:
    """(n,) Baarda's minimal detectable bias delta0 sigma_i / sqrt(r_i), sigma_i = sigma0 / sqrt(p_i): the smallest
    error in observation i the w-test finds with probability 1 - beta0. Infinite where r_i = 0."""
    delta0 = math.sqrt(noncentrality_for(alpha0, beta0, 1))
    r = result.redundancy_numbers
    if r is None:
        raise AdjustmentError("minimal_detectable_bias_um: needs qvv_diag; fix: give AdjustmentResiduals its qvv_diag")
    with np.errstate(divide="ignore"):
        return np.where(r > _R_UNCONTROLLED, delta0 * sigma0_um / np.sqrt(result.weights * r), np.inf)


@dataclass(frozen=True)
class RejectionRun:
    """The outcome of an iterated rejection."""

    result: AdjustmentResiduals  # the last adjustment, on the kept observations
    keep: np.ndarray  # (N,) bool over all observations
    rejected: tuple[int, ...]  # indices into all N observations, in the order they were dropped
    adjustments: int  # how many times adjust was called
    stopped: str  # "clean" (nothing left to reject), "dof" (one more would leave no redundancy), "max_rejections"


def iterate_rejection(
    adjust: Callable[[np.ndarray], AdjustmentResiduals],
    n_observations: int,
    select: Callable[[AdjustmentResiduals], np.ndarray],
    max_rejections: int | None = None,
) -> RejectionRun:
    """Adjust, select, drop, re-adjust until select finds nothing. max_rejections defaults to 10 % of the
    observations: beyond that the model is wrong, not the data."""
    cap = math.ceil(_MAX_REJECTED_SHARE * n_observations) if max_rejections is None else max_rejections
    keep = np.ones(n_observations, dtype=bool)
    rejected: list[int] = []
    adjustments = 0
    while True:
        result = adjust(keep.copy())
        adjustments += 1
        if result.v_um.shape != (int(keep.sum()),):
            raise AdjustmentError(
                f"iterate_rejection: adjust(keep) returned {result.v_um.shape[0]} residuals for {int(keep.sum())} "
                "kept observations; fix: return one residual per True in keep, in their order"
            )
        picked = np.asarray(select(result), dtype=int)
        if picked.size == 0:
            return RejectionRun(result, keep, tuple(rejected), adjustments, "clean")
        if result.dof - picked.size < 1:
            return RejectionRun(result, keep, tuple(rejected), adjustments, "dof")
        if len(rejected) + picked.size > cap:
            return RejectionRun(result, keep, tuple(rejected), adjustments, "max_rejections")
        drop = np.flatnonzero(keep)[picked]
        keep[drop] = False
        rejected.extend(int(i) for i in drop)


def data_snooping(
    adjust: Callable[[np.ndarray], AdjustmentResiduals],
    n_observations: int,
    sigma0_um: float,
    alpha0: float = 0.001,
    max_rejections: int | None = None,
) -> RejectionRun:
    """Baarda's data snooping: drop the observation with the largest |w| > w_critical_value(alpha0), one per
    adjustment, with the a-priori sigma0 (with sigma0_hat instead, w is Pope's tau and its critical value differs)."""
    return iterate_rejection(
        adjust, n_observations, partial(select_w_test, sigma0_um=sigma0_um, alpha0=alpha0), max_rejections
    )


def reject_4sigma(
    adjust: Callable[[np.ndarray], AdjustmentResiduals],
    n_observations: int,
    k: float = 4.0,
    one_at_a_time: bool = True,
    max_rejections: int | None = None,
) -> RejectionRun:
    """The seed's rule, iterated: drop residuals beyond k sigma0_hat and re-adjust until none is left."""
    return iterate_rejection(
        adjust, n_observations, partial(select_4sigma, k=k, one_at_a_time=one_at_a_time), max_rejections
    )


@dataclass(frozen=True)
class InjectedErrors:
    observations_um: np.ndarray  # (N,) the observations with the errors added
    indices: np.ndarray  # (count,) which, ascending
    errors_um: np.ndarray  # (count,) the error added to each, +-size_sigma sigma_i


def inject_gross_errors(
    observations_um: np.ndarray,
    sigma_um,
    count: int,
    size_sigma: float,
    seed: int | np.random.Generator,
    candidates: np.ndarray | None = None,
) -> InjectedErrors:
    """Add `count` gross errors of size_sigma times the observation's sigma (scalar or (N,)), each with a random
    sign, to distinct observations drawn from candidates (indices; default all) with np.random.default_rng(seed)."""
    obs = np.array(observations_um, dtype=float)
    pool = np.arange(obs.size) if candidates is None else np.asarray(candidates, dtype=int)
    if not 0 <= count <= pool.size:
        raise AdjustmentError(
            f"inject_gross_errors: asked for {count} errors among {pool.size} candidate observations; fix: ask for "
            "at most as many as there are candidates"
        )
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(pool, size=count, replace=False))
    sigma = np.broadcast_to(np.asarray(sigma_um, dtype=float), obs.shape)
    err = rng.choice([-1.0, 1.0], size=count) * size_sigma * sigma[idx]
    obs[idx] += err
    return InjectedErrors(obs, idx, err)


@dataclass(frozen=True)
class RejectionSummary:
    """Table 6, with the injected errors: how many were found, missed, and how many good observations went."""

    observations: int
    rejected: int
    injected: int
    injected_rejected: int
    missed: int
    false_rejections: int

    def as_row(self) -> dict[str, int]:
        return {
            "n_observations": self.observations,
            "n_rejected": self.rejected,
            "n_injected": self.injected,
            "n_injected_rejected": self.injected_rejected,
            "n_missed": self.missed,
            "n_false_rejections": self.false_rejections,
        }


def rejection_summary(n_observations: int, rejected, injected=()) -> RejectionSummary:
    """Counts for Table 6 from the rejected and injected indices (into all N observations)."""
    rej, inj = set(map(int, rejected)), set(map(int, injected))
    found = len(rej & inj)
    return RejectionSummary(n_observations, len(rej), len(inj), found, len(inj) - found, len(rej - inj))
