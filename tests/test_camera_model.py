"""pipeline.camera: frame conventions, distortion inverse, Jacobians and agreement with OpenCV."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from pipeline.camera.frames import (
    WORLD_FROM_OBJECT,
    cam_from_object,
    opencv_pose,
    pose_from_opencv,
    rotation_deg_from,
)
from pipeline.camera.model import CameraError, CameraModel, distort_film_mm, undistort_film_mm

# A 36 x 24 mm, 6 um sensor with distortion moving the corners by 20-40 px.
BASE = dict(principal_distance_mm=35.0, pixel_pitch_mm=0.006, width_px=6000, height_px=4000)
DIST = dict(k1=-3.0e-5, k2=2.0e-8, k3=-1.0e-11, p1=1.0e-5, p2=-2.0e-5)
CAMERA = CameraModel(**BASE, principal_point_mm=(0.3, -0.2), **DIST, name="test")
CAMERA_B1 = CameraModel(**BASE, principal_point_mm=(0.3, -0.2), **DIST, b1=2.0e-4, name="test-b1")

# Up to several hundred px at the corners of a 36 x 24 mm format at 6 um, and beyond 100 px in every case.
STRONG = [
    SimpleNamespace(k1=2e-4, k2=-1e-7, k3=0.0, p1=2e-5, p2=-3e-5, b1=1e-3, b2=-5e-4),
    SimpleNamespace(k1=-2e-4, k2=1e-7, k3=1e-10, p1=-2e-5, p2=3e-5, b1=-1e-3, b2=5e-4),
    SimpleNamespace(k1=6e-5, k2=1e-8, k3=0.0, p1=5e-5, p2=5e-5, b1=2e-4, b2=1e-4),
]
CV_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)


def _legacy_distort_film_mm(x, z, dist):
    r2 = x * x + z * z
    radial = 1.0 + r2 * (dist.k1 + r2 * (dist.k2 + r2 * dist.k3))
    xd = x * radial + 2.0 * dist.p1 * x * z + dist.p2 * (r2 + 2.0 * x * x)
    zd = z * radial + dist.p1 * (r2 + 2.0 * z * z) + 2.0 * dist.p2 * x * z
    return xd, zd


def _format_grid_mm(w_mm=36.0, h_mm=24.0, n=41) -> np.ndarray:
    """(n * n, 2) film points covering the format, corners included, centred on the format centre."""
    x, z = np.meshgrid(np.linspace(-w_mm / 2, w_mm / 2, n), np.linspace(-h_mm / 2, h_mm / 2, n))
    return np.column_stack([x.ravel(), z.ravel()])


def _pixel_grid(model: CameraModel, n=31) -> np.ndarray:
    """(n * n, 2) pixel centres covering the image, corners included."""
    u, v = np.meshgrid(np.linspace(0, model.width_px - 1, n), np.linspace(0, model.height_px - 1, n))
    return np.column_stack([u.ravel(), v.ravel()])


def _cv_undistort(uv_px, K, dist, P=None) -> np.ndarray:
    pts = np.ascontiguousarray(uv_px, dtype=np.float64).reshape(-1, 1, 2)
    if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4.x
        out = cv2.undistortPointsIter(pts, K, dist, None, P, CV_CRITERIA)
    else:  # OpenCV 5 folded the criteria into undistortPoints
        out = cv2.undistortPoints(pts, K, dist, R=None, P=P, criteria=CV_CRITERIA)
    return out.reshape(-1, 2)


def _scene(model: CameraModel, rotation_deg=(7.0, -18.0, 11.0), position_m=(3.0, 12.0, 1.5)):
    """Object points imaged over the whole format at several depths: (points_m (N, 3), R (3, 3), C (3,), uv (N, 2))."""
    r, c = cam_from_object(rotation_deg), np.asarray(position_m)
    uv = _pixel_grid(model, 21)
    rays_mm = model.camera_from_film(model.ideal_from_pixel(uv))
    pts = []
    for depth_m in (1.5, 4.0, 10.0, 40.0):
        cam_m = rays_mm * depth_m / model.principal_distance_mm
        pts.append(c + cam_m @ r)  # object = C + R^T cam
    return np.concatenate(pts), r, c, np.tile(uv, (4, 1))


def _central_diff(f, x: np.ndarray, h: float) -> np.ndarray:
    """(N, m, k) Jacobian of a row-wise map f: (N, k) -> (N, m) by central differences."""
    cols = []
    for j in range(x.shape[1]):
        step = np.zeros(x.shape[1])
        step[j] = h
        cols.append((f(x + step) - f(x - step)) / (2 * h))
    return np.stack(cols, -1)


# ---- frames -------------------------------------------------------------------------------------------------------


def test_normal_case_is_identity_and_axis_signs():
    assert np.array_equal(cam_from_object((0, 0, 0)), np.eye(3))
    # The optical axis in object axes is -(row 1): positive omega looks down, positive phi turns towards +X.
    s10, c10 = np.sin(np.radians(10)), np.cos(np.radians(10))
    np.testing.assert_allclose(-cam_from_object((10.0, 0, 0))[1], [0, -c10, -s10], atol=1e-15)
    np.testing.assert_allclose(-cam_from_object((0, 10.0, 0))[1], [s10, -c10, 0], atol=1e-15)
    # Positive kappa turns film x (row 0) from +X towards -Z.
    np.testing.assert_allclose(cam_from_object((0, 0, 10.0))[0], [c10, 0, -s10], atol=1e-15)


def test_rotation_round_trip_random():
    rng = np.random.default_rng(1)
    for angles in rng.uniform(-80, 80, size=(500, 3)):
        r = cam_from_object(angles)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-14) and np.linalg.det(r) == pytest.approx(1.0)
        np.testing.assert_allclose(rotation_deg_from(r), angles, atol=1e-10)


def test_rotation_gimbal_lock_still_reproduces_matrix():
    r = cam_from_object((30.0, 90.0, 20.0))
    np.testing.assert_allclose(cam_from_object(rotation_deg_from(r)), r, atol=1e-12)


def test_rotation_deg_from_rejects_non_rotation():
    with pytest.raises(CameraError, match=r"expected an orthonormal matrix with determinant \+1.*fix"):
        rotation_deg_from(np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(CameraError, match=r"expected a \(3, 3\) rotation matrix, found shape \(2, 2\)"):
        rotation_deg_from(np.eye(2))


def test_opencv_pose_reproduces_projection_and_round_trips():
    pts, r, c, _ = _scene(CAMERA)
    rvec, tvec = opencv_pose(r, c)
    K, dist = CAMERA.to_opencv()
    uv_cv, _ = cv2.projectPoints(pts @ WORLD_FROM_OBJECT.T, rvec, tvec, K, dist)
    uv, depth = CAMERA.project(pts, r, c)
    assert np.all(depth > 0)
    assert np.max(np.abs(uv_cv.reshape(-1, 2) - uv)) < 1e-6
    r2, c2 = pose_from_opencv(rvec, tvec)
    np.testing.assert_allclose(r2, r, atol=1e-14)
    np.testing.assert_allclose(c2, c, atol=1e-12)


# ---- pixel grid ---------------------------------------------------------------------------------------------------


def test_pixel_centre_convention():
    m = CameraModel(principal_distance_mm=10.0, pixel_pitch_mm=0.01, width_px=5, height_px=3)
    assert (m.cx_px, m.cy_px) == (2.0, 1.0)
    np.testing.assert_array_equal(m.pixel_from_film([[0.0, 0.0], [0.01, 0.01]]), [[2.0, 1.0], [3.0, 0.0]])
    shifted = CameraModel(10.0, 0.01, 5, 3, principal_point_mm=(0.01, 0.01))
    assert (shifted.cx_px, shifted.cy_px) == pytest.approx((3.0, 0.0))


def test_derived_quantities():
    assert CAMERA.c_px == pytest.approx(35.0 / 0.006)
    assert CAMERA.format_mm == pytest.approx((36.0, 24.0))
    assert CAMERA.has_distortion and not CameraModel(**BASE).has_distortion
    assert CameraModel(**BASE, b2=1e-5).has_distortion
    cy_px = 1999.5 + 0.2 / 0.006  # ppz = -0.2 mm is below the centre, i.e. larger v
    np.testing.assert_allclose(CAMERA.k_matrix, [[CAMERA.c_px, 0, 3049.5], [0, CAMERA.c_px, cy_px], [0, 0, 1]])


def test_film_camera_round_trip():
    film = _format_grid_mm(n=5)
    rays = CAMERA.camera_from_film(film)
    back, depth = CAMERA.film_from_camera(rays * 0.37)
    np.testing.assert_allclose(back, film, atol=1e-13)
    np.testing.assert_allclose(depth, 0.37 * 35.0)


# ---- distortion ---------------------------------------------------------------------------------------------------


def test_generic_distortion_matches_legacy_arithmetic_exactly():
    grid = _format_grid_mm()
    legacy = SimpleNamespace(**DIST)  # the config's Distortion: no b1, b2
    for ours, theirs in zip(distort_film_mm(grid[:, 0], grid[:, 1], legacy), _legacy_distort_film_mm(*grid.T, legacy)):
        assert np.array_equal(ours, theirs)
    assert np.array_equal(CAMERA.distort(grid), np.column_stack(_legacy_distort_film_mm(*grid.T, CAMERA)))


def test_generic_core_runs_on_plain_floats():
    coeffs = STRONG[0]
    xd, zd = distort_film_mm(17.0, -11.0, coeffs)
    assert isinstance(xd, float) and isinstance(zd, float)
    x, z = undistort_film_mm(xd, zd, coeffs)
    assert (x, z) == pytest.approx((17.0, -11.0), abs=1e-12)


def test_generic_core_runs_on_drjit_arrays():
    llvm = pytest.importorskip("drjit.llvm")
    grid = _format_grid_mm(n=7)
    try:
        x, z = llvm.Float64(grid[:, 0]), llvm.Float64(grid[:, 1])
    except RuntimeError as exc:  # the LLVM backend needs libLLVM at run time
        pytest.skip(f"Dr.Jit LLVM backend unavailable: {exc}")
    xd, zd = distort_film_mm(x, z, STRONG[0])
    assert isinstance(xd, llvm.Float64)
    assert np.array_equal(np.array(xd), distort_film_mm(grid[:, 0], grid[:, 1], STRONG[0])[0])
    xu, zu = undistort_film_mm(xd, zd, STRONG[0])
    assert np.max(np.abs(np.column_stack([np.array(xu), np.array(zu)]) - grid)) < 1e-12


@pytest.mark.parametrize("coeffs", STRONG)
def test_newton_inverse_converges_over_whole_format(coeffs):
    grid = _format_grid_mm()
    xd, zd = distort_film_mm(grid[:, 0], grid[:, 1], coeffs)
    corner_px = np.hypot(xd - grid[:, 0], zd - grid[:, 1]).max() / 0.006
    assert corner_px > 100
    x, z = undistort_film_mm(xd, zd, coeffs)
    assert np.max(np.abs(np.column_stack([x, z]) - grid)) < 1e-12
    # The other direction: treat the grid as observed (distorted) points.
    x, z = undistort_film_mm(grid[:, 0], grid[:, 1], coeffs)
    assert np.max(np.abs(np.column_stack(distort_film_mm(x, z, coeffs)) - grid)) < 1e-12


def test_pixel_round_trip_is_identity():
    for model in (CAMERA, CAMERA_B1, CameraModel(**BASE, **STRONG[1].__dict__)):
        uv = _pixel_grid(model)
        assert np.max(np.abs(model.pixel_from_ideal(model.ideal_from_pixel(uv)) - uv)) < 1e-9
        assert np.max(np.abs(model.pixel_from_ideal_pixel(model.ideal_pixel_from_pixel(uv)) - uv)) < 1e-9


def test_project_inverts_rays():
    pts, r, c, uv = _scene(CAMERA_B1)
    got, depth = CAMERA_B1.project(pts, r, c)
    assert np.max(np.abs(got - uv)) < 1e-9
    np.testing.assert_allclose(depth, np.repeat([1.5, 4.0, 10.0, 40.0], len(uv) // 4))


# ---- Jacobians ----------------------------------------------------------------------------------------------------


def test_distortion_jacobian_against_finite_differences():
    model = CameraModel(**BASE, **STRONG[0].__dict__)
    film = _format_grid_mm(n=9)
    numeric = _central_diff(model.distort, film, 1e-5)
    np.testing.assert_allclose(model.distortion_jacobian(film), numeric, rtol=1e-6, atol=1e-9)


def test_ideal_pixel_jacobian_against_finite_differences():
    for model in (CAMERA_B1, CameraModel(**BASE, **STRONG[1].__dict__)):
        uv = _pixel_grid(model, 9)
        numeric = _central_diff(model.ideal_pixel_from_pixel, uv, 1e-2)
        np.testing.assert_allclose(model.ideal_pixel_jacobian(uv), numeric, rtol=1e-6, atol=1e-8)


def test_film_jacobian_against_finite_differences():
    pts, r, c, _ = _scene(CAMERA)

    def film(p):
        return CAMERA.film_from_camera((p - c) @ r.T)[0]

    numeric = _central_diff(film, pts, 1e-5)
    np.testing.assert_allclose(CAMERA.film_jacobian_mm_per_m(pts, r, c), numeric, rtol=1e-6, atol=1e-8)


# ---- OpenCV interop -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("model", [CAMERA, CAMERA_B1], ids=["no-affinity", "b1"])
def test_project_matches_opencv(model):
    corners = model.pixel_from_ideal(_format_grid_mm(*model.format_mm, n=2)) - model.pixel_from_film(
        _format_grid_mm(*model.format_mm, n=2)
    )
    assert np.hypot(*corners.T).min() >= 20
    rng = np.random.default_rng(7)
    pts, r, c, _ = _scene(model, rotation_deg=rng.uniform(-30, 30, 3), position_m=rng.uniform(-5, 5, 3))
    K, dist = model.to_opencv()
    rvec, tvec = opencv_pose(r, c)
    uv_cv, _ = cv2.projectPoints(pts @ WORLD_FROM_OBJECT.T, rvec, tvec, K, dist)
    uv, _ = model.project(pts, r, c)
    assert np.max(np.abs(uv_cv.reshape(-1, 2) - uv)) < 1e-6


@pytest.mark.parametrize("model", [CAMERA, CAMERA_B1], ids=["no-affinity", "b1"])
def test_undistort_matches_opencv(model):
    K, dist = model.to_opencv()
    uv = _pixel_grid(model, 41)
    # Normalised output: film x = c x_n, film z = -c y_n.
    xn = _cv_undistort(uv, K, dist)
    ideal = model.ideal_from_pixel(uv)
    expected = np.column_stack([xn[:, 0], -xn[:, 1]]) * model.principal_distance_mm
    assert np.max(np.abs(ideal - expected)) / model.pixel_pitch_mm < 1e-6
    # Pixel output: our ideal pixel is the pinhole image, i.e. OpenCV's with P = the pinhole k_matrix. With b1 != 0
    # P = K would stretch u by (1 + b1) about cx, since OpenCV's K carries the affinity.
    ideal_px = model.ideal_pixel_from_pixel(uv)
    assert np.max(np.abs(_cv_undistort(uv, K, dist, model.k_matrix) - ideal_px)) < 1e-6
    with_k = _cv_undistort(uv, K, dist, K)
    stretched = np.column_stack([model.cx_px + (1 + model.b1) * (ideal_px[:, 0] - model.cx_px), ideal_px[:, 1]])
    assert np.max(np.abs(with_k - stretched)) < 1e-6


@pytest.mark.parametrize("model", [CAMERA, CAMERA_B1], ids=["no-affinity", "b1"])
def test_opencv_round_trip(model):
    K, dist = model.to_opencv()
    back = CameraModel.from_opencv(K, dist, model.width_px, model.height_px, model.pixel_pitch_mm, name=model.name)
    for attr in ("principal_distance_mm", "k1", "k2", "k3", "p1", "p2", "b1"):
        assert getattr(back, attr) == pytest.approx(getattr(model, attr), rel=1e-12, abs=1e-15), attr
    assert back.principal_point_mm == pytest.approx(model.principal_point_mm, abs=1e-12)
    assert (back.width_px, back.height_px, back.pixel_pitch_mm, back.b2) == (6000, 4000, 0.006, 0.0)
    assert back.name == model.name
    for n in (4, 8, 12, 14):
        d = np.zeros(n)
        d[: min(n, 5)] = dist[: min(n, 5)]
        assert CameraModel.from_opencv(K, d, 6000, 4000, 0.006).k2 == pytest.approx(model.k2, rel=1e-12)


def test_to_opencv_rejects_b2():
    with pytest.raises(CameraError, match=r"expected b2 = 0 for OpenCV, found b2 = 0.0001.*skew.*ignore.*fix"):
        CameraModel(**BASE, b2=1e-4).to_opencv()


def test_from_opencv_rejects_unrepresented_terms():
    K, dist = CAMERA.to_opencv()
    extra = np.concatenate([dist, [0.0, 0.01, 0.0]])
    with pytest.raises(CameraError, match=r"expected only k1 k2 p1 p2 k3 nonzero.*rational.*fix"):
        CameraModel.from_opencv(K, extra, 6000, 4000, 0.006)
    skewed = K.copy()
    skewed[0, 1] = 1.0
    with pytest.raises(CameraError, match=r"expected zero skew K\[0, 1\], found 1.0; fix"):
        CameraModel.from_opencv(skewed, dist, 6000, 4000, 0.006)
    with pytest.raises(CameraError, match=r"expected 4, 5, 8, 12 or 14 distortion coefficients, found 3"):
        CameraModel.from_opencv(K, dist[:3], 6000, 4000, 0.006)
    with pytest.raises(CameraError, match=r"expected an OpenCV camera matrix"):
        CameraModel.from_opencv(np.eye(2), dist, 6000, 4000, 0.006)


# ---- construction and errors --------------------------------------------------------------------------------------


def test_of_camera_description():
    distortion = SimpleNamespace(k1=1e-5, k2=0.0, k3=0.0, p1=1e-6, p2=0.0)  # like config.Distortion: no b1, b2
    cfg = SimpleNamespace(name="C-120", principal_distance_mm=64.0, format_mm=(80.0, 60.0), pixel_pitch_um=10.0)
    cfg.principal_point_mm, cfg.distortion = (0.1, -0.05), distortion
    m = CameraModel.of(cfg)
    assert (m.width_px, m.height_px, m.pixel_pitch_mm, m.name) == (8000, 6000, 0.01, "C-120")
    assert (m.k1, m.p1, m.b1, m.b2, m.principal_point_mm) == (1e-5, 1e-6, 0.0, 0.0, (0.1, -0.05))
    part = CameraModel.of(cfg, coverage_mm=(40.0, 30.0))
    assert (part.width_px, part.height_px) == (4000, 3000)
    with pytest.raises(CameraError, match=r"camera C-120: expected an image of at least 1 x 1 pixel.*fix"):
        CameraModel.of(cfg, coverage_mm=(0.004, 30.0))


@pytest.mark.parametrize(
    "kwargs, pattern",
    [
        (dict(principal_distance_mm=0.0), r"expected principal_distance_mm > 0, found 0.0; fix"),
        (dict(pixel_pitch_mm=-0.006), r"expected pixel_pitch_mm > 0, found -0.006; fix"),
        (dict(width_px=0), r"expected width_px an integer >= 1, found 0; fix"),
        (dict(height_px=400.5), r"expected height_px an integer >= 1, found 400.5; fix"),
        (dict(k1=float("nan")), r"k1: expected a finite number, found nan; fix"),
        (dict(principal_point_mm=(0.1,)), r"expected principal_point_mm = \(ppx, ppz\), found \(0.1,\); fix"),
        (dict(b1=-1.0), r"expected b1 > -1"),
    ],
)
def test_invalid_camera_messages(kwargs, pattern):
    with pytest.raises(CameraError, match=pattern):
        CameraModel(**{**BASE, "name": "bad", **kwargs})


def test_bad_array_shapes():
    with pytest.raises(CameraError, match=r"pixel_from_film: expected an \(N, 2\) array, found shape \(2,\); fix"):
        CAMERA.pixel_from_film([1.0, 2.0])
    with pytest.raises(CameraError, match=r"project: expected an \(N, 3\) array, found shape \(4, 2\)"):
        CAMERA.project(np.zeros((4, 2)), np.eye(3), np.zeros(3))
    with pytest.raises(CameraError, match=r"expected cam_from_object \(3, 3\) and position_m \(3,\)"):
        CAMERA.project(np.zeros((4, 3)), np.eye(3), np.zeros(2))
