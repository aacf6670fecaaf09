"""The 7-parameter 3-D similarity: recovery of a known transform, parameter and transformed-point covariances
against Monte Carlo, the centre-of-gravity decoupling, and the errors on bad input."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.adjustment.similarity import fit_similarity, similarity_jacobian, transformed_covariance_m2
from pipeline.errors import AdjustmentError

ROT = Rotation.from_rotvec([0.3, -0.5, 1.2]).as_matrix()
SCALE, SHIFT_M = 2.3, np.array([10.0, -4.0, 7.0])


def _control(rng, n=8):
    source = rng.uniform([-3, -2, -1], [3, 2, 1.5], (n, 3))
    return source, SCALE * source @ ROT.T + SHIFT_M


def _errors(fit, ref) -> np.ndarray:
    """(7,) parameter error of fit against ref in the module's parameterisation (s, delta, t_c)."""
    delta = Rotation.from_matrix(fit.target_from_source @ ref.target_from_source.T).as_rotvec()
    return np.concatenate([[fit.scale - ref.scale], delta, fit.target_centroid_m - ref.target_centroid_m])


@pytest.mark.parametrize("weights", ["unit", "per_point", "anisotropic"])
def test_recovers_a_known_transform_noise_free(weights):
    rng = np.random.default_rng(1)
    source, target = _control(rng)
    kw = {
        "unit": {},
        "per_point": {"sigma_m": rng.uniform(0.5, 2.0, len(source))},
        "anisotropic": {"sigma_m": rng.uniform(0.5, 2.0, (len(source), 3))},
    }[weights]
    fit = fit_similarity(target, source, **kw)
    # noise-free: only rounding, ~1e-15 relative on coordinates of size ~10
    assert fit.scale == pytest.approx(SCALE, rel=1e-12)
    np.testing.assert_allclose(fit.target_from_source, ROT, atol=1e-12)
    np.testing.assert_allclose(fit.translation_m, SHIFT_M, atol=1e-11)
    np.testing.assert_allclose(fit.apply(source), target, atol=1e-11)
    assert fit.sigma0 < 1e-10
    assert fit.redundancy == 3 * len(source) - 7
    assert (fit.iterations == 0) == (weights != "anisotropic")


def test_centre_of_gravity_decouples_translation_for_isotropic_weights():
    rng = np.random.default_rng(2)
    source, target = _control(rng)
    fit = fit_similarity(target, source, sigma_m=rng.uniform(0.5, 2.0, len(source)))
    cov = fit.cov_prior
    # exactly zero in exact arithmetic: the centre of gravity is the weighted one
    assert np.abs(cov[4:, :4]).max() < 1e-12 * np.sqrt(cov[4, 4] * cov[0, 0])
    assert np.abs(cov[0, 1:4]).max() < 1e-12 * np.sqrt(cov[0, 0] * cov[1, 1])


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    source, target = _control(rng)
    fit = fit_similarity(target, source)
    pts = rng.uniform(-4, 4, (5, 3))
    jac = similarity_jacobian(pts, fit.scale, fit.target_from_source, fit.source_centroid_m)
    h = 1e-6

    def apply(p):
        rot = Rotation.from_rotvec(p[1:4]).as_matrix() @ fit.target_from_source
        return (fit.scale + p[0]) * (pts - fit.source_centroid_m) @ rot.T + fit.target_centroid_m + p[4:]

    for k in range(7):
        step = np.zeros(7)
        step[k] = h
        fd = (apply(step) - apply(-step)) / (2 * h)
        # central differences: truncation ~h^2 |f'''| ~ 1e-11 here, rounding ~1e-16 / h ~ 1e-10
        np.testing.assert_allclose(fd, jac[:, :, k], atol=1e-8)


@pytest.mark.parametrize("anisotropic", [False, True])
def test_monte_carlo_parameter_and_transformed_point_covariance(anisotropic):
    rng = np.random.default_rng(20 + anisotropic)
    source, target = _control(rng)
    n = len(source)
    if anisotropic:
        a = rng.normal(size=(n, 3, 3)) * 0.01
        cov = a @ a.transpose(0, 2, 1) + 1e-5 * np.eye(3)
        kw = {"cov_m2": cov}
    else:
        sig = rng.uniform(0.005, 0.02, n)
        cov = sig[:, None, None] ** 2 * np.eye(3)
        kw = {"sigma_m": sig}
    chol = np.linalg.cholesky(cov)
    ref = fit_similarity(target, source, **kw)  # noise-free: the true parameters with the prior covariance
    check_source = rng.uniform([-6, -4, -2], [6, 4, 3], (6, 3))
    check_cov = 0.004**2 * np.eye(3) * np.ones((6, 1, 1))  # the check points' own model covariance
    pred_points = transformed_covariance_m2(ref, check_source, check_cov, a_posteriori=False)
    trials = 1500 if anisotropic else 3000  # Gauss-Newton costs ~2 ms a fit, the closed form ~0.2 ms
    errs, point_errs, s02 = [], [], []
    for _ in range(trials):
        noisy = target + np.einsum("nij,nj->ni", chol, rng.standard_normal((n, 3)))
        fit = fit_similarity(noisy, source, **kw)
        errs.append(_errors(fit, ref))
        measured = check_source + 0.004 * rng.standard_normal(check_source.shape)
        point_errs.append(fit.apply(measured) - ref.apply(check_source))
        s02.append(fit.sigma0**2)
    errs, point_errs = np.array(errs), np.array(point_errs)
    se_var = np.sqrt(2.0 / trials)  # relative standard error of a variance from `trials` normal draws
    # each parameter's variance within 4 standard errors (9 % at 3000 draws, 15 % at 1500)
    np.testing.assert_allclose(np.mean(errs**2, axis=0) / np.diag(ref.cov_prior), 1.0, atol=4 * se_var)
    # jointly: the Mahalanobis distance is chi2 with 7 dof, mean 7, standard error sqrt(14 / trials)
    d2 = np.einsum("ki,ij,kj->k", errs, np.linalg.inv(ref.cov_prior), errs)
    assert abs(d2.mean() - 7.0) < 4 * np.sqrt(14.0 / trials)
    # transformed check points, per point and axis
    emp = np.mean(point_errs**2, axis=0)
    pred = np.diagonal(pred_points, axis1=1, axis2=2)
    np.testing.assert_allclose(emp / pred, 1.0, atol=4 * se_var)
    # sigma0^2 is unbiased: mean over draws, each with variance 2 / redundancy
    assert abs(np.mean(s02) - 1.0) < 4 * np.sqrt(2.0 / (ref.redundancy * trials))


def test_a_posteriori_covariance_scales_with_sigma0():
    rng = np.random.default_rng(5)
    source, target = _control(rng)
    fit = fit_similarity(target + 0.01 * rng.standard_normal(target.shape), source, sigma_m=0.01)
    np.testing.assert_allclose(fit.cov, fit.sigma0**2 * fit.cov_prior, rtol=1e-15)
    pts = rng.uniform(-3, 3, (4, 3))
    ratio = transformed_covariance_m2(fit, pts) / transformed_covariance_m2(fit, pts, a_posteriori=False)
    np.testing.assert_allclose(ratio, fit.sigma0**2, rtol=1e-12)


def test_errors_on_bad_input():
    rng = np.random.default_rng(6)
    source, target = _control(rng)
    with pytest.raises(AdjustmentError, match=r"at least 3 control points .* found 2; fix: add control points"):
        fit_similarity(target[:2], source[:2])
    line = np.outer(np.linspace(0, 1, 5), [1.0, 2.0, -0.5]) + [1.0, 0.0, 3.0]
    with pytest.raises(AdjustmentError, match=r"not all on one line .* found them collinear .* fix: add a control"):
        fit_similarity(SCALE * line @ ROT.T, line)
    bad = source.copy()
    bad[3, 1] = np.nan
    with pytest.raises(AdjustmentError, match=r"source_m: expected finite coordinates, found NaN or inf in rows \[3\]"):
        fit_similarity(target, bad)
    with pytest.raises(AdjustmentError, match=r"target_m: expected an \(N, 3\) array, found shape \(8, 2\)"):
        fit_similarity(target[:, :2], source)
    with pytest.raises(AdjustmentError, match=r"the same shape, found \(7, 3\) and \(8, 3\)"):
        fit_similarity(target[:7], source)
    with pytest.raises(AdjustmentError, match=r"expected sigma_m a positive scalar"):
        fit_similarity(target, source, sigma_m=-1.0)
    with pytest.raises(AdjustmentError, match=r"positive-definite covariances"):
        fit_similarity(target, source, cov_m2=np.zeros((8, 3, 3)))
