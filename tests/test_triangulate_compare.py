"""Triangulation estimators and the measured-vs-predicted statistics."""

import numpy as np
import pytest

from pipeline.accuracy.covariance import intersection_covariance_m2
from pipeline.adjustment.intersection import intersect_lsq, normal_case, sandwich_covariance_m2
from pipeline.camera.exposure import Exposure, case_exposures
from pipeline.compare import modes
from pipeline.compare import statistics as compare
from pipeline.config import CameraConfig, StationConfig
from pipeline.testfield.grid import build_test_object
from pipeline.testfield.visibility import stereo_view

CAM = CameraConfig(name="t", principal_distance_mm=64.0, format_mm=(80.0, 80.0))


def _pair(rotated=False):
    r1, r2 = ((2, -8, 1), (-1, 9, -2)) if rotated else ((0, 0, 0), (0, 0, 0))
    e1 = Exposure.from_station(CAM, StationConfig(position_m=(0.0, 12.0, 2.0), rotation_deg=r1), None)
    e2 = Exposure.from_station(
        CAM, StationConfig(position_m=(1.2 if not rotated else 3.0, 12.0, 2.0), rotation_deg=r2), None
    )
    return e1, e2


def test_normal_case_equations_and_lsq_agree_without_noise():
    e1, e2 = _pair()
    pts = np.random.default_rng(0).uniform([0, 0, 0], [2, 3, 6], (30, 3))
    f1, f2 = e1.project_film_mm(pts)[0], e2.project_film_mm(pts)[0]
    np.testing.assert_allclose(normal_case(e1, e2, f1, f2), pts, atol=1e-9)
    lsq = intersect_lsq([e1, e2], np.stack([f1, f2], axis=1))
    np.testing.assert_allclose(lsq.points_m, pts, atol=1e-9)
    assert np.abs(lsq.residuals_mm).max() < 1e-9 and lsq.redundancy == 1


def test_lsq_covariance_and_residual_sigma_under_noise():
    e1, e2 = _pair(rotated=True)
    rng = np.random.default_rng(1)
    pts = rng.uniform([0, 0, 0], [3, 2, 4], (400, 3))
    sigma = 0.005
    f = np.stack([e1.project_film_mm(pts)[0], e2.project_film_mm(pts)[0]], axis=1)
    noisy = f + sigma * rng.standard_normal(f.shape)
    lsq = intersect_lsq([e1, e2], noisy, sigma_mm=sigma)
    # the a-priori covariance at the solution: sigma^2 (A^T A)^-1 with A the Jacobian there
    at = lsq.points_m
    expected = intersection_covariance_m2([e1.film_jacobian_mm_per_m(at), e2.film_jacobian_mm_per_m(at)], sigma)
    np.testing.assert_allclose(lsq.cov_m2, expected, rtol=1e-8)
    # 400 residual dof: the estimate's relative standard error is 1/sqrt(800) = 3.5 %; allow 4 of those
    assert compare.sigma_from_residuals_mm(lsq.residuals_mm, lsq.redundancy) == pytest.approx(sigma, rel=0.14)
    assert compare.sigma_from_truth_mm(noisy, f) == pytest.approx(sigma, rel=0.05)


def test_sandwich_covariance_is_the_lsq_covariance_for_its_own_weights_and_the_monte_carlo_one_otherwise():
    """G C Gᵀ equals (Aᵀ W A)⁻¹ when C is the weights' own block diagonal, and the spread of the weighted
    intersection when the observations correlate between the photos (4000 draws per point: the Monte Carlo
    variance has a relative standard error of sqrt(2 / 4000) = 2.2 %; 4 of those)."""
    e1, e2 = _pair(rotated=True)
    rng = np.random.default_rng(7)
    pts = rng.uniform([0, 0, 0], [3, 2, 4], (3, 3))
    weights = np.broadcast_to(np.diag([0.004, 0.006]) ** 2, (3, 2, 2, 2)).copy()
    f = np.stack([e1.project_film_mm(pts)[0], e2.project_film_mm(pts)[0]], axis=1)
    block = np.zeros((3, 4, 4))
    block[:, :2, :2], block[:, 2:, 2:] = weights[:, 0], weights[:, 1]
    lsq = intersect_lsq([e1, e2], f, cov_mm2=weights)
    np.testing.assert_allclose(sandwich_covariance_m2([e1, e2], pts, weights, block), lsq.cov_m2, rtol=1e-8)
    full = block.copy()
    full[:, 0, 2] = full[:, 2, 0] = -0.6 * 0.004**2  # x shared with the opposite sign
    full[:, 1, 3] = full[:, 3, 1] = 0.7 * 0.006**2
    draws = 4000
    noise = np.einsum("nij,dnj->dni", np.linalg.cholesky(full), rng.standard_normal((draws, 3, 4)))
    noisy = (f.reshape(3, 4)[None] + noise).reshape(draws * 3, 2, 2)
    est = intersect_lsq([e1, e2], noisy, cov_mm2=np.tile(weights, (draws, 1, 1, 1))).points_m.reshape(draws, 3, 3)
    mc_var = np.var(est - pts[None], axis=0)
    expected = np.einsum("nii->ni", sandwich_covariance_m2([e1, e2], pts, weights, full))
    np.testing.assert_allclose(mc_var, expected, rtol=4 * np.sqrt(2 / draws))
    change = expected / np.einsum("nii->ni", lsq.cov_m2)
    assert np.all(change.max(axis=1) > 1.3), change  # the correlation matters here: at least one axis 30 % more


def test_effective_dof_of_equal_variances_is_the_count():
    v = np.ones((50, 3))
    np.testing.assert_allclose(compare.effective_dof(v, repetitions=4), 200)
    # a single dominant point carries ~1 degree of freedom
    v[0] = 1e6
    assert compare.effective_dof(v)[0] == pytest.approx(1.0, rel=1e-3)


def test_ratio_interval_covers_95_percent_with_unequal_variances():
    """Seeded Monte Carlo of the whole statistic: heterogeneous per-point sigmas, RMS over 60 points."""
    rng = np.random.default_rng(5)
    s = rng.uniform(0.5, 3.0, (60, 3))
    pred = np.sqrt(np.mean(s**2, axis=0))
    nu = compare.effective_dof(s**2)
    trials = 20_000
    err = s[None] * rng.standard_normal((trials, 60, 3))
    ratio = np.sqrt(np.mean(err**2, axis=1)) / pred
    lo, hi = compare.ratio_interval(nu)
    coverage = ((ratio >= lo) & (ratio <= hi)).mean(axis=0)
    # Satterthwaite is approximate; the binomial standard error of 20,000 draws is 0.15 %
    np.testing.assert_allclose(coverage, 0.95, atol=0.01)


def test_p_values_are_uniform_under_the_prediction_and_match_the_interval():
    """The two-sided p-value is 0.05 on the interval's bounds, and across seeded draws of the statistic (known
    and estimated sigma) uniform: 5 % below 0.05, Kolmogorov-Smirnov not rejecting."""
    nu = np.array([40.0, 200.0, 1000.0])
    lo, hi = compare.ratio_interval(nu)
    np.testing.assert_allclose(compare.ratio_p_value(lo, nu), 0.05, rtol=1e-6)
    np.testing.assert_allclose(compare.ratio_p_value(hi, nu), 0.05, rtol=1e-6)
    lo_f, hi_f = compare.ratio_interval(nu, nu_sigma=150)
    np.testing.assert_allclose(compare.ratio_p_value(hi_f, nu, 150), 0.05, rtol=1e-6)
    rng = np.random.default_rng(11)
    trials = 4000
    ratio = np.sqrt(rng.chisquare(nu, (trials, 3)) / nu)
    p = compare.ratio_p_value(ratio, nu)
    assert np.abs((p < 0.05).mean(axis=0) - 0.05).max() <= 0.012  # 3.5 binomial SE of 4000 draws
    cal = compare.calibration(p)
    assert cal["cases"] == trials and np.all(cal["p_uniform"] > 0.001)
    # a prediction 10 % too small shows up as a whole, even where few single cases fall outside
    biased = compare.calibration(compare.ratio_p_value(ratio[:20] * 1.1, nu))
    assert biased["p_uniform"][2] < 0.001 and biased["outside"][2] >= 15


def test_verdict_words():
    v = compare.judge(np.array([1.0, 2.0, 0.5]), np.ones(3), np.array([100.0, 100.0, 100.0]))
    assert v.inside.tolist() == [True, False, False]
    assert v.words == "worse than predicted in Y; better than predicted in Z"
    assert compare.judge(np.ones(3), np.ones(3), np.full(3, 50.0)).words == "consistent"


def test_evaluate_on_synthetic_detections(paper_config):
    """Exact film coordinates plus N(0, 0.2 um) as a detector would give: the image sigma is recovered without
    truth, the measured accuracy matches the covariance prediction at that sigma, and the comparator mode
    recovers the paper's simulation."""
    obj = build_test_object(paper_config.test_object)
    i = 11  # case 12
    view = stereo_view(obj, *case_exposures(paper_config, paper_config.cases[i]))
    ids = np.flatnonzero(view.visible)
    film = np.stack([view.film1_mm[ids], view.film2_mm[ids]], axis=1)
    rng = np.random.default_rng(0)
    obs = [(ids, film + 0.0002 * rng.standard_normal(film.shape)) for _ in range(4)]
    # the image sigma without truth: one redundant observation (the y-parallax) per point and repetition
    e1, e2 = case_exposures(paper_config, paper_config.cases[i])
    res = np.concatenate([intersect_lsq([e1, e2], f).residuals_mm for _, f in obs])
    sigma, nu_sigma = compare.sigma_from_residuals_mm(res, redundancy=1), len(res)
    assert nu_sigma == 4 * len(ids)
    # 1912 residual dof: relative standard error 1.6 %; 4 of those
    assert sigma == pytest.approx(0.0002, rel=0.065)
    img = modes.evaluate(paper_config, i, obj, obs, "image", None)
    assert img.sigma_image_um == pytest.approx(sigma * 1e3, rel=1e-12)  # the same estimate, without truth
    assert img.repetition_correlation < 0.05  # independent realisations (SE of the estimate ~0.02)
    assert img.verdict.words == "consistent"
    assert img.sigma_image_truth_um == pytest.approx(0.2, rel=0.03)
    np.testing.assert_allclose(img.measured_mm, img.measured_eq456_mm, rtol=1e-3)  # normal case: same estimator
    comp = modes.comparator_observations(obs[0], 0.005, 10, np.random.SeedSequence(3))
    res = modes.evaluate(paper_config, i, obj, comp, "comparator", float(np.hypot(0.005, sigma)))
    assert res.verdict.words == "consistent"
    np.testing.assert_allclose(res.measured_mm, res.predicted_mm["simulation"], rtol=0.05)


def test_repetitions_sharing_part_of_their_noise_count_for_less(paper_config):
    """Four realisations that share half of their error variance (as sensor realisations of one render share
    its residue): the shared fraction is recovered without truth from the residuals, and the degrees of
    freedom of the sums of squares shrink to K / (1 + (K - 1) rho^2) = 2.3 repetitions' worth (a mean's
    K / (1 + (K - 1) rho) = 1.6 would be too few: tests/test_statistics.py)."""
    obj = build_test_object(paper_config.test_object)
    i = 11
    view = stereo_view(obj, *case_exposures(paper_config, paper_config.cases[i]))
    ids = np.flatnonzero(view.visible)
    film = np.stack([view.film1_mm[ids], view.film2_mm[ids]], axis=1)
    rng = np.random.default_rng(4)
    shared = 0.0002 * rng.standard_normal(film.shape)
    obs = [(ids, film + shared + 0.0002 * rng.standard_normal(film.shape)) for _ in range(4)]
    img = modes.evaluate(paper_config, i, obj, obs, "image", None)
    # 478 points: the one-way ANOVA estimate has a standard error of ~0.03 here
    assert img.repetition_correlation == pytest.approx(0.5, abs=0.1)
    alone = modes.evaluate(paper_config, i, obj, obs[:1], "image", None)
    lo4, lo1 = img.verdict.lo, alone.verdict.lo
    k_eff = 4 / (1 + 3 * img.repetition_correlation**2)
    # the interval's width follows the effective count: ~1 / sqrt(nu), nu = k_eff x one repetition's
    np.testing.assert_allclose((1 - lo4) / (1 - lo1), 1 / np.sqrt(k_eff), rtol=0.1)


def test_markdown_to_html_is_self_contained():
    from pipeline.report.html import markdown_to_html

    md = "# T\n\nsome **bold** text\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n- x\n- y\n\n![cap](figures/f.png)\n"
    page = markdown_to_html(md, {"f.png": b"\x89PNG fake"}, "t")
    assert "<h1>T</h1>" in page and "<strong>bold</strong>" in page and "<td>1</td>" in page and "<li>y</li>" in page
    assert 'src="data:image/png;base64,iVBORyBmYWtl"' in page and "figures/" not in page
