"""Seed 002's statistical validation of an adjustment (step 4): its printed arithmetic, and Monte Carlo checks on
small linear least-squares problems (a weighted line fit, a random design) whose tolerances come from their own
standard errors: a rate p over N seeded trials has SE sqrt(p (1 - p) / N), and each check allows 3 SE."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from pipeline.adjustment.check_point_precision import check_point_ratios, eq17_standard_errors_mm
from pipeline.adjustment.gross_errors import (
    b_method,
    data_snooping,
    inject_gross_errors,
    iterate_rejection,
    minimal_detectable_bias_um,
    noncentrality_for,
    reject_4sigma,
    rejection_summary,
    select_4sigma,
    select_w_test,
    w_critical_value,
    w_statistics,
    w_test_power,
)
from pipeline.adjustment.statistical_tests import (
    AdjustmentResiduals,
    chi2_power_noncentral,
    chi2_power_variance_ratio,
    chi2_quantiles,
    chi2_variance_test,
    f_test,
    nested_f_test,
    normality_chi2_test,
    residual_cofactor_diagonal,
    residual_mean_test,
    sigma0_sq_interval_um2,
    variance_factor_um2,
)
from pipeline.errors import AdjustmentError

# Table 7 of the seed
SIGMA0_SQ_HAT_UM2, DOF, SIGMA0_SQ_UM2 = 82.23, 116, 66.89
PRINTED_QUANTILES = (87.87, 150.13)


def _se(p: float, n: int) -> float:
    return math.sqrt(p * (1 - p) / n)


def _line(n: int) -> np.ndarray:
    x = np.linspace(-1.0, 1.0, n)
    return np.column_stack([np.ones(n), x])


def _residuals(design: np.ndarray, weights: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """(n, T) weighted least-squares residuals v = A x_hat - l of T columns of observations at once."""
    sw = np.sqrt(weights)[:, None]
    x = np.linalg.lstsq(design * sw, obs * sw, rcond=None)[0]
    return design @ x - obs


def _adjuster(design: np.ndarray, obs: np.ndarray, weights: np.ndarray):
    """adjust(keep) -> AdjustmentResiduals for the weighted linear model on the kept rows."""

    def adjust(keep):
        a, p = design[keep], weights[keep]
        v = _residuals(a, p, obs[keep][:, None])[:, 0]
        return AdjustmentResiduals(v, a.shape[0] - a.shape[1], p, residual_cofactor_diagonal(a, p))

    return adjust


# ---- the seed's arithmetic ------------------------------------------------------------------------------------


def test_eq7b_a_priori_variance_of_unit_weight():
    """sigma0^2 = sigma01^2 + sigma02^2 with 49 um^2 for the photography and sigma02 = 4.23 um (grid measurement)."""
    assert round(49 + 4.23**2, 2) == SIGMA0_SQ_UM2


def test_eq12a_with_the_printed_quantiles_gives_63_5_to_108_6():
    lo, hi = sigma0_sq_interval_um2(SIGMA0_SQ_HAT_UM2, DOF, quantiles=PRINTED_QUANTILES)
    assert (round(float(lo), 1), round(float(hi), 1)) == (63.5, 108.6)
    # the larger quantile makes the lower bound (the seed's eq. 12A with Table 7's labels would put it on top)
    assert lo == pytest.approx(SIGMA0_SQ_HAT_UM2 * DOF / 150.13, rel=1e-12)


def test_eq12a_with_exact_quantiles_gives_64_6_to_108_3_and_accepts_66_89():
    q_lo, q_hi = chi2_quantiles(DOF)
    assert (round(q_lo, 2), round(q_hi, 2)) == (88.08, 147.70)  # Table 7 prints 87.87 and 150.13
    t = chi2_variance_test(SIGMA0_SQ_HAT_UM2, DOF, SIGMA0_SQ_UM2)
    assert (round(t.lo_um2, 1), round(t.hi_um2, 1)) == (64.6, 108.3)
    assert t.accepted and round(t.p, 3) == 0.095 and t.p > t.alpha
    assert t.statistic == pytest.approx(82.23 * 116 / 66.89)


def test_eq12b_printed_bounds_follow_from_neither_quantile_set():
    """63.83 < 66.89 < 110.88: neither pair of quantiles gives it, and no sigma0_hat^2 at df = 116 could, since its
    bounds' ratio (1.737) is no quantile ratio at df = 116 (1.709 printed, 1.677 exact)."""
    for quantiles in (PRINTED_QUANTILES, None):
        lo, hi = sigma0_sq_interval_um2(SIGMA0_SQ_HAT_UM2, DOF, quantiles=quantiles)
        assert abs(lo - 63.83) > 0.25 and abs(hi - 110.88) > 2.0
    q_lo, q_hi = chi2_quantiles(DOF)
    for ratio in (150.13 / 87.87, q_hi / q_lo):
        assert abs(110.88 / 63.83 - ratio) > 0.025


def test_type_ii_error_of_the_seeds_test_against_sigma1_sq_equal_to_its_estimate():
    """The seed's beta = 60 % (Hamilton p. 83) read as the alternative sigma1^2 = sigma0_hat^2: 0.62 exact, 0.67
    with the printed quantiles."""
    lam = SIGMA0_SQ_HAT_UM2 / SIGMA0_SQ_UM2
    assert round(1 - float(chi2_power_variance_ratio(DOF, lam)), 2) == 0.62
    assert round(1 - float(chi2_power_variance_ratio(DOF, lam, quantiles=PRINTED_QUANTILES)), 2) == 0.67


def test_eq17_plan_error_of_table_11():
    """Table 11, iteration 1: S_U = 3.22, S_V = 4.05 give S_P = 5.17, where the seed prints 5.26 (Table 10's
    RMSE S-bar_P of the same iteration); iteration 2's 2.87, 3.56 give 4.57 (printed 4.62)."""
    for s_u, s_v, s_p in ((3.22, 4.05, 5.17), (2.87, 3.56, 4.57)):
        e = eq17_standard_errors_mm(np.tile([s_u**2, s_v**2, 1.0], (7, 1)))
        assert (round(e.S_U_mm, 2), round(e.S_V_mm, 2), round(e.S_P_mm, 2)) == (s_u, s_v, s_p)


# ---- eq. 12A and its power by Monte Carlo ----------------------------------------------------------------------


def test_eq12a_interval_covers_the_true_sigma0_sq_in_95_percent_of_weighted_line_fits():
    """4,000 weighted line fits (12 observations, df 10): coverage 0.95 with SE 0.0034, each tail 0.025 with SE
    0.0025; 3 SE each. The p-value rejects exactly when the interval misses."""
    rng = np.random.default_rng(20)
    trials, sigma0_sq = 4000, 9.0
    design = _line(12)
    weights = np.linspace(0.5, 2.0, 12)
    obs = (design @ [3.0, -1.0])[:, None] + rng.standard_normal((12, trials)) * np.sqrt(sigma0_sq / weights)[:, None]
    v = _residuals(design, weights, obs)
    s2 = np.array([variance_factor_um2(v[:, t], weights, 10) for t in range(trials)])
    lo, hi = sigma0_sq_interval_um2(s2, 10)
    below, above = np.mean(hi < sigma0_sq), np.mean(lo > sigma0_sq)
    assert abs(1 - below - above - 0.95) < 3 * _se(0.95, trials)
    assert abs(below - 0.025) < 3 * _se(0.025, trials) and abs(above - 0.025) < 3 * _se(0.025, trials)
    p = np.array([chi2_variance_test(s, 10, sigma0_sq).p for s in s2[:500]])
    assert np.array_equal(p < 0.05, (lo[:500] > sigma0_sq) | (hi[:500] < sigma0_sq))


def test_chi2_power_against_monte_carlo_at_lambda_1_5():
    """True variance 1.5 sigma0^2 in 32-point line fits (df 30): the rejection rate of eq. 12A's test matches the
    power function (0.41) within 3 SE (SE 0.011 for 2,000 trials); at lambda = 1 it is the false-alarm rate 0.05."""
    rng = np.random.default_rng(21)
    trials, dof = 2000, 30
    design = _line(32)
    for lam in (1.0, 1.5):
        obs = rng.standard_normal((32, trials)) * math.sqrt(lam)
        s2 = np.sum(_residuals(design, np.ones(32), obs) ** 2, axis=0) / dof
        rate = np.mean([chi2_variance_test(s, dof, 1.0).p < 0.05 for s in s2])
        power = float(chi2_power_variance_ratio(dof, lam))
        assert abs(rate - power) < 3 * _se(power, trials), (lam, rate, power)
    assert float(chi2_power_variance_ratio(dof, 1.0)) == pytest.approx(0.05, abs=1e-12)


def test_chi2_power_of_a_model_bias_against_monte_carlo():
    """A line fitted to a parabola: the bias b makes v^T v / sigma0^2 non-central with b^T Q_vv b (unit weight);
    rejection rate against the power function within 3 SE of 2,000 trials."""
    rng = np.random.default_rng(22)
    trials, n = 2000, 20
    design = _line(n)
    bias = 2.8 * design[:, 1] ** 2
    noncentrality = float(np.sum(_residuals(design, np.ones(n), bias[:, None]) ** 2))
    obs = bias[:, None] + rng.standard_normal((n, trials))
    s2 = np.sum(_residuals(design, np.ones(n), obs) ** 2, axis=0) / (n - 2)
    rate = np.mean([chi2_variance_test(s, n - 2, 1.0).p < 0.05 for s in s2])
    power = float(chi2_power_noncentral(n - 2, noncentrality))
    assert 0.2 < power < 0.8, power  # a point of the power curve that says something
    assert abs(rate - power) < 3 * _se(power, trials)


# ---- F tests, the residual mean, normality --------------------------------------------------------------------


def test_f_test_and_nested_f_test_have_their_false_alarm_rates():
    """Two independent fits' variance factors (df 10 and 18), and a line nested in a parabola fitted to the same
    line data: both reject 5 % of 2,000 trials within 3 SE (0.0049)."""
    rng = np.random.default_rng(23)
    trials = 2000
    a12, a20 = _line(12), _line(20)
    quad = np.column_stack([a20, a20[:, 1] ** 2])
    e12, e20 = rng.standard_normal((12, trials)), rng.standard_normal((20, trials))
    s12 = np.sum(_residuals(a12, np.ones(12), e12) ** 2, axis=0) / 10
    o_line = np.sum(_residuals(a20, np.ones(20), e20) ** 2, axis=0)
    o_quad = np.sum(_residuals(quad, np.ones(20), e20) ** 2, axis=0)
    f = [f_test(s12[t], 10, o_line[t] / 18, 18) for t in range(trials)]
    nested = [nested_f_test(o_line[t], 18, o_quad[t], 17) for t in range(trials)]
    for tests in (f, nested):
        assert abs(np.mean([t.p < 0.05 for t in tests]) - 0.05) < 3 * _se(0.05, trials)
    assert all((t.p < 0.05) == (not t.accepted) for t in f[:200] + nested[:200])
    assert f[0].statistic == pytest.approx(s12[0] / (o_line[0] / 18)) and (nested[0].dof1, nested[0].dof2) == (1, 17)


def test_residual_mean_test_per_group():
    """t test per group equals scipy's one-sample t test; the normal test uses the given sigma; a 0.5 sigma shift in
    one group of 200 (z = 7) is found and the other group is not flagged."""
    rng = np.random.default_rng(24)
    v = rng.standard_normal(400)
    groups = np.repeat(["x", "y"], 200)
    v[groups == "y"] += 0.5
    t_tests = residual_mean_test(v, groups)
    for t, g in zip(t_tests, ("x", "y")):
        ref = stats.ttest_1samp(v[groups == g], 0.0)
        assert t.group == g and t.dof == 199 and t.p == pytest.approx(ref.pvalue, rel=1e-10)
    z = residual_mean_test(v, groups, sigma_um=1.0)
    assert z[0].p > 0.001 and z[1].p < 1e-6 and z[1].se_um == pytest.approx(1 / math.sqrt(200))


def test_normality_chi2_false_alarm_rate_and_power():
    """Normal samples of 300: rejection rate at 5 % between 0.05 and the Chernoff-Lehmann bound with k - 1 dof
    (0.092 for 20 bins), 3 SE of 1,000 trials beyond each; uniform samples are rejected nearly always (power ~0.99
    in a pilot run: asserted > 0.9)."""
    rng = np.random.default_rng(25)
    trials = 1000
    normal = [normality_chi2_test(rng.standard_normal(300)) for _ in range(trials)]
    k = normal[0].observed.size
    assert normal[0].dof == k - 3 and np.all(normal[0].expected >= 5) and normal[0].observed.sum() == 300
    upper = stats.chi2.sf(stats.chi2.isf(0.05, k - 3), k - 1)
    rate = np.mean([t.p < 0.05 for t in normal])
    assert 0.05 - 3 * _se(0.05, trials) < rate < upper + 3 * _se(upper, trials)
    uniform = np.mean([normality_chi2_test(rng.uniform(-1, 1, 300)).p < 0.05 for _ in range(200)])
    assert uniform > 0.9
    fixed = normality_chi2_test(rng.standard_normal(300), fit_mean=False, fit_scale=False)
    assert fixed.dof == fixed.observed.size - 1 and fixed.n_estimated == 0
    with pytest.raises(AdjustmentError, match="bins"):
        normality_chi2_test(rng.standard_normal(15))


# ---- the contract ------------------------------------------------------------------------------------------------


def test_residual_cofactor_diagonal_and_the_contract_checks():
    rng = np.random.default_rng(26)
    a, p = rng.standard_normal((15, 4)), rng.uniform(0.5, 2.0, 15)
    q = residual_cofactor_diagonal(a, p)
    full = np.diag(1 / p) - a @ np.linalg.inv(a.T @ (p[:, None] * a)) @ a.T
    assert np.allclose(q, np.diag(full), atol=1e-12) and np.sum(p * q) == pytest.approx(11)
    v = rng.standard_normal(15)
    r = AdjustmentResiduals(v, 11, p, q)
    assert r.sigma0_sq_hat_um2 == pytest.approx(np.sum(p * v**2) / 11)
    assert variance_factor_um2(v, np.diag(p), 11) == pytest.approx(r.sigma0_sq_hat_um2)
    with pytest.raises(AdjustmentError, match="cofactor"):
        AdjustmentResiduals(v, 11, p, 9.0 * q)  # sigma0^2 Q_vv passed as the cofactor
    with pytest.raises(AdjustmentError, match="sum to"):
        AdjustmentResiduals(v, 10, p, q)
    with pytest.raises(AdjustmentError, match="redundancy"):
        AdjustmentResiduals(v, 0)
    with pytest.raises(AdjustmentError, match="weights"):
        AdjustmentResiduals(v, 11, -p)


# ---- gross errors ------------------------------------------------------------------------------------------------


def test_b_method_links_alpha0_beta0_delta0():
    """Baarda's delta0 = 4.13 for alpha0 = 0.001, beta0 = 0.20 (critical value 3.29); the global test with dof = 1
    is the w-test itself, and with more dof it has the same power against lambda0 at its own alpha."""
    assert round(w_critical_value(0.001), 2) == 3.29
    b1 = b_method(1)
    assert round(b1.delta0, 2) == 4.13 and b1.alpha == pytest.approx(0.001, rel=1e-6)
    assert float(w_test_power(b1.delta0)) == pytest.approx(0.80, abs=1e-9)
    b20 = b_method(20)
    power = stats.ncx2.sf(stats.chi2.isf(b20.alpha, 20), 20, b20.lambda0)
    assert power == pytest.approx(0.80, abs=1e-9) and b1.alpha < b20.alpha < 1
    lam = noncentrality_for(0.05, 0.5, 3)
    assert stats.ncx2.sf(stats.chi2.isf(0.05, 3), 3, lam) == pytest.approx(0.5, abs=1e-9)


def test_the_4_sigma_rule_and_the_w_test_standardize_differently():
    """The 4 sigma0_hat rule divides a residual by its observation's sigma, |v| sqrt(p) / sigma0_hat; the w-test by
    the residual's own, v / (sigma0 sqrt(q_vv)). Observations 0 (weight 4: 2.4) and 1 (2.3) exceed 4 sigma0_hat =
    1.58, 2 (1.5) does not; the largest goes first. Observation 2 sits far out on the line (redundancy number
    0.24): its residual shows a quarter of its error, and its w (3.1 at sigma0 = 1) is the largest."""
    n = 200
    design, p = _line(n), np.ones(n)
    design[2, 1] = 15.0
    p[0] = 4.0
    v = np.full(n, 0.3) * np.where(np.arange(n) % 2, 1, -1)
    v[:3] = [1.2, -2.3, 1.5]
    res = AdjustmentResiduals(v, n - 2, p, residual_cofactor_diagonal(design, p))
    assert round(4 * math.sqrt(res.sigma0_sq_hat_um2), 2) == 1.58
    assert list(select_4sigma(res)) == [0] and list(select_4sigma(res, one_at_a_time=False)) == [0, 1]
    assert res.redundancy_numbers[2] == pytest.approx(0.235, abs=0.001)
    w = w_statistics(res, 1.0)
    assert np.allclose(w, v / np.sqrt(res.qvv_diag)) and int(np.argmax(np.abs(w))) == 2
    assert list(select_w_test(res, 1.0, alpha0=0.01)) == [2] and select_w_test(res, 1.0).size == 0  # 3.09 < 3.29
    mdb = minimal_detectable_bias_um(res, 2.0)
    assert np.allclose(mdb, 4.1321 * 2.0 / np.sqrt(p * res.redundancy_numbers), rtol=1e-4)


def test_minimal_detectable_bias_is_found_with_power_1_minus_beta0():
    """A bias equal to observation 3's MDB in a weighted line fit of 10: the w-test flags observation 3 in 80 % of
    4,000 trials, within 3 SE (0.0063)."""
    rng = np.random.default_rng(27)
    trials, n, i, sigma0 = 4000, 10, 3, 2.0
    design, weights = _line(n), np.linspace(1.0, 3.0, n)
    q = residual_cofactor_diagonal(design, weights)
    mdb = minimal_detectable_bias_um(AdjustmentResiduals(np.zeros(n), n - 2, weights, q), sigma0)[i]
    obs = rng.standard_normal((n, trials)) * (sigma0 / np.sqrt(weights))[:, None]
    obs[i] += mdb
    v = _residuals(design, weights, obs)
    w = np.array([w_statistics(AdjustmentResiduals(v[:, t], n - 2, weights, q), sigma0)[i] for t in range(trials)])
    rate = np.mean(np.abs(w) > w_critical_value(0.001))
    assert abs(rate - 0.80) < 3 * _se(0.80, trials)


def test_data_snooping_finds_6_sigma_errors_with_at_most_1_percent_false_rejections():
    """Issue 15's done-when: one 6 sigma error per trial in a 20-point line fit (redundancy numbers 0.81-0.95),
    1,000 seeded trials. Found in >= 95 % (the power at delta = 6 sqrt(r_i), averaged over where the error fell, is
    0.99; found matches it within 3 SE); good observations rejected <= 1 % (expected ~alpha0 = 0.1 %). The seed's
    4 sigma0_hat rule on the same data finds almost none: the error inflates sigma0_hat at df 18 and shows only
    r_i of itself in its residual."""
    rng = np.random.default_rng(28)
    trials, n, sigma0 = 1000, 20, 1.5
    design, weights = _line(n), np.ones(n)
    r = residual_cofactor_diagonal(design, weights)
    found = false = found_4sigma = 0
    predicted = []
    for _ in range(trials):
        clean = design @ [10.0, 2.0] + sigma0 * rng.standard_normal(n)
        inj = inject_gross_errors(clean, sigma0, 1, 6.0, rng)
        run = data_snooping(_adjuster(design, inj.observations_um, weights), n, sigma0)
        s = rejection_summary(n, run.rejected, inj.indices)
        found, false = found + s.injected_rejected, false + s.false_rejections
        found_4sigma += rejection_summary(
            n, reject_4sigma(_adjuster(design, inj.observations_um, weights), n).rejected, inj.indices
        ).injected_rejected
        predicted.append(float(w_test_power(6.0 * math.sqrt(r[inj.indices[0]]))))
    rate, power = found / trials, float(np.mean(predicted))
    assert rate >= 0.95 and abs(rate - power) < 3 * _se(power, trials)
    assert false / (trials * (n - 1)) <= 0.01
    assert found_4sigma / trials < 0.05


def test_at_the_seeds_redundancy_the_w_test_finds_most_6_sigma_errors_and_the_4_sigma_rule_none():
    """A random design of 40 observations and 24 unknowns: mean redundancy number 0.40, approach D's 122 / 304.
    6 sigma errors: the w-test finds 0.62 here, 0.66 predicted (asserted > 0.45 with 300 trials, SE 0.028),
    below the done-when's 95 %, which needs r_i >= 0.68 at alpha0 = 0.001; the 4 sigma0_hat rule finds < 5 %."""
    rng = np.random.default_rng(29)
    trials, n = 300, 40
    design, weights = rng.standard_normal((n, 24)), np.ones(n)
    assert float(np.mean(residual_cofactor_diagonal(design, weights))) == pytest.approx(0.40)
    found = found_4sigma = 0
    for _ in range(trials):
        inj = inject_gross_errors(rng.standard_normal(n), 1.0, 1, 6.0, rng)
        adjust = _adjuster(design, inj.observations_um, weights)
        found += rejection_summary(n, data_snooping(adjust, n, 1.0).rejected, inj.indices).injected_rejected
        found_4sigma += rejection_summary(n, reject_4sigma(adjust, n).rejected, inj.indices).injected_rejected
    assert found / trials > 0.45 and found_4sigma / trials < 0.05
    assert float(w_test_power(6.0 * math.sqrt(0.68))) == pytest.approx(0.95, abs=0.005)


def test_inject_gross_errors_is_seeded_and_the_summary_counts():
    obs, sigma = np.zeros(50), np.linspace(1.0, 2.0, 50)
    a = inject_gross_errors(obs, sigma, 4, 6.0, seed=7, candidates=np.arange(10, 30))
    b = inject_gross_errors(obs, sigma, 4, 6.0, seed=7, candidates=np.arange(10, 30))
    assert np.array_equal(a.indices, b.indices) and np.array_equal(a.observations_um, b.observations_um)
    assert len(set(a.indices)) == 4 and np.all((a.indices >= 10) & (a.indices < 30)) and np.all(obs == 0)
    assert np.allclose(np.abs(a.errors_um), 6.0 * sigma[a.indices]) and np.allclose(
        a.observations_um[a.indices], a.errors_um
    )
    assert np.count_nonzero(a.observations_um) == 4
    s = rejection_summary(50, rejected=[a.indices[0], a.indices[1], 3], injected=a.indices)
    assert s.as_row() == {
        "n_observations": 50,
        "n_rejected": 3,
        "n_injected": 4,
        "n_injected_rejected": 2,
        "n_missed": 2,
        "n_false_rejections": 1,
    }
    with pytest.raises(AdjustmentError, match="candidates"):
        inject_gross_errors(obs, 1.0, 21, 6.0, seed=1, candidates=np.arange(20))


def test_iterate_rejection_maps_masks_and_stops():
    """Two 20 sigma errors: dropped one per adjustment, indices into all observations, 3 adjustments; with all at
    once (seed's rule without one_at_a_time) both go in the first pass; a cap and an adjust that returns the wrong
    length are handled."""
    rng = np.random.default_rng(30)
    n, design, weights = 30, _line(30), np.ones(30)
    obs = rng.standard_normal(n)
    obs[[4, 17]] += [20.0, -20.0]
    adjust = _adjuster(design, obs, weights)
    run = data_snooping(adjust, n, 1.0)
    assert sorted(run.rejected) == [4, 17] and run.adjustments == 3 and run.stopped == "clean"
    assert run.keep.sum() == 28 and run.result.v_um.size == 28 and run.result.dof == 26
    at_once = iterate_rejection(adjust, n, lambda res: select_4sigma(res, k=2.5, one_at_a_time=False))
    assert set(at_once.rejected) >= {4, 17} and at_once.adjustments >= 2
    capped = data_snooping(adjust, n, 1.0, max_rejections=1)
    assert capped.rejected == (4,) or capped.rejected == (17,)
    assert capped.stopped == "max_rejections"
    with pytest.raises(AdjustmentError, match="kept observations"):
        iterate_rejection(lambda keep: AdjustmentResiduals(np.ones(5), 3), n, lambda res: np.array([], dtype=int))


# ---- eq. 17 against check points ---------------------------------------------------------------------------------


def test_check_point_ratio_interval_covers_when_the_covariance_is_right():
    """18 check points (Table 9's n_c) with unequal variances, errors drawn from them: each axis's RMSE / S inside
    its 95 % interval in 95 % of 2,000 trials within 3 SE (0.0049); S is eq. 17 at the check points."""
    rng = np.random.default_rng(31)
    trials, n_c = 2000, 18
    var = rng.uniform(0.5, 3.0, (n_c, 3)) * [1.0, 1.3, 2.5]
    inside = {axis: 0 for axis in "UVWP"}
    for _ in range(trials):
        ratios = check_point_ratios(rng.standard_normal((n_c, 3)) * np.sqrt(var), var)
        for axis, r in ratios.items():
            inside[axis] += r.inside
    for axis, count in inside.items():
        assert abs(count / trials - 0.95) < 3 * _se(0.95, trials), (axis, count)
    e17 = eq17_standard_errors_mm(var)
    assert ratios["U"].S_mm == pytest.approx(e17.S_U_mm) and ratios["P"].S_mm == pytest.approx(e17.S_P_mm)
    assert ratios["W"].rmse_mm == pytest.approx(ratios["W"].ratio * ratios["W"].S_mm)


def test_check_point_ratio_with_a_joint_covariance_and_eq17_counts():
    """A diagonal joint covariance gives the diagonal path's dof; correlation between the points lowers it
    (equicorrelation 0.5 among 18 points: (tr C)^2 / tr C^2 = 18 / (1 + 17 * 0.25) = 3.43 for equal variances).
    NaN coordinates (not unknowns) leave eq. 17's per-axis counts."""
    n_c = 18
    var = np.ones((n_c, 3))
    e = np.random.default_rng(32).standard_normal((n_c, 3))
    plain = check_point_ratios(e, var)
    joint = check_point_ratios(e, var, cov_mm2=np.eye(3 * n_c))
    assert all(plain[a].dof == pytest.approx(joint[a].dof) for a in "UVWP") and plain["P"].dof == pytest.approx(36)
    corr = np.eye(3 * n_c)
    u = np.arange(0, 3 * n_c, 3)
    corr[np.ix_(u, u)] = 0.5 + 0.5 * np.eye(n_c)
    assert check_point_ratios(e, var, cov_mm2=corr)["U"].dof == pytest.approx(18 / (1 + 17 * 0.25))
    c = np.full((5, 3), 4.0)
    c[:2, 2] = np.nan
    e17 = eq17_standard_errors_mm(c)
    assert (e17.n_U, e17.n_V, e17.n_W) == (5, 5, 3) and e17.S_W_mm == pytest.approx(2.0)
    assert e17.S_P_mm == pytest.approx(math.sqrt(8.0))
