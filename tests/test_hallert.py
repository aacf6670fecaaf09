"""Hallert's separate plan and height adjustments: the seed's arithmetic, the closed forms against the normal
equations they come from, his m formulas against seeded Monte Carlo of the transforms (within 2 % at every
point), unbiased mu, and the rigorous least-squares counterparts with any weights and in 3-D.

Plan is object (X, Z), height the depth Y (hallert.PLAN_AXES, HEIGHT_AXIS)."""

import numpy as np
import pytest

from pipeline.accuracy.hallert import (
    HEIGHT_AXIS,
    PLAN_AXES,
    fit_height,
    fit_plan,
    hallert_k,
    height_mean_error_m,
    height_variance_m2,
    height_weight_coefficient,
    plan_covariance_m2,
    plan_mean_error_m,
    similarity_covariance_m2,
)
from pipeline.adjustment.similarity import fit_similarity, transformed_covariance_m2
from pipeline.errors import AdjustmentError

# The paper's mu = 0.05 mm and i = 0.02 mm on the photo, here at 1:10 in object metres: k = 0.16 either way.
MU_M, I_M = 0.5e-3, 0.2e-3
SCALE, ALPHA = 2.5, 0.3  # object = V rot(alpha) (model - model centre) + object centre, Hallert's sign of alpha
DRAWS = 40_000  # the RMS of 40,000 normal draws has a relative standard error 1/sqrt(2 * 40,000) = 0.35 %

CONTROL = np.array([[0.1, 0.0, -1.4], [3.9, 2.1, -1.3], [4.2, 0.4, 1.5], [0.0, 3.0, 1.2], [2.0, 2.0, 0.1],
                    [1.1, 0.8, 0.6], [3.0, 2.9, -0.2]])  # fmt: skip
# Check points from the centre of gravity out to twice the control's extent, plan and depth.
CHECK = np.array([[2.05, 1.6, -0.2], [1.0, 0.2, -0.9], [3.5, 3.0, 0.9], [-1.5, 1.0, 0.0], [6.0, 0.5, 2.5],
                  [2.0, 2.5, -3.5], [-3.0, 2.8, 3.0], [7.5, 1.2, -2.8], [0.5, 0.1, 2.9], [4.5, 2.2, -0.3]])  # fmt: skip


def _model_from_object_xz(xz, model_centre, object_centre):
    """Inverse of object = V rot(alpha) (model - model_centre) + object_centre (Hallert's plan equations)."""
    d = (xz - object_centre) / SCALE
    c, s = np.cos(ALPHA), np.sin(ALPHA)
    return np.stack([c * d[..., 0] - s * d[..., 1], s * d[..., 0] + c * d[..., 1]], axis=-1) + model_centre


def _plan_setup():
    given = CONTROL[:, PLAN_AXES]
    centre = given.mean(axis=0)
    model_centre = np.array([-0.7, 0.4])
    return (
        given,
        _model_from_object_xz(given, model_centre, centre),
        _model_from_object_xz(CHECK[:, PLAN_AXES], model_centre, centre),
    )


def test_the_seeds_arithmetic():
    # "If i = +-0.02 mm. k is found to be 0.16."
    assert hallert_k(0.02, 0.05) == pytest.approx(0.16, rel=1e-12)
    # "If the camera constant is 200 mm., mu can be written as H/4,000": 0.05 mm times the scale number H / c
    h_m = 1500.0
    given = CONTROL[:, PLAN_AXES] * 100
    m = plan_mean_error_m(
        given, CHECK[:, PLAN_AXES] * 100, mu_m=0.05e-3 * h_m / 0.200, pointing_error_m=0.02e-3 * h_m / 0.2
    )
    s2 = np.sum((CHECK[:, PLAN_AXES] * 100 - given.mean(0)) ** 2, axis=1)
    ss = np.sum((given - given.mean(0)) ** 2)
    np.testing.assert_allclose(m, h_m / 4000 * np.sqrt(1 / len(given) + s2 / ss + 0.16), rtol=1e-12)


def test_plan_closed_forms_are_the_normal_equations_of_the_observation_table():
    rng = np.random.default_rng(1)
    given, model, _ = _plan_setup()
    model = model + 0.01 * rng.standard_normal(model.shape)  # residuals large enough to make [vv] non-trivial
    fit = fit_plan(given, model, preliminary=(SCALE * 0.97, ALPHA + 0.02))
    # Hallert's table: v = A (dX_s, dY_s, d_alpha, dV') + (X' - X), with the given points' dX, dY as coefficients
    dev = given - given.mean(axis=0)
    a = np.zeros((2 * len(given), 4))
    a[::2, 0], a[1::2, 1] = 1, 1
    a[::2, 2], a[::2, 3], a[1::2, 2], a[1::2, 3] = dev[:, 1], dev[:, 0], -dev[:, 0], dev[:, 1]
    c, s = SCALE * 0.97 * np.cos(ALPHA + 0.02), SCALE * 0.97 * np.sin(ALPHA + 0.02)
    dm = model - model.mean(axis=0)
    prelim = np.column_stack([c * dm[:, 0] + s * dm[:, 1], c * dm[:, 1] - s * dm[:, 0]]) + given.mean(axis=0)
    misclosure = (prelim - given).ravel()
    sol, rss, *_ = np.linalg.lstsq(a, -misclosure, rcond=None)
    got = [*fit.d_centroid_xz_m, fit.d_alpha_rad, fit.d_scale_rel]
    np.testing.assert_allclose(got, sol, rtol=1e-10, atol=1e-14)  # both exact: rounding only
    assert fit.vv_m2 == pytest.approx(rss[0], rel=1e-9)
    assert fit.redundancy == 2 * len(given) - 4


def test_plan_recovers_the_transform_and_iterates_to_it_from_a_poor_start():
    given, model, check_model = _plan_setup()
    fit = fit_plan(given, model)  # Hallert's preliminary (squared-distance weights) is already the solution
    np.testing.assert_allclose([fit.scale, fit.alpha_rad], [SCALE, ALPHA], rtol=1e-13)
    np.testing.assert_allclose(fit.apply(check_model), CHECK[:, PLAN_AXES], atol=1e-13)
    start = (SCALE * 0.9, ALPHA - 0.1)
    errors = [0.1 + 0.1]  # |dV/V| + |d alpha| of the start
    for _ in range(4):
        fit = fit_plan(given, model, preliminary=start)
        start = (float(fit.scale), float(fit.alpha_rad))
        errors.append(abs(fit.scale / SCALE - 1) + abs(fit.alpha_rad - ALPHA))
    # one correction is a Gauss-Newton step: the error is squared each time (measured factor 0.3-0.45), down to
    # rounding after three
    assert all(e1 < e0**2 for e0, e1 in zip(errors[:3], errors[1:4])), errors
    assert errors[-1] < 1e-13


def test_plan_monte_carlo_matches_hallerts_m_at_every_point_and_mu_is_unbiased():
    rng = np.random.default_rng(2)
    given, model, check_model = _plan_setup()
    noisy = model + MU_M / SCALE * rng.standard_normal((DRAWS,) + model.shape)  # model errors at the control
    fit = fit_plan(given, noisy)
    pointed = check_model + I_M / SCALE * rng.standard_normal((DRAWS,) + check_model.shape)  # pointing error i
    err = fit.apply(pointed) - CHECK[:, PLAN_AXES]
    rms = np.sqrt(np.mean(err**2, axis=0))  # (M, 2): X and Z separately
    m = plan_mean_error_m(given, CHECK[:, PLAN_AXES], MU_M, I_M)
    ratio = rms / m[:, None]
    # 2 % at every point and coordinate: 5.7 Monte Carlo standard errors; the non-linear terms are ~(mu/S)^2
    np.testing.assert_allclose(ratio, 1.0, atol=0.02)
    # X and Z uncorrelated, as m^2 I says: correlation coefficient within 4 / sqrt(draws) = 0.02 of zero
    corr = np.mean(err[..., 0] * err[..., 1], axis=0) / (rms[:, 0] * rms[:, 1])
    assert np.abs(corr).max() < 4 / np.sqrt(DRAWS)
    # E[mu^2] = sigma^2: mu^2 / sigma^2 is chi2 / oe per draw, variance 2 / oe; 4 standard errors of the mean
    assert abs(np.mean(fit.mu_m**2) / MU_M**2 - 1) < 4 * np.sqrt(2 / (fit.redundancy * DRAWS))
    # with each draw's own mu the formula is what a practitioner gets; its RMS over draws is the same m
    np.testing.assert_allclose(np.sqrt(np.mean(fit.mean_error_m(CHECK[:, PLAN_AXES], I_M) ** 2, 0)) / m, 1, atol=0.02)


def _height_setup():
    xz, depth = CONTROL[:, PLAN_AXES], CONTROL[:, HEIGHT_AXIS]
    centre = xz.mean(axis=0)

    def solid(points_xz):  # the model's error as a solid: height-register shift and two tilts
        return 0.02 + 1.5e-3 * (points_xz[:, 0] - centre[0]) - 2.5e-3 * (points_xz[:, 1] - centre[1])

    return xz, depth, solid


def test_height_closed_forms_are_the_normal_equations_of_the_observation_table():
    rng = np.random.default_rng(3)
    xz, depth, solid = _height_setup()
    observed = depth + solid(xz) + 0.01 * rng.standard_normal(len(xz))
    fit = fit_height(xz, observed, depth)
    dev = xz - xz.mean(axis=0)
    a = np.column_stack([np.ones(len(xz)), dev[:, 0], -dev[:, 1]])  # Hallert's table: dh0, X d_eta, -Y d_xi
    sol, rss, *_ = np.linalg.lstsq(a, -(observed - depth), rcond=None)
    np.testing.assert_allclose([fit.dh0_m, fit.d_eta, fit.d_xi], sol, rtol=1e-10)  # both exact: rounding only
    assert fit.vv_m2 == pytest.approx(rss[0], rel=1e-9)
    inv = np.linalg.inv(a.T @ a)
    w = fit.weight_coefficients
    np.testing.assert_allclose(
        [w["alpha_alpha"], w["beta_beta"], w["gamma_gamma"], w["beta_gamma"]],
        [inv[0, 0], inv[1, 1], inv[2, 2], inv[1, 2]],  # the weight coefficients: the inverse normal matrix
        rtol=1e-12,
    )
    q = height_weight_coefficient(xz, CHECK[:, PLAN_AXES])
    rows = np.column_stack([np.ones(len(CHECK)), (CHECK[:, PLAN_AXES] - xz.mean(0)) * [1, -1]])
    np.testing.assert_allclose(q, np.einsum("mi,ij,mj->m", rows, inv, rows), rtol=1e-12)


def test_height_monte_carlo_matches_hallerts_m_at_every_point_and_mu_is_unbiased():
    rng = np.random.default_rng(4)
    xz, depth, solid = _height_setup()
    observed = depth + solid(xz) + MU_M * rng.standard_normal((DRAWS, len(xz)))
    fit = fit_height(xz, observed, depth)
    check_xz, check_depth = CHECK[:, PLAN_AXES], CHECK[:, HEIGHT_AXIS]
    pointed = check_depth + solid(check_xz) + I_M * rng.standard_normal((DRAWS, len(CHECK)))
    rms = np.sqrt(np.mean((fit.apply(check_xz, pointed) - check_depth) ** 2, axis=0))
    m = height_mean_error_m(xz, check_xz, MU_M, I_M)
    # 2 % at every point: 5.7 Monte Carlo standard errors; the model is linear, so nothing else enters
    np.testing.assert_allclose(rms / m, 1.0, atol=0.02)
    # E[mu^2] = sigma^2 with n - 3 = 4 degrees of freedom: 4 standard errors of the mean
    assert fit.redundancy == len(xz) - 3
    assert abs(np.mean(fit.mu_m**2) / MU_M**2 - 1) < 4 * np.sqrt(2 / (fit.redundancy * DRAWS))


def test_rigorous_counterparts_equal_hallert_for_equal_weights():
    given = CONTROL[:, PLAN_AXES]
    cov = plan_covariance_m2(given, CHECK[:, PLAN_AXES], MU_M, pointing_error_m=I_M)
    m = plan_mean_error_m(given, CHECK[:, PLAN_AXES], MU_M, I_M)
    np.testing.assert_allclose(cov, m[:, None, None] ** 2 * np.eye(2), rtol=1e-12, atol=1e-12 * m.max() ** 2)
    var = height_variance_m2(given, CHECK[:, PLAN_AXES], MU_M, pointing_error_m=I_M)
    np.testing.assert_allclose(var, height_mean_error_m(given, CHECK[:, PLAN_AXES], MU_M, I_M) ** 2, rtol=1e-12)


def test_rigorous_plan_and_height_with_unequal_correlated_weights_against_monte_carlo():
    """Weighted least squares (not Hallert's equal weights) in the linear form of the plan similarity and the
    height adjustment, batched over draws, against plan_covariance_m2 and height_variance_m2."""
    rng = np.random.default_rng(5)
    draws = 20_000  # variances to 4 sqrt(2 / 20,000) = 4 %
    given, model, check_model = _plan_setup()
    n = len(given)
    a = rng.normal(size=(n, 2, 2)) * MU_M
    cov = a @ a.transpose(0, 2, 1) + (0.3 * MU_M) ** 2 * np.eye(2)  # object-frame covariance of each misclosure
    chol = np.linalg.cholesky(cov)
    c, s = np.cos(ALPHA), np.sin(ALPHA)
    model_from_object = np.array([[c, -s], [s, c]]) / SCALE  # the linear part of _model_from_object_xz
    noise = np.einsum("ij,njk,dnk->dni", model_from_object, chol, rng.standard_normal((draws, n, 2)))
    dm = model + noise
    dm = dm - dm.mean(axis=1, keepdims=True)
    design = np.zeros((draws, n, 2, 4))  # (X_s, Z_s, V cos, V sin): X = X_s + a dx + b dz, Z = Z_s + a dz - b dx
    design[..., 0, 0], design[..., 1, 1] = 1, 1
    design[..., 0, 2], design[..., 0, 3], design[..., 1, 2], design[..., 1, 3] = (
        dm[..., 0], dm[..., 1], dm[..., 1], -dm[..., 0]
    )  # fmt: skip
    w = np.linalg.inv(cov)
    normal = np.einsum("dnai,nab,dnbj->dij", design, w, design)
    rhs = np.einsum("dnai,nab,nb->di", design, w, given)
    p = np.linalg.solve(normal, rhs[..., None])[..., 0]
    pointed = check_model + I_M / SCALE * rng.standard_normal((draws,) + check_model.shape)
    dc = pointed - (model + noise).mean(axis=1, keepdims=True)
    est = np.stack(
        [p[:, None, 0] + p[:, None, 2] * dc[..., 0] + p[:, None, 3] * dc[..., 1],
         p[:, None, 1] + p[:, None, 2] * dc[..., 1] - p[:, None, 3] * dc[..., 0]], axis=-1,
    )  # fmt: skip
    err = est - CHECK[:, PLAN_AXES]
    emp = np.einsum("dmi,dmj->mij", err, err) / draws
    pred = plan_covariance_m2(given, CHECK[:, PLAN_AXES], cov_m2=cov, pointing_error_m=I_M)
    se = np.sqrt(2 / draws)
    np.testing.assert_allclose(np.diagonal(emp, axis1=1, axis2=2) / np.diagonal(pred, axis1=1, axis2=2), 1, atol=4 * se)
    # the off-diagonal term too (standard error of a covariance <= sqrt((var_x var_z + cov^2) / draws))
    tol = 4 * np.sqrt((pred[:, 0, 0] * pred[:, 1, 1] + pred[:, 0, 1] ** 2) / draws)
    assert np.all(np.abs(emp[:, 0, 1] - pred[:, 0, 1]) < tol)
    # height with unequal sigma per control point
    sig = MU_M * rng.uniform(0.5, 2.0, n)
    xz, depth, _ = _height_setup()
    h = sig * rng.standard_normal((draws, n))
    dev = xz - xz.mean(axis=0)
    hd = np.column_stack([np.ones(n), dev[:, 0], -dev[:, 1]])
    sol = np.linalg.solve(hd.T @ (hd / sig[:, None] ** 2), (hd / sig[:, None] ** 2).T @ h.T).T  # (draws, 3)
    rows = np.column_stack([np.ones(len(CHECK)), (CHECK[:, PLAN_AXES] - xz.mean(axis=0)) * [1, -1]])
    err_h = I_M * rng.standard_normal((draws, len(CHECK))) - sol @ rows.T
    pred_h = height_variance_m2(xz, CHECK[:, PLAN_AXES], sig, pointing_error_m=I_M)
    np.testing.assert_allclose(np.mean(err_h**2, axis=0) / pred_h, 1, atol=4 * se)


def test_rigorous_3d_similarity_covariance_against_monte_carlo_of_fit_similarity():
    rng = np.random.default_rng(6)
    draws = 3000  # ~1 ms a fit; variances to 4 sqrt(2 / 3000) = 10 %
    rot = np.array([[np.cos(ALPHA), 0, -np.sin(ALPHA)], [0, 1, 0], [np.sin(ALPHA), 0, np.cos(ALPHA)]])
    model = (CONTROL - CONTROL.mean(0)) @ rot / SCALE + [0.3, -4.0, 0.2]  # object = V rot (model - c) + c_object
    check_model = (CHECK - CONTROL.mean(0)) @ rot / SCALE + [0.3, -4.0, 0.2]
    ref = fit_similarity(CONTROL, model, sigma_m=MU_M)
    pred = similarity_covariance_m2(CONTROL, CHECK, MU_M, pointing_error_m=I_M)
    # the same covariance from the fitted similarity's own propagation: linearised elsewhere, equal exactly
    same = transformed_covariance_m2(
        ref, check_model, (I_M / SCALE) ** 2 * np.eye(3)[None].repeat(len(CHECK), 0), False
    )
    np.testing.assert_allclose(same, pred, rtol=1e-8, atol=1e-8 * pred.max())
    errs = np.empty((draws, len(CHECK), 3))
    for d in range(draws):
        fit = fit_similarity(CONTROL, model + MU_M / SCALE * rng.standard_normal(model.shape), sigma_m=MU_M)
        errs[d] = fit.apply(check_model + I_M / SCALE * rng.standard_normal(check_model.shape)) - CHECK
    emp = np.mean(errs**2, axis=0)
    np.testing.assert_allclose(emp / np.diagonal(pred, axis1=1, axis2=2), 1, atol=4 * np.sqrt(2 / draws))


def test_errors_on_bad_input():
    given = CONTROL[:, PLAN_AXES]
    with pytest.raises(AdjustmentError, match=r"fit_plan: expected at least 3 control points .* found 2"):
        fit_plan(given[:2], given[:2])
    with pytest.raises(AdjustmentError, match=r"fit_plan: expected model coordinates of shape \(\.\.\., 7, 2\)"):
        fit_plan(given, given[:6])
    with pytest.raises(AdjustmentError, match=r"all at one point \(\[ss\] = 0\)"):
        fit_plan(np.ones((4, 2)), np.ones((4, 2)))
    line = np.column_stack([np.arange(5.0), 2 * np.arange(5.0)])
    with pytest.raises(AdjustmentError, match=r"not all on one line in plan .* fix: add a control point off"):
        fit_height(line, np.zeros(5), np.zeros(5))
    with pytest.raises(AdjustmentError, match=r"fit_height: expected at least 4 control points"):
        fit_height(given[:3], np.zeros(3), np.zeros(3))
    with pytest.raises(AdjustmentError, match=r"finite observed heights \(\.\.\., 7\) and given heights \(7,\)"):
        fit_height(given, np.full(7, np.nan), np.zeros(7))
