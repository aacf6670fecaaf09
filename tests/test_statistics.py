"""Monte Carlo checks of the statistics the verdicts rest on, each tolerance from its own standard error: the
effective number of correlated repetitions for a sum of squares, and the joint verdict's false-alarm rate on a
real intersection geometry (axes correlated through the parallax)."""

from __future__ import annotations

import math

import numpy as np

from pipeline.accuracy.covariance import intersection_covariance_m2, rms_sigma_m
from pipeline.adjustment.intersection import intersect_lsq
from pipeline.camera.exposure import case_exposures
from pipeline.compare.statistics import (
    effective_dof,
    effective_repetitions,
    joint_axis_level,
    judge,
    ratio_correlation,
    ratio_interval,
    repetitions_for,
    sidak_level,
    sigma_from_residuals_mm,
    sum_of_squares_correlation,
)
from pipeline.config import load_config
from pipeline.stages.case import image_repetitions
from pipeline.testfield.grid import build_test_object
from pipeline.testfield.visibility import stereo_view

from .conftest import REPO


def test_effective_repetitions_of_a_sum_of_squares_is_k_over_1_plus_k_minus_1_rho_squared():
    """K = 8 repetitions of N = 50 errors sharing rho = 0.5: the sum of squares has 2 E[S]^2 / Var[S] degrees of
    freedom; the formula gives N K / (1 + (K - 1) rho^2) = 145.5 (the mean's K / (1 + (K - 1) rho) would give 88.9).
    20,000 draws estimate the dof to ~1 % (delta method: sqrt(2 / T) on the variance, plus the kurtosis term);
    tolerance 4 %."""
    rng = np.random.default_rng(12)
    k, n, rho, trials = 8, 50, 0.5, 20_000
    shared = rng.standard_normal((trials, n, 1))
    own = rng.standard_normal((trials, n, k))
    e = math.sqrt(rho) * shared + math.sqrt(1 - rho) * own
    s = (e * e).sum(axis=(1, 2))
    dof = 2 * s.mean() ** 2 / s.var()
    expected = n * effective_repetitions(k, rho)
    assert abs(dof / expected - 1) < 0.04, (dof, expected)
    assert abs(dof / (n * k / (1 + (k - 1) * rho)) - 1) > 0.3  # the formula for a mean is far off


def _paper_case(index: int):
    cfg = load_config(REPO / "configs" / "paper_table1.yaml")
    obj = build_test_object(cfg.test_object)
    e1, e2 = case_exposures(cfg, cfg.cases[index])
    pts = obj.points_m[obj.points_m[:, 0] <= 8.0]  # a third of the targets keeps the draws fast
    return e1, e2, pts


def _draws(e1, e2, pts, sigma_mm, trials, rng, estimate_sigma: bool):
    """Ratios measured / predicted (trials, 3) for N(0, sigma) film errors on both photos, their dof (3,), the
    sigma's dof (None: known) and the sums-of-squares correlation (3, 3). The trials are intersected in one call
    (each point is intersected on its own, so stacking trials changes nothing)."""
    n = len(pts)
    film = np.stack([e1.project_film_mm(pts)[0], e2.project_film_mm(pts)[0]], axis=1)
    cov = intersection_covariance_m2([e1.film_jacobian_mm_per_m(pts), e2.film_jacobian_mm_per_m(pts)], 1.0)
    nu = effective_dof(np.einsum("nii->ni", cov))
    noisy = np.tile(film, (trials, 1, 1)) + sigma_mm * rng.standard_normal((trials * n, 2, 2))
    lsq = intersect_lsq([e1, e2], noisy)
    err = (lsq.points_m - np.tile(pts, (trials, 1))).reshape(trials, n, 3)
    measured = np.sqrt(np.mean(err**2, axis=1))
    if estimate_sigma:
        res = lsq.residuals_mm.reshape(trials, n, 4)
        sigma = np.array([sigma_from_residuals_mm(r, redundancy=1) for r in res])
    else:
        sigma = np.full(trials, sigma_mm)
    ratio = measured / (rms_sigma_m(cov)[None, :] * sigma[:, None])
    return ratio, nu, (float(n) if estimate_sigma else None), sum_of_squares_correlation(cov)


def test_the_joint_verdict_raises_a_false_alarm_in_5_percent_of_right_predictions():
    """Right predictions on paper case 12's geometry (X and Z share the x-parallax): the joint verdict is wrong
    5 % of the time within 1.5 % (2,000 draws: binomial SE 0.49 %, so 3 SE), with a known sigma (chi-square)
    and with sigma estimated from the residuals (F, shared by the axes); Šidák's independent-axes level, and all
    three per-axis 95 % intervals at once, are off by more (measured: F 3.0 % and 9-12 %)."""
    rng = np.random.default_rng(7)
    e1, e2, pts = _paper_case(11)
    for estimate in (False, True):
        ratio, nu, nu_sigma, corr_ss = _draws(e1, e2, pts, 0.005, 2000, rng, estimate)
        joint = joint_axis_level(ratio_correlation(nu, corr_ss, nu_sigma))
        lo, hi = ratio_interval(nu, joint, nu_sigma)
        alarm = np.any((ratio < lo) | (ratio > hi), axis=1)
        assert abs(alarm.mean() - 0.05) <= 0.015, (estimate, alarm.mean())
        lo95, hi95 = ratio_interval(nu, 0.95, nu_sigma)
        assert np.any((ratio < lo95) | (ratio > hi95), axis=1).mean() > alarm.mean() + 0.025
        if estimate:
            slo, shi = ratio_interval(nu, sidak_level(0.95, 3), nu_sigma)
            assert np.any((ratio < slo) | (ratio > shi), axis=1).mean() < 0.04
        # the production path gives the same verdicts, and p_joint is the same test as a p-value
        for r, a in zip(ratio[:40], alarm[:40]):
            v = judge(r, np.ones(3), nu, nu_sigma=nu_sigma, corr_ss=corr_ss)
            assert (v.words != "consistent") == a and (v.p_joint < 0.05) == a


def test_joint_level_is_sidak_for_independent_axes_and_the_level_for_identical_ones():
    """The copula's per-axis level: 0.95^(1/3) = 0.98305 for independent axes, 0.95 for perfectly correlated ones,
    in between for an image-mode correlation. Tolerance 2.5e-3: 3.5 standard errors of a level read off the 95 %
    quantile of 100,000 fixed draws (SE sqrt(0.05 x 0.95 / 1e5) ~ 7e-4)."""
    assert abs(joint_axis_level(np.eye(3)) - sidak_level(0.95, 3)) < 2.5e-3
    assert abs(joint_axis_level(np.ones((3, 3))) - 0.95) < 2.5e-3
    shared = ratio_correlation(np.array([100.0, 100.0, 100.0]), np.eye(3), nu_sigma=20.0)
    assert np.allclose(shared[0, 1], (1 / 40) / (1 / 200 + 1 / 40))  # the shared sigma's share of the variance
    assert 0.95 + 5e-3 < joint_axis_level(shared) < sidak_level(0.95, 3) - 5e-3


def test_repetitions_are_sized_for_the_interval_actually_used():
    """With sigma estimated (F), the interval is wider than chi-square's, so more repetitions are needed for the
    same half-width; the count given reaches it (checked against the exact F quantiles)."""
    nu_one, nu_sigma_one = np.array([40.0, 60.0, 50.0]), 40.0
    k_chi2 = repetitions_for(nu_one, 0.075, 500)
    k_f = repetitions_for(nu_one, 0.075, 500, nu_sigma_one=nu_sigma_one)
    assert k_f > 1.5 * k_chi2
    lo, hi = ratio_interval(nu_one * k_f, 0.95, nu_sigma_one * k_f)
    assert np.all((hi - lo) / 2 <= 0.075 * 1.02)  # the normal approximation of the half-width, within 2 %
    lo, hi = ratio_interval(nu_one * k_chi2, 0.95, nu_sigma_one * k_chi2)
    assert np.any((hi - lo) / 2 > 0.075 * 1.2)  # sized for chi-square, the F interval misses the target


def test_auto_image_repetitions_follow_the_interval_of_the_observations_given():
    """`image_repetitions: auto` on one paper case: detections with their own covariances are judged with
    chi-square (the prediction is made at them), detections without with F (sigma-hat from the y-parallaxes), which
    needs more repetitions; each count is the smallest that reaches the target half-width."""
    cfg = load_config(REPO / "configs" / "paper_table1.yaml")
    assert cfg.compare.image_repetitions == "auto"
    obj = build_test_object(cfg.test_object)
    ci = 15  # case 16: few points, so K is well above 1
    e1, e2 = case_exposures(cfg, cfg.cases[ci])
    view = stereo_view(obj, e1, e2)
    ids = np.flatnonzero(view.visible)
    film = np.stack([view.film1_mm[ids], view.film2_mm[ids]], axis=1)
    with_cov = image_repetitions(cfg, ci, (ids, film, np.ones((len(ids), 2, 2, 2))), obj)
    without = image_repetitions(cfg, ci, (ids, film, np.full((len(ids), 2, 2, 2), np.nan)), obj)
    assert 1 < with_cov < without <= cfg.compare.max_image_repetitions
    pts = obj.points_m[ids]
    cov = intersection_covariance_m2([e1.film_jacobian_mm_per_m(pts), e2.film_jacobian_mm_per_m(pts)], 1.0)
    nu_one = effective_dof(np.einsum("nii->ni", cov))
    half = cfg.compare.target_halfwidth

    def half_width(k: int, nu_sigma_one: float | None) -> float:
        lo, hi = ratio_interval(nu_one * k, 0.95, None if nu_sigma_one is None else nu_sigma_one * k)
        return float(np.max(hi - lo) / 2)

    # the count comes from the normal approximation of the half-width, exact within 2 %
    for k, nu_sigma_one in ((with_cov, None), (without, float(len(ids)))):
        assert half_width(k, nu_sigma_one) <= half * 1.02 and half_width(k - 1, nu_sigma_one) > half * 0.98, k
