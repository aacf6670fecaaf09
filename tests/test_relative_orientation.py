"""Relative orientation from the coplanarity condition: known poses recovered on convergent, rotated and
distorted-camera pairs over tilted planes; y-parallaxes; the returned covariances against Monte Carlo; errors."""

import cv2
import numpy as np
import pytest

from pipeline.adjustment.intersection import intersect_lsq
from pipeline.adjustment.relative import (
    coplanarity_condition,
    relative_orientation,
    y_parallax_mm,
)
from pipeline.camera.frames import CV_FROM_CAM, cam_from_object
from pipeline.camera.model import CameraModel
from pipeline.errors import AdjustmentError

CAM = CameraModel(principal_distance_mm=35.0, pixel_pitch_mm=0.006, width_px=6000, height_px=4000, name="35")
# Principal-point offsets and Brown-Conrady terms moving the corners by tens of pixels, two different lenses.
CAM_A = CameraModel(
    principal_distance_mm=35.0, pixel_pitch_mm=0.006, width_px=6000, height_px=4000, principal_point_mm=(0.3, -0.2),
    k1=-3.0e-5, k2=2.0e-8, k3=-1.0e-11, p1=1.0e-5, p2=-2.0e-5, name="A",
)  # fmt: skip
CAM_B = CameraModel(
    principal_distance_mm=50.0, pixel_pitch_mm=0.005, width_px=6000, height_px=4000, principal_point_mm=(-0.25, 0.15),
    k1=1.5e-5, k2=-1.0e-8, p1=-8.0e-6, p2=1.2e-5, name="B",
)  # fmt: skip

# (camera 1, camera 2, rotation 1 deg, rotation 2 deg, station 1 m, station 2 m); object frame of camera/frames.py
GEOMETRIES = {
    "convergent": (CAM, CAM, (3.0, 15.0, -2.0), (-4.0, -15.0, 5.0), (0.0, 9.0, 0.3), (3.0, 9.4, -0.2)),
    "omega_kappa": (CAM, CAM, (10.0, 4.0, 8.0), (-6.0, -3.0, -12.0), (0.0, 9.0, 0.0), (3.0, 8.6, 0.5)),
    "distorted_two_cameras": (CAM_A, CAM_B, (2.0, 12.0, 3.0), (-3.0, -10.0, -4.0), (0.0, 10.0, 0.2), (3.5, 10.3, -0.3)),
}


def _tilted_planes(rng, per_plane=20) -> np.ndarray:
    """(3 per_plane, 3) points on three planes near the paper's depths Y = 0, 2, 3, each tilted in X and Z."""
    pts = []
    for y0, tilt_x, tilt_z in [(0.0, 0.15, -0.2), (2.0, -0.25, 0.1), (3.0, 0.1, 0.3)]:
        x = rng.uniform(-1.0, 4.0, per_plane)
        z = rng.uniform(-1.5, 1.5, per_plane)
        pts.append(np.column_stack([x, y0 + tilt_x * (x - 1.5) + tilt_z * z, z]))
    return np.concatenate(pts)


def _pair(name, rng):
    """Ideal film coordinates of both photos through the pixels (distortion added, then removed) and the truth in
    the model frame at the true base length."""
    cam1, cam2, rot1, rot2, c1, c2 = GEOMETRIES[name]
    r1, r2 = cam_from_object(rot1), cam_from_object(rot2)
    c1, c2 = np.array(c1), np.array(c2)
    pts = _tilted_planes(rng)
    films, keep = [], np.ones(len(pts), bool)
    for cam, r, c in [(cam1, r1, c1), (cam2, r2, c2)]:
        uv, depth = cam.project(pts, r, c)
        keep &= (depth > 0) & np.all((uv >= 0) & (uv <= [cam.width_px - 1, cam.height_px - 1]), axis=1)
        films.append(cam.ideal_from_pixel(uv))
    base = np.linalg.norm(c2 - c1)
    truth = {
        "cam2_from_model": r2 @ r1.T,
        "base_m": r1 @ (c2 - c1),
        "model_points_m": (pts[keep] - c1) @ r1.T,
        "base_length_m": base,
    }
    return films[0][keep], films[1][keep], cam1, cam2, truth


@pytest.mark.parametrize("name", list(GEOMETRIES))
def test_recovers_a_known_relative_pose_noise_free(name):
    f1, f2, cam1, cam2, truth = _pair(name, np.random.default_rng(1))
    assert len(f1) >= 40  # most of the 60 points are imaged on both photos
    ro = relative_orientation(f1, f2, cam1, cam2, sigma_mm=0.001, base_length_m=truth["base_length_m"])
    # noise-free: rounding and the undistortion's Newton iterations (~1e-12 mm on the film) only
    np.testing.assert_allclose(ro.cam2_from_model, truth["cam2_from_model"], atol=1e-9)
    np.testing.assert_allclose(ro.base_m, truth["base_m"], atol=1e-9 * truth["base_length_m"])
    np.testing.assert_allclose(ro.model_points_m, truth["model_points_m"], atol=1e-9 * truth["base_length_m"])
    assert np.abs(ro.y_parallax_mm).max() < 1e-9
    assert np.abs(ro.corrections_mm).max() < 1e-9
    assert ro.sigma0 < 1e-6  # relative to the 1 um given: again rounding only
    assert ro.redundancy == len(f1) - 5 and ro.inliers.all()
    np.testing.assert_allclose(cam_from_object(ro.rotation_deg), ro.cam2_from_model, atol=1e-14)


def test_y_parallax_is_z1_minus_z2_in_the_normal_case():
    rng = np.random.default_rng(2)
    f1, f2 = rng.uniform(-15, 15, (10, 2)), rng.uniform(-15, 15, (10, 2))
    p = y_parallax_mm(f1, f2, 35.0, 35.0, np.eye(3), np.array([1.7, 0.0, 0.0]))
    np.testing.assert_allclose(p, f1[:, 1] - f2[:, 1], atol=1e-12)
    p = y_parallax_mm(f1, f2, 35.0, 50.0, np.eye(3), np.array([1.7, 0.0, 0.0]))
    np.testing.assert_allclose(p, f1[:, 1] * 50.0 / 35.0 - f2[:, 1], atol=1e-12)


def test_y_parallax_is_the_distance_to_opencvs_epipolar_line():
    f1, f2, cam1, cam2, _ = _pair("distorted_two_cameras", np.random.default_rng(3))
    rng = np.random.default_rng(4)
    f1, f2 = f1 + 0.002 * rng.standard_normal(f1.shape), f2 + 0.002 * rng.standard_normal(f2.shape)
    ro = relative_orientation(f1, f2, cam1, cam2, sigma_mm=0.002)
    c1, c2 = cam1.principal_distance_mm, cam2.principal_distance_mm
    # OpenCV's view of the same orientation: p_cv2 = R p_cv1 + t, essential matrix [t]x R on normalised points
    r_cv = CV_FROM_CAM @ ro.cam2_from_model @ CV_FROM_CAM
    t_cv = -CV_FROM_CAM @ ro.cam2_from_model @ ro.base_m
    ess = np.array([[0, -t_cv[2], t_cv[1]], [t_cv[2], 0, -t_cv[0]], [-t_cv[1], t_cv[0], 0]]) @ r_cv
    n1 = np.column_stack([f1[:, 0], -f1[:, 1]]) / c1
    n2 = np.column_stack([f2[:, 0], -f2[:, 1]]) / c2
    lines = cv2.computeCorrespondEpilines(n1.reshape(-1, 1, 2), 1, ess).reshape(-1, 3)  # a^2 + b^2 = 1
    dist_mm = c2 * np.abs(lines[:, 0] * n2[:, 0] + lines[:, 1] * n2[:, 1] + lines[:, 2])
    # both exact: agreement to rounding (lines are float32 in OpenCV: ~1e-7 relative of film coordinates ~20 mm)
    np.testing.assert_allclose(np.abs(ro.y_parallax_mm), dist_mm, atol=1e-5)
    assert np.abs(ro.y_parallax_mm).max() > 1e-3  # the noise is there to be measured


def test_coplanarity_derivatives_match_finite_differences():
    f1, f2, cam1, cam2, truth = _pair("convergent", np.random.default_rng(5))
    x = np.array([0.05, -0.5, 0.12, 0.1, -0.08])
    args = (cam1.principal_distance_mm, cam2.principal_distance_mm)
    f, d_par, d_obs = coplanarity_condition(f1, f2, *args, x, 2.0)
    for k in range(5):
        h = np.zeros(5)
        h[k] = 1e-6
        fd = coplanarity_condition(f1, f2, *args, x + h, 2.0)[0] - coplanarity_condition(f1, f2, *args, x - h, 2.0)[0]
        # central difference: truncation ~h^2 relative, rounding ~1e-16 |F| / h; 1e-7 of the largest term is ample
        np.testing.assert_allclose(fd / 2e-6, d_par[:, k], atol=1e-7 * np.abs(d_par[:, k]).max())
    obs = np.concatenate([f1, f2], axis=1)
    for k in range(4):
        h = np.zeros(4)
        h[k] = 1e-4  # mm; F is bilinear in the two photos' coordinates, so central differences are exact here
        up, dn = obs + h, obs - h
        fd = coplanarity_condition(up[:, :2], up[:, 2:], *args, x, 2.0)[0]
        fd = fd - coplanarity_condition(dn[:, :2], dn[:, 2:], *args, x, 2.0)[0]
        np.testing.assert_allclose(fd / 2e-4, d_obs[:, k], atol=1e-9 * np.abs(d_obs[:, k]).max())


def test_monte_carlo_parameters_and_model_points_match_the_returned_covariances():
    """Correlated, unequal film covariances on the convergent pair: the empirical scatter of the five parameters
    and of the model points over seeded draws against cov_prior_rad2 and model_cov_prior_m2."""
    rng = np.random.default_rng(6)
    f1, f2, cam1, cam2, truth = _pair("convergent", rng)
    n = len(f1)
    sx, sz = 0.0010 * rng.uniform(0.7, 1.4, (n, 2)), 0.0007 * rng.uniform(0.7, 1.4, (n, 2))
    cov = np.zeros((n, 2, 2, 2))
    cov[..., 0, 0], cov[..., 1, 1] = sx**2, sz**2
    cov[..., 0, 1] = cov[..., 1, 0] = 0.3 * sx * sz
    chol = np.linalg.cholesky(cov)
    base = truth["base_length_m"]
    ref = relative_orientation(f1, f2, cam1, cam2, cov_mm2=cov, base_length_m=base)
    clean = np.stack([f1, f2], axis=1)
    trials = 400
    par, pts, s02 = np.empty((trials, 5)), np.empty((trials, n, 3)), np.empty(trials)
    for t in range(trials):
        noisy = clean + np.einsum("npij,npj->npi", chol, rng.standard_normal((n, 2, 2)))
        ro = relative_orientation(noisy[:, 0], noisy[:, 1], cam1, cam2, cov_mm2=cov, base_length_m=base)
        par[t], pts[t], s02[t] = ro.parameters_rad, ro.model_points_m, ro.sigma0**2
    err = par - ref.parameters_rad
    se_var = np.sqrt(2.0 / trials)  # relative standard error of a variance from 400 normal draws: 7.1 %
    # each parameter's variance within 4 standard errors (28 %), and no bias beyond 4 standard errors of a mean
    np.testing.assert_allclose(np.mean(err**2, axis=0) / np.diag(ref.cov_prior_rad2), 1.0, atol=4 * se_var)
    assert np.all(np.abs(err.mean(axis=0)) < 4 * np.sqrt(np.diag(ref.cov_prior_rad2) / trials))
    # jointly: Mahalanobis distance chi2 with 5 dof, mean 5 with standard error sqrt(10 / 400) = 0.16
    d2 = np.einsum("ki,ij,kj->k", err, np.linalg.inv(ref.cov_prior_rad2), err)
    assert abs(d2.mean() - 5.0) < 4 * np.sqrt(10.0 / trials)
    # sigma0^2 unbiased: each draw's has variance 2 / redundancy
    assert abs(s02.mean() - 1.0) < 4 * np.sqrt(2.0 / (ref.redundancy * trials))
    # model points, every coordinate: their variances share the orientation's errors, so the mean of the ratios
    # has at most the standard error of one (7.1 %); 4 of those for the mean, 5 for the worst of 3N ratios
    emp = np.mean((pts - ref.model_points_m) ** 2, axis=0)
    ratio = emp / np.diagonal(ref.model_cov_prior_m2, axis1=1, axis2=2)
    assert abs(ratio.mean() - 1.0) < 4 * se_var, ratio.mean()
    assert np.abs(ratio - 1.0).max() < 5 * se_var, np.abs(ratio - 1.0).max()
    # the orientation's share is what makes it right: the intersection alone, with the orientation taken as
    # known, predicts a small fraction of the scatter in this datum (photo 1 and the base length fixed)
    alone = intersect_lsq(list(ref.exposures()), clean, cov_mm2=cov).cov_m2
    assert np.mean(emp / np.diagonal(alone, axis1=1, axis2=2)) > 5.0


def test_ransac_start_flags_a_gross_error_and_reports_it():
    f1, f2, cam1, cam2, _ = _pair("omega_kappa", np.random.default_rng(7))
    f2 = f2.copy()
    f2[4, 1] += 0.5  # 0.5 mm across the epipolar line, 14 mrad at c = 35 mm: far above the 1 mrad threshold
    ro = relative_orientation(f1, f2, cam1, cam2, sigma_mm=0.001)
    assert not ro.inliers[4] and ro.inliers.sum() == len(f1) - 1
    assert ro.sigma0 > 10.0  # the adjustment keeps every point: the blunder shows in sigma0 and its y-parallax
    assert np.argmax(np.abs(ro.y_parallax_mm)) == 4


def test_errors_on_too_few_points_degenerate_geometry_and_bad_input():
    f1, f2, cam1, cam2, truth = _pair("convergent", np.random.default_rng(8))
    with pytest.raises(AdjustmentError, match=r"at least 6 corresponding points .* found 5; fix: measure more"):
        relative_orientation(f1[:5], f2[:5], cam1)
    with pytest.raises(AdjustmentError, match=r"same number of points on both photos, found 40 and 39"):
        relative_orientation(f1[:40], f2[:39], cam1)
    bad = f1.copy()
    bad[2, 0] = np.inf
    with pytest.raises(AdjustmentError, match=r"expected finite film1_mm, found NaN or inf in rows \[2\]"):
        relative_orientation(bad, f2, cam1)
    with pytest.raises(AdjustmentError, match=r"film2_mm as an \(N, 2\) array .* found shape \(\d+, 3\)"):
        relative_orientation(f1, np.column_stack([f2, f2[:, 0]]), cam1)
    with pytest.raises(AdjustmentError, match=r"sigma_mm a positive scalar"):
        relative_orientation(f1, f2, cam1, sigma_mm=0.0)
    with pytest.raises(AdjustmentError, match=r"base_length_m > 0, found -1.0"):
        relative_orientation(f1, f2, cam1, base_length_m=-1.0)
    # zero base: both photos from one station, rotated -- no epipolar geometry
    pts = _tilted_planes(np.random.default_rng(9))
    station = np.array([1.5, 9.0, 0.0])
    g1 = CAM.film_from_camera((pts - station) @ cam_from_object((2, 5, -1)).T)[0]
    g2 = CAM.film_from_camera((pts - station) @ cam_from_object((-3, -6, 2)).T)[0]
    with pytest.raises(AdjustmentError, match=r"two stations"):
        relative_orientation(g1, g2, CAM)
    # all points on one line in space: the rotation about the epipolar plane through it is free
    line = np.outer(np.linspace(-1, 1, 12), [2.0, 0.5, 1.0]) + [1.5, 1.5, 0.0]
    r1, r2 = cam_from_object((3, 15, -2)), cam_from_object((-4, -15, 5))
    h1 = CAM.film_from_camera((line - [0.0, 9.0, 0.3]) @ r1.T)[0]
    h2 = CAM.film_from_camera((line - [3.0, 9.4, -0.2]) @ r2.T)[0]
    with pytest.raises(AdjustmentError, match=r"degenerate configuration .* all points on a line"):
        relative_orientation(h1, h2, CAM)
