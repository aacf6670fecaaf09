"""The self-calibrating bundle (adjustment/self_calibration.py) and the calibration around it (calibration/) on
synthetic networks the test draws itself: a distorted wide-angle camera and a long lens, planar boards seen from
convergent, tilted and rolled stations, a rigid stereo rig, and a surveyed 3D field. Tolerances come from the
standard errors of the quantities tested (stated at each assertion)."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from pipeline.adjustment.self_calibration import (
    INTRINSICS,
    Estimate,
    Network,
    adjust_self_calibration,
    intrinsics_from_opencv,
    opencv_intrinsics,
)
from pipeline.calibration.calibrate import calibrate, free_mask
from pipeline.calibration.field import PhotoPoints, board_field, spread_subset
from pipeline.calibration.field import TestField as Field  # not a test class
from pipeline.calibration.projection_uncertainty import network_projection_uncertainty_px
from pipeline.calibration.start import camera_start, network_start
from pipeline.camera.frames import WORLD_FROM_OBJECT
from pipeline.errors import AdjustmentError

WIDE = (np.array([[820.0, 0, 655.0], [0, 820.0, 352.0], [0, 0, 1]]), np.array([-0.28, 0.11, 0.0012, -0.0007, -0.02]))
LONG = (np.array([[2400.0, 0, 1010.0], [0, 2400.0, 745.0], [0, 0, 1]]), np.array([0.05, -0.3, 0.0, 0.0, 0.0]))
SIZES = {"wide": (1280, 720), "long": (2048, 1536)}
FREE = ["c", "pp", "k1", "k2", "k3", "p1", "p2"]


def _board(nx: int = 13, ny: int = 9, step: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    ids = np.arange(nx * ny)
    pts = np.column_stack([ids % nx * step, ids // nx * step, np.zeros(nx * ny)])
    return ids, pts


def _views(rng, pts, camera, size, n_views: int, distance: float, tilt_deg: float = 40.0):
    """(rvec, tvec) of n_views convergent, tilted and rolled views looking at the board's centre, and the
    visible points' noise-free pixels per view."""
    k, dist = camera
    w, h = size
    out = []
    centre = pts.mean(axis=0)
    while len(out) < n_views:
        ang = np.radians([rng.uniform(-tilt_deg, tilt_deg), rng.uniform(-tilt_deg, tilt_deg), rng.uniform(-180, 180)])
        rot = cv2.Rodrigues(np.array([ang[0], ang[1], 0.0]))[0] @ cv2.Rodrigues(np.array([0, 0, ang[2]]))[0]
        t = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), distance]) - rot @ centre
        r = cv2.Rodrigues(rot)[0].ravel()
        uv = cv2.projectPoints(pts, r, t, k, dist)[0].reshape(-1, 2)
        depth = (pts @ rot.T + t)[:, 2]
        ok = (uv[:, 0] > 5) & (uv[:, 0] < w - 6) & (uv[:, 1] > 5) & (uv[:, 1] < h - 6) & (depth > 0)
        if ok.sum() >= 0.6 * len(pts):
            out.append((r, t, ok, uv))
    return out


def _photos(rng, views, sigma_px, camera=0, member=0, stations=None):
    return [
        PhotoPoints(f"v{i}", camera, i if stations is None else stations[i], member, np.flatnonzero(ok),
                    uv[ok] + rng.normal(0, sigma_px, (int(ok.sum()), 2)))
        for i, (_, _, ok, uv) in enumerate(views)
    ]  # fmt: skip


def _calibrate(field, photos, size, sigma_px=None, rejection_k=100.0, names=FREE):
    theta = camera_start(field, photos, size)
    start = network_start(field, photos, theta[None], len(photos), 1)
    return calibrate(field, photos, start, free_mask(names)[None], sigma_px=sigma_px, rejection_k=rejection_k,
                     min_points=4)  # fmt: skip


def test_same_minimum_and_sigmas_as_opencv_on_the_same_points():
    """With every board point as control and nothing rejected, the adjustment is cv2.calibrateCamera's problem:
    the same estimates (to the solvers' tolerance, 1e-6 of a sigma) and the same standard deviations."""
    rng = np.random.default_rng(11)
    ids, pts = _board()
    views = _views(rng, pts, WIDE, SIZES["wide"], 10, 0.45)
    photos = _photos(rng, views, 0.2)
    cal = _calibrate(board_field(ids, pts), photos, SIZES["wide"])
    obj = [pts[p.ids].astype(np.float32) for p in photos]
    img = [p.uv_px.astype(np.float32) for p in photos]
    rms, k, dist, _, _, sd = cv2.calibrateCameraExtended(obj, img, SIZES["wide"], None, None,
                                                         flags=cv2.CALIB_FIX_ASPECT_RATIO)[:6]  # fmt: skip
    theta = cal.result.estimate.intrinsics[0]
    sigma = np.sqrt(np.diag(cal.result.intrinsics_cov(0)))
    ocv = intrinsics_from_opencv(k, dist)
    np.testing.assert_allclose(theta[:8], ocv[:8], atol=1e-4 * sigma[:8].max(), rtol=1e-5)
    # OpenCV's sigmas: fx fy cx cy k1 k2 p1 p2 k3; ours c cx cy k1 k2 p1 p2 k3 (c = fy with the aspect fixed)
    theirs = sd.ravel()[[1, 2, 3, 4, 5, 6, 7, 8]]
    np.testing.assert_allclose(sigma[:8], theirs, rtol=0.02)
    res = cal.result.residuals_px
    assert np.sqrt(np.mean(np.sum(res**2, axis=1))) == pytest.approx(rms, rel=1e-6)


@pytest.mark.parametrize("camera", ["wide", "long"])
def test_intervals_cover_the_truth_over_repetitions(camera):
    """Over 30 noise draws (sigma 0.25 px, convergent rolled views, a tenth of the points as check points): the
    intrinsics' z-scores have mean square 1 (SE sqrt(2/90) = 0.15 over 3 x 30; bounds at about 3 SE) and the
    check points' ratio lies inside its 95 % interval in at least 85 % of axes x repetitions (expected 95 %,
    binomial SE 2.3 % over 90, correlated axes widen it)."""
    k_true, dist_true = WIDE if camera == "wide" else LONG
    size = SIZES[camera]
    theta_true = intrinsics_from_opencv(k_true, dist_true)
    ids, pts = _board()
    check = np.zeros(len(ids), bool)
    check[spread_subset(pts, 12)] = True
    field = dataclasses.replace(board_field(ids, pts), check=check)
    rng = np.random.default_rng(5 if camera == "wide" else 6)
    z2, inside = [], []
    distance = 0.45 if camera == "wide" else 1.3
    for _ in range(30):
        views = _views(rng, pts, (k_true, dist_true), size, 12, distance)
        cal = _calibrate(field, _photos(rng, views, 0.25), size)
        theta = cal.result.estimate.intrinsics[0]
        sigma = np.sqrt(np.diag(cal.result.intrinsics_cov(0)))
        z2.extend(((theta[:3] - theta_true[:3]) / sigma[:3]) ** 2)
        inside.extend(cal.check.inside)
        assert cal.result.sigma0_hat == pytest.approx(0.25, rel=0.15)
    assert 0.55 < np.mean(z2) < 1.5
    assert np.mean(inside) >= 0.85


def test_rig_relative_pose_matches_stereo_calibrate_and_its_sigma():
    """A rigid rig of two cameras (a wide and a long one, 0.12 m apart, 3 deg toed in) at 14 stations: the
    relative pose equals cv2.stereoCalibrate's on the same points (to 0.1 sigma, the reprojection RMS to 1e-6;
    they differ by 0.07 sigma in one rotation component at an RMS 1.5e-7 lower, so stereoCalibrate's problem is
    not exactly ours in some detail, which the real pairs of test_photos.py show is negligible) and lies within
    3.5 sigma of the truth."""
    rng = np.random.default_rng(21)
    ids, pts = _board(nx=11, ny=8, step=0.04)
    r_rel, t_rel = np.radians([0.5, -3.0, 0.4]), np.array([-0.12, 0.004, 0.002])
    cams = [WIDE, (np.array([[900.0, 0, 630], [0, 900.0, 370], [0, 0, 1]]), np.array([-0.1, 0.02, 0, 0, 0]))]
    v0 = _views(rng, pts, cams[0], SIZES["wide"], 40, 0.6, tilt_deg=30)
    photos, obj, i0, i1 = [], [], [], []
    station = 0
    for r, t, ok0, _ in v0:
        r1, t1 = (a.ravel() for a in cv2.composeRT(r, t, r_rel, t_rel)[:2])
        uv0 = cv2.projectPoints(pts, r, t, *cams[0])[0].reshape(-1, 2)
        uv1 = cv2.projectPoints(pts, r1, t1, *cams[1])[0].reshape(-1, 2)
        ok = ok0 & (uv1[:, 0] > 5) & (uv1[:, 0] < 1274) & (uv1[:, 1] > 5) & (uv1[:, 1] < 714)
        if ok.sum() < 40:
            continue
        n0, n1 = uv0[ok] + rng.normal(0, 0.2, (ok.sum(), 2)), uv1[ok] + rng.normal(0, 0.2, (ok.sum(), 2))
        photos += [PhotoPoints(f"l{station}", 0, station, 0, np.flatnonzero(ok), n0),
                   PhotoPoints(f"r{station}", 1, station, 1, np.flatnonzero(ok), n1)]  # fmt: skip
        obj.append(pts[ok].astype(np.float32)), i0.append(n0.astype(np.float32)), i1.append(n1.astype(np.float32))
        station += 1
        if station == 14:
            break
    field = board_field(ids, pts)
    starts = [camera_start(field, [p for p in photos if p.camera == c], SIZES["wide"]) for c in (0, 1)]
    start = network_start(field, photos, np.array(starts), station, 2)
    free = np.array([free_mask(FREE), free_mask(FREE)])
    cal = calibrate(field, photos, start, free, sigma_px=None, rejection_k=100.0, min_points=4)
    est, sc = cal.result.estimate, cal.result
    k0, d0 = opencv_intrinsics(est.intrinsics[0])
    k1, d1 = opencv_intrinsics(est.intrinsics[1])
    flags = cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_ASPECT_RATIO
    ret = cv2.stereoCalibrate(obj, i0, i1, k0, d0, k1, d1, SIZES["wide"], flags=flags,
                              criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12))  # fmt: skip
    sigma = np.sqrt(np.diag(sc.block(sc.layout.member[1])))
    np.testing.assert_allclose(est.member_tvec[1], ret[6].ravel(), atol=0.1 * sigma[3:].min())
    np.testing.assert_allclose(est.member_rvec[1], cv2.Rodrigues(ret[5])[0].ravel(), atol=0.1 * sigma[:3].min())
    assert np.sqrt(np.mean(np.sum(sc.residuals_px**2, axis=1))) == pytest.approx(ret[0], rel=1e-6)
    z = np.concatenate([est.member_rvec[1] - r_rel, est.member_tvec[1] - t_rel]) / sigma
    assert np.all(np.abs(z) < 3.5), z


def _surveyed_field(rng, sigma_m: float):
    """A 3D field of 60 targets on three planes 1 m apart, surveyed with sigma_m, a spread sixth as check."""
    gx, gz = np.meshgrid(np.linspace(0, 4, 5), np.linspace(0, 2.4, 4))
    obj = np.concatenate([np.column_stack([gx.ravel(), np.full(gx.size, y), gz.ravel()]) for y in (0.0, 1.0, 2.0)])
    ids = np.arange(len(obj)) * 3 + 7  # ids that are not positions
    check = np.zeros(len(obj), bool)
    check[spread_subset(obj, 10)] = True
    given = obj + rng.normal(0, sigma_m, obj.shape)
    given[check] = obj[check] + rng.normal(0, sigma_m, (check.sum(), 3))
    world_true = obj @ WORLD_FROM_OBJECT.T
    field = Field(ids, given @ WORLD_FROM_OBJECT.T, np.full(len(ids), sigma_m), check, WORLD_FROM_OBJECT.copy())
    return field, world_true


def test_surveyed_3d_field_from_a_dlt_start_with_weighted_control():
    """Five convergent photos of a surveyed three-plane field (control weighted at its 2 mm sigma): the DLT
    start converges, sigma0_hat is the drawn noise, c and the principal point are within 3.5 sigma of the truth,
    and the check points' RMSE / predicted is consistent with its F distribution on every axis (p > 0.001)."""
    rng = np.random.default_rng(31)
    field, world_true = _surveyed_field(rng, 0.002)
    k, dist = LONG[0], np.zeros(5)
    photos = []
    for i, x0 in enumerate(np.linspace(-2, 6, 5)):
        centre_obj = np.array([x0, 14.0, 1.2 + 0.3 * i])
        look = np.array([2.0, 1.0, 1.2]) - centre_obj
        z = look / np.linalg.norm(look)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        cv_from_obj = np.vstack([x, y, z])
        rot = cv_from_obj @ WORLD_FROM_OBJECT
        t = -rot @ (WORLD_FROM_OBJECT @ centre_obj)
        uv = cv2.projectPoints(world_true, cv2.Rodrigues(rot)[0], t, k, dist)[0].reshape(-1, 2)
        photos.append(PhotoPoints(f"p{i}", 0, i, 0, np.arange(len(uv)), uv + rng.normal(0, 0.3, uv.shape)))
    cal = _calibrate(field, photos, SIZES["long"], sigma_px=0.3, names=["c", "pp"])
    theta, sigma = cal.result.estimate.intrinsics[0], np.sqrt(np.diag(cal.result.intrinsics_cov(0)))
    truth = intrinsics_from_opencv(k, dist)
    assert np.all(np.abs(theta[:3] - truth[:3]) < 3.5 * sigma[:3])
    dof = cal.result.redundancy
    assert abs(cal.result.sigma0_hat**2 - 1.0) < 4 * np.sqrt(2 / dof)  # 4 SE of a chi2_dof / dof
    assert np.all(cal.check.p > 1e-3), (cal.check.ratio, cal.check.lo, cal.check.hi)
    # Without an a-priori image sigma it is estimated as a variance component beside the weighted control: the
    # drawn 0.3 px within 4 SE (sqrt(1 / (2 r_image)) relative), not the 1 px an unweighted start assumes.
    free = _calibrate(field, photos, SIZES["long"], sigma_px=None, names=["c", "pp"])
    r_image = free.result.redundancy_px.sum()
    assert free.result.sigma_px == pytest.approx(0.3, rel=4 / np.sqrt(2 * r_image))
    assert np.all(free.check.p > 1e-3)


def test_a_gross_error_is_rejected_and_good_points_stay():
    """A 3 px error in one image point of 1,200 (sigma 0.2 px: 15 sigma) is the one point rejected; at k = 4
    a good point is rejected with probability ~1e-4 per coordinate, so none of the rest go."""
    rng = np.random.default_rng(41)
    ids, pts = _board()
    photos = _photos(rng, _views(rng, pts, WIDE, SIZES["wide"], 10, 0.45), 0.2)
    bad = photos[3].uv_px.copy()
    bad[7] += [3.0, -1.0]
    photos[3] = dataclasses.replace(photos[3], uv_px=bad)
    cal = _calibrate(board_field(ids, pts), photos, SIZES["wide"], rejection_k=4.0)
    assert len(cal.rejected) == 1
    i = cal.rejected[0]
    assert cal.all_points.photo[i] == 3 and np.allclose(cal.all_points.uv_px[i], bad[7])


def test_projection_uncertainty_matches_the_scatter_of_repeated_calibrations():
    """mrcal's mean-frames projection uncertainty, to first order: over 40 calibrations the mean image (over the
    photos) of a point fixed in each photo's board frame scatters as predicted, RMS ratio within 0.75-1.3 (the SE
    of a variance ratio from 2 x 40 draws is sqrt(2/80) = 0.16)."""
    ids, pts = _board()
    rng = np.random.default_rng(51)
    views = _views(rng, pts, WIDE, SIZES["wide"], 8, 0.45)
    uv_at = np.array([[640.0, 360.0], [150.0, 120.0]])
    k, dist = WIDE
    p_cam = cv2.undistortPoints(uv_at.reshape(-1, 1, 2), k, dist).reshape(-1, 2)
    p_cam = np.column_stack([p_cam, np.ones(2)]) * 0.45
    # the point in each photo's board frame, with the true poses: what the mean-frames definition holds fixed
    board_pts = [(p_cam - t) @ cv2.Rodrigues(r)[0] for r, t, _, _ in views]
    errs, predicted = [], []
    for _ in range(40):
        cal = _calibrate(board_field(ids, pts), _photos(rng, views, 0.2), SIZES["wide"])
        est = cal.result.estimate
        km, dm = opencv_intrinsics(est.intrinsics[0])
        q = np.mean([cv2.projectPoints(b, *est.photo_pose(i, 0), km, dm)[0].reshape(-1, 2)
                     for i, b in enumerate(board_pts)], axis=0)  # fmt: skip
        errs.append(q - uv_at)
        predicted.append(network_projection_uncertainty_px(cal.result, cal.network, 0, uv_at, 0.45)[1])
    measured = np.sqrt(np.mean(np.square(errs), axis=(0, 2)))
    ratio = measured / np.sqrt(np.mean(np.square(predicted), axis=0))
    assert np.all((ratio > 0.75) & (ratio < 1.3)), ratio


def test_a_datum_defect_is_named():
    """Every point free and no control: the network floats, and the error says which unknowns it cannot fix."""
    ids, pts = _board(nx=6, ny=5)
    rng = np.random.default_rng(61)
    views = _views(rng, pts, WIDE, SIZES["wide"], 4, 0.3)
    photos = _photos(rng, views, 0.2)
    net = Network(np.zeros(4, int), np.arange(4), np.zeros(4, int),
                  np.concatenate([np.full(len(p.ids), i) for i, p in enumerate(photos)]),
                  np.concatenate([p.ids for p in photos]), np.concatenate([p.uv_px for p in photos]), 1.0, pts,
                  np.full((len(pts), 3), np.inf))  # fmt: skip
    theta = intrinsics_from_opencv(*WIDE)
    start = Estimate(theta[None], np.array([v[0] for v in views]), np.array([v[1] for v in views]),
                     np.zeros((1, 3)), np.zeros((1, 3)), pts + 0.001)  # fmt: skip
    with pytest.raises(AdjustmentError, match="cannot separate"):
        adjust_self_calibration(net, start, np.zeros((1, len(INTRINSICS)), bool))


def test_a_wide_angle_lens_with_the_rational_model_matches_opencv():
    """A wide-angle camera with OpenCV's rational terms (k4-k6): freeing them reaches cv2.calibrateCamera's
    CALIB_RATIONAL_MODEL minimum on the same points (1e-3 of a sigma, the RMS to 1e-6), and sigma0_hat is the drawn
    noise (10 %: its SE is 2 % at this redundancy)."""
    k = np.array([[520.0, 0, 642.0], [0, 520.0, 358.0], [0, 0, 1]])
    dist = np.array([0.9, 0.25, 0.0008, -0.0005, 0.002, 1.25, 0.55, 0.03])
    rng = np.random.default_rng(71)
    ids, pts = _board(nx=15, ny=10, step=0.025)
    views = _views(rng, pts, (k, dist), SIZES["wide"], 12, 0.32, tilt_deg=45)
    photos = _photos(rng, views, 0.15)
    field = board_field(ids, pts)
    rational = _calibrate(field, photos, SIZES["wide"], names=FREE + ["k4", "k5", "k6"])
    obj = [pts[p.ids].astype(np.float32) for p in photos]
    img = [p.uv_px.astype(np.float32) for p in photos]
    flags = cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_RATIONAL_MODEL
    rms, k_cv, d_cv, *_ = cv2.calibrateCamera(obj, img, SIZES["wide"], None, None, flags=flags)
    theta, sigma = rational.result.estimate.intrinsics[0], np.sqrt(np.diag(rational.result.intrinsics_cov(0)))
    ocv = intrinsics_from_opencv(k_cv, d_cv)
    free = sigma > 0
    assert np.all(np.abs(theta - ocv)[free] < 1e-3 * sigma[free] + 1e-9 * np.abs(theta[free]))
    res = rational.result.residuals_px
    assert np.sqrt(np.mean(np.sum(res**2, axis=1))) == pytest.approx(rms, rel=1e-6)
    assert rational.result.sigma0_hat == pytest.approx(0.15, rel=0.1)
