"""Formula identities, per-point formulas against finite differences of equations 4-6, rigorous covariance
against the per-point formulas and against Monte Carlo."""

import numpy as np
import pytest

from pipeline.accuracy import abdel_aziz as accuracy
from pipeline.accuracy.covariance import intersection_covariance_m2
from pipeline.adjustment.intersection import intersect_lsq
from pipeline.camera.exposure import Exposure
from pipeline.config import CameraConfig, StationConfig


def test_s2_unit_at_stations_and_half_at_midpoint():
    base = 7.0
    x = np.array([0.0, base, 0.5 * base])
    s = accuracy.per_point_sigma_m(x, np.full(3, 10.0), np.zeros(3), c_mm=1.0, base_m=base, sigma_mm=1.0)
    s2 = (s[:, 0] / 10.0) ** 2
    np.testing.assert_allclose(s2, [1.0, 1.0, 0.5], rtol=1e-12)
    # and 0.5 is the minimum
    grid = np.linspace(-2, 3, 2001) * base
    sg = accuracy.per_point_sigma_m(grid, np.full(grid.size, 10.0), 0 * grid, 1.0, base, 1.0)[:, 0]
    assert (sg / 10.0).min() ** 2 == pytest.approx(0.5, abs=1e-6)


@pytest.mark.parametrize("h", [1.0, 1.25, 2.0, 5.5, 12.0])
def test_equation_11_equals_10_3_for_symmetric_stations(h):
    h1, h2 = 0.5 * (h - 1), 0.5 * (h + 1)
    assert accuracy.mean_s2(h1, h2) == pytest.approx(h * h / 6 + 0.5, rel=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_mean_s2_and_r2_are_averages_of_the_per_point_terms(seed):
    rng = np.random.default_rng(seed)
    h1, h2 = rng.uniform(-3, 3, 2)
    if -h1 > h2:
        h1, h2 = -h1, -h2  # an interval -h1 <= u <= h2 needs -h1 <= h2
    u = np.linspace(-h1, h2, 200_001)
    s2 = 2 * u**2 - 2 * u + 1
    # trapezoid mean over a fine grid; its error is far below 1e-8 here
    assert accuracy.mean_s2(h1, h2) == pytest.approx(np.trapezoid(s2, u) / (h1 + h2), rel=1e-8)
    v1, v2 = rng.uniform(0, 4, 2)
    w = np.linspace(-v1, v2, 200_001)
    assert accuracy.mean_r2(v1, v2) == pytest.approx(np.trapezoid(0.5 + 2 * w**2, w) / (v1 + v2), rel=1e-8)


def test_present_formulas_case_12_by_hand():
    # case 12: mean distance (20 + 18 + 17) / 3, c = 64 mm, B = 1.2 m, sigma = 5 um
    d = 55.0 / 3
    s = accuracy.present_sigma_m(d, 64.0, 1.2, 0.005) * 1e3
    np.testing.assert_allclose(s, [d / 64 * 5, d**2 / (64 * 1.2) * np.sqrt(2) * 5, d / 64 * 5], rtol=1e-12)


def _normal_case_points(rng, n=50):
    base = rng.uniform(1, 20)
    y0 = rng.uniform(8, 40)
    c = rng.uniform(50, 150)
    x_rel = rng.uniform(-10, 10 + base, n)
    dist = rng.uniform(0.5, 1.0, n) * y0
    z_rel = rng.uniform(-3, 10, n)
    x1 = c * x_rel / dist
    x2 = c * (x_rel - base) / dist
    z = c * z_rel / dist
    return base, c, x_rel, dist, z_rel, x1, x2, z


@pytest.mark.parametrize("seed", range(3))
def test_per_point_formulas_match_finite_differences_of_equations_4_to_6(seed):
    rng = np.random.default_rng(seed)
    base, c, x_rel, dist, z_rel, x1, x2, z = _normal_case_points(rng)
    sigma = 0.005
    obs = np.stack([x1, z, x2, z])  # (4, N)
    truth = accuracy.normal_case_intersection_m(*obs, base, c)
    np.testing.assert_allclose(truth, np.stack([x_rel, dist, z_rel]), rtol=1e-12, atol=1e-12)
    h = 1e-6  # mm; central differences, truncation error ~ h^2
    jac = np.empty((3, 4, obs.shape[1]))
    for k in range(4):
        dp, dm = obs.copy(), obs.copy()
        dp[k] += h
        dm[k] -= h
        jac[:, k] = (
            accuracy.normal_case_intersection_m(*dp, base, c) - accuracy.normal_case_intersection_m(*dm, base, c)
        ) / (2 * h)
    var_fd = sigma**2 * (jac**2).sum(axis=1)  # (3, N) diagonal of sigma^2 J J^T
    per_point = accuracy.per_point_sigma_m(x_rel, dist, z_rel, c, base, sigma)
    np.testing.assert_allclose(per_point**2, var_fd.T, rtol=1e-6)


def _camera(c=100.0):
    return CameraConfig(name="test", principal_distance_mm=c, format_mm=(117.0, 117.0))


def test_covariance_equals_per_point_formulas_in_the_normal_case():
    rng = np.random.default_rng(7)
    base, y0 = 5.0, 25.0
    e1 = Exposure.from_station(_camera(), StationConfig(position_m=(2.0, y0, 2.0)), None)
    e2 = Exposure.from_station(_camera(), StationConfig(position_m=(2.0 + base, y0, 2.0)), None)
    pts = rng.uniform([0, 0, 0], [10, 3, 14], (40, 3))
    cov = intersection_covariance_m2([e1.film_jacobian_mm_per_m(pts), e2.film_jacobian_mm_per_m(pts)], 0.005)
    per_point = accuracy.per_point_sigma_m(pts[:, 0] - 2.0, y0 - pts[:, 1], pts[:, 2] - 2.0, 100.0, base, 0.005)
    np.testing.assert_allclose(np.sqrt(np.diagonal(cov, axis1=1, axis2=2)), per_point, rtol=1e-9)


def test_jacobian_matches_finite_differences_for_a_rotated_camera():
    e = Exposure.from_station(_camera(64.0), StationConfig(position_m=(1.0, 12.0, 2.0), rotation_deg=(4, -9, 2)), None)
    pts = np.random.default_rng(3).uniform([0, 0, 0], [5, 3, 6], (20, 3))
    jac = e.film_jacobian_mm_per_m(pts)
    h = 1e-6
    for k in range(3):
        dp, dm = pts.copy(), pts.copy()
        dp[:, k] += h
        dm[:, k] -= h
        fd = (e.project_film_mm(dp)[0] - e.project_film_mm(dm)[0]) / (2 * h)
        np.testing.assert_allclose(jac[:, :, k], fd, rtol=1e-6, atol=1e-7)


def test_simulation_matches_covariance_on_a_random_normal_case():
    rng = np.random.default_rng(2024)
    base, c, x_rel, dist, z_rel, x1, x2, z = _normal_case_points(rng, n=300)
    sigma = 0.005
    f1, f2 = np.column_stack([x1, z]), np.column_stack([x2, z])
    sim = accuracy.simulate_normal_case(
        f1, f2, np.stack([x_rel, dist, z_rel]), base, c, sigma, trials=4000, seed=np.random.SeedSequence(5)
    )
    expected = accuracy.integration_sigma_m(accuracy.per_point_sigma_m(x_rel, dist, z_rel, c, base, sigma))
    # 4 Monte Carlo standard errors; the second-order (non-linear) bias is ~(sigma/parallax)^2, far below
    assert np.all(np.abs(sim.rms_m - expected) < 4 * sim.se_m), (sim.rms_m, expected, sim.se_m)
    assert np.all(sim.se_m < 0.01 * expected)  # the test has the power to see a 4 % error


def test_simulation_is_independent_of_the_worker_count():
    rng = np.random.default_rng(11)
    base, c, x_rel, dist, z_rel, x1, x2, z = _normal_case_points(rng, n=700)
    args = (np.column_stack([x1, z]), np.column_stack([x2, z]), np.stack([x_rel, dist, z_rel]), base, c, 0.005)
    a = accuracy.simulate_normal_case(*args, trials=1500, seed=np.random.SeedSequence(1), workers=1)
    b = accuracy.simulate_normal_case(*args, trials=1500, seed=np.random.SeedSequence(1), workers=2)
    np.testing.assert_array_equal(a.trial_rms_m, b.trial_rms_m)
    c_ = accuracy.simulate_normal_case(*args, trials=1500, seed=np.random.SeedSequence(2), workers=2)
    assert not np.array_equal(a.trial_rms_m, c_.trial_rms_m)


def test_monte_carlo_least_squares_intersection_matches_covariance_on_random_convergent_geometry():
    """Rotated, convergent stations at different heights: the rigorous covariance sigma^2 (A^T A)^-1 against the
    empirical covariance of Gauss-Newton intersections of noisy film coordinates."""
    rng = np.random.default_rng(99)
    cam = _camera(64.0)
    e1 = Exposure.from_station(cam, StationConfig(position_m=(-1.0, 9.0, 1.5), rotation_deg=(3, -12, 1)), None)
    e2 = Exposure.from_station(cam, StationConfig(position_m=(4.0, 8.0, 2.5), rotation_deg=(-2, 14, -3)), None)
    pts = rng.uniform([0, 0, 0], [3, 2, 4], (5, 3))
    sigma = 0.005
    trials = 4000
    f = np.stack([e1.project_film_mm(pts)[0], e2.project_film_mm(pts)[0]], axis=1)  # (5, 2, 2)
    noisy = f[None] + sigma * rng.standard_normal((trials,) + f.shape)
    est = intersect_lsq([e1, e2], noisy.reshape(-1, 2, 2)).points_m.reshape(trials, 5, 3)
    err = est - pts[None]
    cov = intersection_covariance_m2([e1.film_jacobian_mm_per_m(pts), e2.film_jacobian_mm_per_m(pts)], sigma)
    emp_var = (err**2).mean(axis=0)  # (5, 3)
    pred_var = np.diagonal(cov, axis1=1, axis2=2)
    # the variance estimate of 4000 normal draws has relative standard error sqrt(2/4000) = 2.2 %;
    # 4 of those is 9 %
    np.testing.assert_allclose(emp_var / pred_var, 1.0, atol=0.09)
    assert np.abs(err.mean(axis=0)).max() < 4 * np.sqrt(pred_var.max() / trials)
