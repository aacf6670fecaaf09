"""Bundle adjustment (pipeline/adjustment/bundle.py): the collinearity Jacobians against finite differences, a
convergent ring and a strip recovered noise-free, sigma0^2 within its chi-square interval, the point covariances
and residual cofactors against a seeded Monte Carlo, weighted against fixed control, pixels through a distorted
camera, and degenerate input refused with messages that say expected / found / fix."""

import numpy as np
import pytest
from scipy.stats import chi2

from pipeline.adjustment.bundle import Control, adjust_bundle, film_observations, pixel_observations
from pipeline.adjustment.collinearity import project_with_jacobians, rotation_increment, rotation_matrices
from pipeline.adjustment.joint_covariance import bundle_points_joint_cov_m2
from pipeline.camera.frames import rotation_deg_from
from pipeline.camera.model import CameraModel
from pipeline.errors import AdjustmentError

CAMERA = CameraModel(principal_distance_mm=24.0, pixel_pitch_mm=0.004, width_px=6000, height_px=4000)
SIGMA_MM = 5e-4  # 0.5 um, 1/8 px


def _look_at(position_m, target_m, roll_rad=0.0) -> np.ndarray:
    back = (position_m - target_m) / np.linalg.norm(position_m - target_m)  # y_c points from the scene back
    right = np.cross(back, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    r = np.stack([right, back, np.cross(right, back)])
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]]) @ r


def _observe(rot_deg, pos_m, pts_m, rng=None, sigma_mm=SIGMA_MM, camera=CAMERA):
    """Every point on every photo: (photo, point, film_mm) with N(0, sigma) noise when rng is given."""
    rot = rotation_matrices(np.radians(rot_deg))
    n_photos, n_points = len(pos_m), len(pts_m)
    photo = np.repeat(np.arange(n_photos), n_points)
    point = np.tile(np.arange(n_points), n_photos)
    film, depth = project_with_jacobians([camera] * n_photos, rot, pos_m, pts_m, photo, point, jacobians=False)[:2]
    assert np.all(depth > 0) and np.all(np.abs(film) < np.array(camera.format_mm) / 2)
    if rng is not None:
        film = film + rng.normal(0.0, sigma_mm, film.shape)
    return photo, point, film


def _ring(n_photos=8, n_points=30, seed=0):
    """A convergent ring of photos 5 m from a 2 m cube of points; photo 2 of 8 looks along -X (phi = 90 deg, the
    gimbal lock of omega-phi-kappa)."""
    rng = np.random.default_rng(seed)
    a = 2 * np.pi * np.arange(n_photos) / n_photos
    pos = np.column_stack([5 * np.sin(a), 5 * np.cos(a), 0.8 + 0.2 * rng.normal(size=n_photos)])
    targets = rng.normal(0, 0.1, (n_photos, 3))
    rolls = rng.normal(0, 0.05, n_photos)
    if n_photos == 8:  # photo 2 level, unrolled, looking along -X
        pos[2, 2], targets[2], rolls[2] = 0.0, 0.0, 0.0
    rot = np.array([rotation_deg_from(_look_at(p, t, r)) for p, t, r in zip(pos, targets, rolls)])
    pts = rng.uniform(-1.0, 1.0, (n_points, 3))
    return rot, pos, pts


def _perturbed(rot, pos, pts, seed=1):
    rng = np.random.default_rng(seed)
    return (
        rot + rng.normal(0, 0.3, rot.shape),
        pos + rng.normal(0, 0.03, pos.shape),
        pts + rng.normal(0, 0.02, pts.shape),
    )


def _rot_error(result, rot_deg) -> float:
    return float(np.abs(result.cam_from_object - rotation_matrices(np.radians(rot_deg))).max())


def test_jacobians_match_finite_differences_and_the_camera_model():
    rot_deg, pos, pts = _ring(n_photos=4, n_points=5)
    rot = rotation_matrices(np.radians(rot_deg))
    photo, point = np.repeat(np.arange(4), 5), np.tile(np.arange(5), 4)
    cams = [CAMERA] * 4
    film, _, je, jp = project_with_jacobians(cams, rot, pos, pts, photo, point)
    for j in range(4):
        on = photo == j
        np.testing.assert_allclose(jp[on], CAMERA.film_jacobian_mm_per_m(pts, rot[j], pos[j]), rtol=1e-12)
    h = 1e-6
    for e in range(3):
        d = np.zeros((4, 3))
        d[:, e] = h
        plus = project_with_jacobians(cams, rot @ rotation_increment(d), pos, pts, photo, point, False)[0]
        minus = project_with_jacobians(cams, rot @ rotation_increment(-d), pos, pts, photo, point, False)[0]
        np.testing.assert_allclose((plus - minus) / (2 * h), je[:, :, e], rtol=1e-6, atol=1e-6)
        dp = np.zeros(3)
        dp[e] = h
        plus = project_with_jacobians(cams, rot, pos + dp, pts, photo, point, False)[0]
        minus = project_with_jacobians(cams, rot, pos - dp, pts, photo, point, False)[0]
        np.testing.assert_allclose((plus - minus) / (2 * h), je[:, :, 3 + e], rtol=1e-6, atol=1e-6)
    assert film.shape == (20, 2)


def test_noise_free_ring_recovers_the_truth_through_the_gimbal_lock():
    rot, pos, pts = _ring()
    assert np.abs(rot[2, 1]) == pytest.approx(90.0, abs=1e-9)  # phi = 90 deg, where omega and kappa lock
    photo, point, film = _observe(rot, pos, pts)
    obs = film_observations(photo, point, film, sigma_mm=SIGMA_MM)
    control = Control.of([0, 1, 2, 3], pts[:4], 0.0)
    result = adjust_bundle(CAMERA, *_perturbed(rot, pos, pts), obs, control, tol=1e-10)
    size_m = 5.0
    assert np.abs(result.points_m - pts).max() / size_m < 1e-9
    assert np.abs(result.position_m - pos).max() / size_m < 1e-9
    assert _rot_error(result, rot) < 1e-9
    assert result.sigma0_sq < 1e-12
    assert result.redundancy == 2 * len(photo) - 6 * 8 - 3 * (30 - 4)
    assert 3 <= result.iterations <= 10


def test_sigma0_within_its_chi_square_interval_and_redundancy_numbers_sum_to_the_redundancy():
    rot, pos, pts = _ring(n_points=40)
    photo, point, film = _observe(rot, pos, pts, np.random.default_rng(7))
    obs = film_observations(photo, point, film, sigma_mm=SIGMA_MM)
    result = adjust_bundle(CAMERA, *_perturbed(rot, pos, pts), obs, Control.of([0, 1, 2], pts[:3], 0.0))
    r = result.redundancy
    assert chi2.ppf(0.005, r) / r < result.sigma0_sq < chi2.ppf(0.995, r) / r
    assert result.observation_redundancy.sum() == pytest.approx(r, rel=1e-9)
    assert np.all((result.observation_redundancy > 0) & (result.observation_redundancy < 2))
    # the residuals are orthogonal to the columns of the design: with unit covariances A^T P v = 0 per point
    v, q = result.whitened_residuals()
    assert len(v) == len(q) == 2 * len(photo)
    assert np.sum(v**2) / r == pytest.approx(result.sigma0_sq, rel=1e-12)
    assert q.sum() == pytest.approx(r, rel=1e-9)


def test_point_covariance_and_residual_cofactors_match_a_monte_carlo():
    rot, pos, pts = _ring(n_photos=6, n_points=12, seed=3)
    photo, point, film0 = _observe(rot, pos, pts)
    control = Control.of([0, 1, 2], pts[:3], 0.0)
    start = _perturbed(rot, pos, pts)
    rng = np.random.default_rng(11)
    n_rep = 300
    errors, residuals = [], []
    for _ in range(n_rep):
        obs = film_observations(photo, point, film0 + rng.normal(0, SIGMA_MM, film0.shape), sigma_mm=SIGMA_MM)
        res = adjust_bundle(CAMERA, *start, obs, control, covariance=False)
        errors.append(res.points_m - pts)
        residuals.append(res.residuals_mm)
    obs = film_observations(photo, point, film0, sigma_mm=SIGMA_MM)
    ref = adjust_bundle(CAMERA, *start, obs, control)
    free = np.arange(3, 12)
    predicted = np.einsum("nii->ni", ref.point_cov_prior_m2)[free]  # sigma0 = 1: the noise's own sigma
    measured = np.mean(np.square(errors), axis=0)[free]  # the truth is known: mean square error about it
    ratio = measured / predicted
    se = np.sqrt(2.0 / n_rep)  # standard error of a variance ratio from n_rep normal draws
    assert np.abs(ratio - 1).max() < 4 * se  # 27 coordinates: 4 SE leaves a false alarm ~ 1e-3
    assert abs(ratio.mean() - 1) < 3 * se
    q_diag = np.einsum("mii->mi", ref.residual_cofactor_mm2)
    ratio_v = np.mean(np.square(residuals), axis=0) / q_diag
    assert abs(ratio_v.mean() - 1) < 3 * se
    assert np.abs(ratio_v - 1).max() < 5 * se
    assert np.all(ref.point_cov_prior_m2[:3] == 0.0)  # fixed control: no variance


def test_angles_covariance_from_the_rotation_increment_matches_a_monte_carlo():
    rot, pos, pts = _ring(n_photos=6, n_points=12, seed=3)
    photo, point, film0 = _observe(rot, pos, pts)
    control = Control.of([0, 1, 2], pts[:3], 0.0)
    rng = np.random.default_rng(12)
    angles = []
    for _ in range(200):
        obs = film_observations(photo, point, film0 + rng.normal(0, SIGMA_MM, film0.shape), sigma_mm=SIGMA_MM)
        angles.append(adjust_bundle(CAMERA, rot, pos, pts, obs, control, covariance=False).rotation_deg[0])
    ref = adjust_bundle(CAMERA, rot, pos, pts, film_observations(photo, point, film0, sigma_mm=SIGMA_MM), control)
    predicted = np.diag(ref.photo_cov_prior)[:3]
    measured = np.var(np.radians(angles), axis=0, ddof=1)
    assert np.abs(measured / predicted - 1).max() < 4 * np.sqrt(2.0 / 200)


def test_weighted_control_tends_to_fixed_and_carries_its_own_residuals():
    rot, pos, pts = _ring(n_points=25, seed=5)
    photo, point, film = _observe(rot, pos, pts, np.random.default_rng(8))
    obs = film_observations(photo, point, film, sigma_mm=SIGMA_MM)
    start = _perturbed(rot, pos, pts)
    ids = np.arange(5)
    fixed = adjust_bundle(CAMERA, *start, obs, Control.of(ids, pts[ids], 0.0))
    tight = adjust_bundle(CAMERA, *start, obs, Control.of(ids, pts[ids], 1e-9))
    np.testing.assert_allclose(tight.points_m, fixed.points_m, atol=1e-8)
    assert tight.redundancy == fixed.redundancy + 0  # 15 control coordinates: 15 more unknowns, 15 more observations

    rng = np.random.default_rng(9)
    sigma_c = 2e-3
    noisy = pts[ids] + rng.normal(0, sigma_c, (5, 3))
    weighted = adjust_bundle(CAMERA, *start, obs, Control.of(ids, noisy, sigma_c))
    assert np.abs(weighted.control_residuals_m).max() > 0
    np.testing.assert_allclose(weighted.control_residuals_m, noisy - weighted.points_m[ids], atol=1e-15)
    total = weighted.observation_redundancy.sum() + weighted.control_redundancy.sum()
    assert total == pytest.approx(weighted.redundancy, rel=1e-9)
    var = np.einsum("nii->ni", weighted.point_cov_prior_m2[ids])
    assert np.all((var > 0) & (var < sigma_c**2))  # the photos add to the control's own precision
    # height-only control: X, Y free (inf), Z weighted
    sig = np.tile([np.inf, np.inf, sigma_c], (5, 1))
    with pytest.raises(AdjustmentError, match="datum"):
        adjust_bundle(CAMERA, *start, obs, Control.of(ids[:2], noisy[:2], sig[:2]))


def test_strip_of_five_photos_along_x_with_one_photo_and_a_scale_as_datum():
    rng = np.random.default_rng(4)
    pos = np.column_stack([np.arange(5) * 0.6, np.full(5, 4.0), np.zeros(5)])
    rot = np.zeros((5, 3))  # the normal case: optical axes along -Y
    pts = np.column_stack([rng.uniform(-0.3, 2.7, 60), rng.uniform(-0.5, 0.5, 60), rng.uniform(-1.0, 1.0, 60)])
    photo, point, film = [], [], []
    for j in range(5):
        f, d = CAMERA.film_from_camera(pts - pos[j])
        seen = np.flatnonzero((d > 0) & np.all(np.abs(f) < np.array(CAMERA.format_mm) / 2, axis=1))
        photo += [j] * len(seen)
        point += seen.tolist()
        film.append(f[seen])
    photo, point, film = np.array(photo), np.array(point), np.concatenate(film)
    assert np.all(np.bincount(point, minlength=60) >= 2)
    fixed = np.zeros((5, 6), dtype=bool)
    fixed[0] = True  # photo 0 whole
    fixed[4, 3] = True  # X0 of the last photo: the scale
    obs = film_observations(photo, point, film, sigma_mm=SIGMA_MM)
    start = _perturbed(rot, pos, pts, seed=2)
    start[0][0], start[1][0], start[1][4, 0] = rot[0], pos[0], pos[4, 0]
    result = adjust_bundle(CAMERA, *start, obs, fixed_photo_elements=fixed, tol=1e-10)
    assert np.abs(result.points_m - pts).max() < 1e-9
    assert np.abs(result.position_m - pos).max() < 1e-9
    assert np.all(result.position_m[0] == pos[0]) and result.position_m[4, 0] == pos[4, 0]
    assert np.all(np.diag(result.photo_cov_prior)[:6] == 0) and np.diag(result.photo_cov_prior)[27] == 0

    noisy = film_observations(photo, point, film + rng.normal(0, SIGMA_MM, film.shape), sigma_mm=SIGMA_MM)
    result = adjust_bundle(CAMERA, *start, noisy, fixed_photo_elements=fixed)
    r = result.redundancy
    assert r == 2 * len(photo) - (6 * 4 - 1) - 3 * 60
    assert chi2.ppf(0.005, r) / r < result.sigma0_sq < chi2.ppf(0.995, r) / r


def test_pixel_observations_through_a_distorted_camera_give_the_film_solution():
    cam = CameraModel(principal_distance_mm=24.0, pixel_pitch_mm=0.004, width_px=6000, height_px=4000, k1=2e-4,
                      p1=1e-5, principal_point_mm=(0.05, -0.03))  # fmt: skip
    rot, pos, pts = _ring(n_points=20, seed=6)
    photo, point, film = _observe(rot, pos, pts, camera=cam)
    uv = np.concatenate([cam.pixel_from_ideal(film[photo == j]) for j in range(8)])
    order = np.concatenate([np.flatnonzero(photo == j) for j in range(8)])
    obs = pixel_observations(cam, photo[order], point[order], uv, sigma_px=0.125)
    np.testing.assert_allclose(obs.film_mm, film[order], atol=1e-10)
    result = adjust_bundle(cam, *_perturbed(rot, pos, pts), obs, Control.of([0, 1, 2], pts[:3], 0.0), tol=1e-10)
    assert np.abs(result.points_m - pts).max() < 1e-9
    # sigma 1/8 px is 0.5 um on the film, more or less where distortion stretches the image
    assert np.sqrt(obs.cov_mm2[:, 0, 0]).mean() == pytest.approx(SIGMA_MM, rel=0.05)


def _messages(excinfo) -> str:
    text = str(excinfo.value)
    assert "expected" in text and "found" in text and "fix:" in text
    return text


def test_degenerate_input_is_refused_with_a_clear_error():
    rot, pos, pts = _ring(n_points=10, seed=2)
    photo, point, film = _observe(rot, pos, pts)
    control = Control.of([0, 1, 2], pts[:3], 0.0)
    once = np.ones(len(photo), dtype=bool)
    once[(point == 9) & (photo > 0)] = False  # point 9 on photo 0 only
    obs = film_observations(photo[once], point[once], film[once], sigma_mm=SIGMA_MM)
    with pytest.raises(AdjustmentError) as exc:
        adjust_bundle(CAMERA, rot, pos, pts, obs, control)
    assert "points [9]" in _messages(exc)

    full = film_observations(photo, point, film, sigma_mm=SIGMA_MM)
    with pytest.raises(AdjustmentError) as exc:  # no datum at all
        adjust_bundle(CAMERA, rot, pos, pts, full)
    assert "datum" in _messages(exc)
    with pytest.raises(AdjustmentError) as exc:  # 6 fixed photo elements, no scale
        adjust_bundle(CAMERA, rot, pos, pts, full, fixed_photo_elements=[0])
    assert "datum" in _messages(exc)
    collinear = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [1.0, 0.0, 0.0]])
    pts_line = pts.copy()
    pts_line[:3] = collinear
    photo_l, point_l, film_l = _observe(rot, pos, pts_line)
    with pytest.raises(AdjustmentError) as exc:  # 9 control coordinates, but on a line: rotation about it free
        adjust_bundle(CAMERA, rot, pos, pts_line, film_observations(photo_l, point_l, film_l, sigma_mm=SIGMA_MM),
                      Control.of([0, 1, 2], collinear, 0.0))  # fmt: skip
    assert "singular" in _messages(exc)

    bad = film_observations(np.append(photo, 8), np.append(point, 0), np.vstack([film, [0, 0]]), sigma_mm=SIGMA_MM)
    with pytest.raises(AdjustmentError) as exc:
        adjust_bundle(CAMERA, rot, pos, pts, bad, control)
    assert "0..7" in _messages(exc)
    dup = film_observations(np.append(photo, 0), np.append(point, 0), np.vstack([film, film[:1]]), sigma_mm=SIGMA_MM)
    with pytest.raises(AdjustmentError) as exc:
        adjust_bundle(CAMERA, rot, pos, pts, dup, control)
    assert "duplicate" in _messages(exc)
    with pytest.raises(AdjustmentError) as exc:
        film_observations(photo, point, film[:-1], sigma_mm=SIGMA_MM)
    assert "film_mm" in _messages(exc)
    with pytest.raises(AdjustmentError) as exc:
        adjust_bundle(CAMERA, rot, pos[:-1], pts, full, control)
    assert "position_m" in _messages(exc)
    mask = np.zeros((8, 6), dtype=bool)
    mask[1, 0] = True
    with pytest.raises(AdjustmentError) as exc:
        adjust_bundle(CAMERA, rot, pos, pts, full, control, fixed_photo_elements=mask)
    assert "as a whole" in _messages(exc)


@pytest.mark.parametrize("pad", [1, 64])
def test_padding_of_the_stacked_group_products_leaves_the_results(monkeypatch, pad):
    import pipeline.adjustment.schur as schur

    rot, pos, pts = _ring(n_photos=6, n_points=15, seed=8)
    photo, point, film = _observe(rot, pos, pts, np.random.default_rng(3))
    keep = np.random.default_rng(4).uniform(size=len(photo)) < 0.7  # groups of unequal sizes
    keep |= point < 3
    obs = film_observations(photo[keep], point[keep], film[keep], sigma_mm=SIGMA_MM)
    args = (CAMERA, *_perturbed(rot, pos, pts), obs, Control.of([0, 1, 2], pts[:3], 0.0))
    ref = adjust_bundle(*args)
    monkeypatch.setattr(schur, "_PAD", pad)  # every group its own size, or padded up to 64 items with zero rows
    other = adjust_bundle(*args)
    np.testing.assert_allclose(other.points_m, ref.points_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(other.point_cov_prior_m2, ref.point_cov_prior_m2, rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(other.residual_cofactor_mm2, ref.residual_cofactor_mm2, rtol=1e-9, atol=1e-15)


def test_cofactors_equal_the_dense_inverse_of_the_full_normal_matrix_on_a_small_bundle():
    rot, pos, pts = _ring(n_photos=4, n_points=8, seed=9)
    photo, point, film = _observe(rot, pos, pts, np.random.default_rng(5))
    sigma = np.random.default_rng(6).uniform(0.5, 2.0, (len(photo), 2)) * SIGMA_MM
    obs = film_observations(photo, point, film, sigma_mm=sigma)
    res = adjust_bundle(CAMERA, rot, pos, pts, obs, Control.of([0, 1, 2], pts[:3], 0.0))
    # dense design at the solution: 6 columns per photo (rotation increment, centre), 3 per free point
    _, _, je, jp = project_with_jacobians([CAMERA] * 4, res.cam_from_object, res.position_m, res.points_m, photo, point)
    free = np.arange(3, 8)
    a = np.zeros((2 * len(photo), 24 + 3 * len(free)))
    for m, (j, i) in enumerate(zip(photo, point)):
        a[2 * m : 2 * m + 2, 6 * j : 6 * j + 6] = je[m]
        if i >= 3:
            c = 24 + 3 * (i - 3)
            a[2 * m : 2 * m + 2, c : c + 3] = jp[m]
    p = 1.0 / sigma.ravel() ** 2
    q_xx = np.linalg.inv(a.T @ (p[:, None] * a))
    for i in free:
        c = 24 + 3 * (i - 3)
        np.testing.assert_allclose(res.point_cov_prior_m2[i], q_xx[c : c + 3, c : c + 3], rtol=1e-7)
    q_vv = np.diag(1.0 / p) - a @ q_xx @ a.T
    blocks = np.stack([q_vv[2 * m : 2 * m + 2, 2 * m : 2 * m + 2] for m in range(len(photo))])
    np.testing.assert_allclose(res.residual_cofactor_mm2, blocks, rtol=1e-6, atol=1e-14)
    # the free points' joint covariance (Table 11's degrees of freedom), cross blocks included
    joint = bundle_points_joint_cov_m2(res, free)
    np.testing.assert_allclose(joint, q_xx[24:, 24:], rtol=1e-6, atol=1e-9 * np.abs(q_xx[24:, 24:]).max())


def test_photos_with_different_cameras():
    rot, pos, pts = _ring(n_photos=6, n_points=20, seed=10)
    wide = CameraModel(principal_distance_mm=20.0, pixel_pitch_mm=0.004, width_px=6000, height_px=4000)
    cams = [CAMERA, wide] * 3
    rmat = rotation_matrices(np.radians(rot))
    photo, point = np.repeat(np.arange(6), 20), np.tile(np.arange(20), 6)
    film = project_with_jacobians(cams, rmat, pos, pts, photo, point, jacobians=False)[0]
    np.testing.assert_allclose(film[photo == 1], wide.film_from_camera((pts - pos[1]) @ rmat[1].T)[0], rtol=1e-14)
    obs = film_observations(photo, point, film, sigma_mm=SIGMA_MM)
    result = adjust_bundle(cams, *_perturbed(rot, pos, pts), obs, Control.of([0, 1, 2], pts[:3], 0.0), tol=1e-10)
    assert np.abs(result.points_m - pts).max() < 1e-9
    with pytest.raises(AdjustmentError) as exc:
        adjust_bundle(cams[:5], rot, pos, pts, obs, Control.of([0, 1, 2], pts[:3], 0.0))
    assert "CameraModel" in _messages(exc)
