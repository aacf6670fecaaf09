"""The report's figures: PNG bytes, the same bytes for the same arrays (no version or date inside), and the
geometry and statistics they draw (network.py, point_errors.py, detections_overlay.py, figures.ratio_plot)."""

import numpy as np
import pytest
from scipy import stats

from pipeline.accuracy.covariance import intersection_covariance_m2
from pipeline.camera.exposure import case_exposures
from pipeline.config import load_config
from pipeline.report import figures
from pipeline.report.detections_overlay import detections_overlay, downsample
from pipeline.report.error_ellipses import error_ellipses, scale_bar
from pipeline.report.network import case_network, network_numbers, plan_view
from pipeline.report.point_errors import (
    ellipse_axes,
    mahalanobis2,
    normal_quantiles,
    normalised_errors,
    point_covariances_mm2,
)
from pipeline.report.qq import qq_plot
from pipeline.testfield.grid import build_test_object

from .conftest import REPO

QUICK = REPO / "configs" / "quick.yaml"


@pytest.fixture(scope="module")
def quick():
    config = load_config(QUICK)
    return config, build_test_object(config.test_object), case_exposures(config, config.cases[0])


def _is_png(data: bytes) -> bool:
    return data[:8] == b"\x89PNG\r\n\x1a\n"


def _twice(make) -> bytes:
    a, b = make(), make()
    assert _is_png(a) and a == b, "the same arrays gave different bytes"
    assert b"Software" not in a and b"atplotlib" not in a, "the PNG names the software that wrote it"
    return a


def test_network_numbers_of_the_normal_case(quick):
    config, obj, (e1, e2) = quick
    measured = np.zeros(len(obj.points_m), dtype=bool)
    measured[[0, 1]] = True
    net = case_network("7", [e1, e2], obj.points_m, measured)
    np.testing.assert_allclose(net.axes, [[0, -1, 0], [0, -1, 0]], atol=1e-12)  # unrotated: along -Y
    # the covered width's edges: 117 mm of film at c = 152 mm spread tan = 117 / 2 / c either side of the axis
    c = e1.c_mm
    np.testing.assert_allclose(net.edges[0, 1, 0] / -net.edges[0, 1, 1], 117 / 2 / c, rtol=1e-12)
    assert net.edges[0, 0, 0] < 0 < net.edges[0, 1, 0]
    n = network_numbers(net)
    b = np.linalg.norm(e2.position_m - e1.position_m)
    pts = obj.points_m[measured]
    d = float(np.mean(e1.position_m[1] - pts[:, 1]))  # both stations at one Y, looking along -Y
    assert n.base_m == pytest.approx(b) and n.distance_m == pytest.approx(d) and n.b_over_d == pytest.approx(b / d)
    g = pts.mean(axis=0)
    u, v = e1.position_m - g, e2.position_m - g
    angle = np.degrees(np.arccos(u @ v / np.linalg.norm(u) / np.linalg.norm(v)))
    assert n.angle_deg == pytest.approx(angle)
    assert n.angle_range_deg[0] <= n.angle_deg + 1e-9 and n.angle_range_deg[1] >= n.angle_deg - 1e-9
    _twice(lambda: plan_view([net, net]))


def test_point_covariances_at_one_sigma_and_at_the_detectors_covariances(quick):
    _, obj, (e1, e2) = quick
    pts = obj.points_m[:5]
    jac = [e1.film_jacobian_mm_per_m(pts), e2.film_jacobian_mm_per_m(pts)]
    sigma_mm = 0.005
    scalar = point_covariances_mm2([e1, e2], pts, None, sigma_mm)
    np.testing.assert_allclose(scalar, intersection_covariance_m2(jac, sigma_mm) * 1e6, rtol=1e-12)
    # isotropic film covariances of that sigma give the same; twice the variance on every film coordinate, twice
    iso = np.broadcast_to(sigma_mm**2 * np.eye(2), (5, 2, 2, 2))
    np.testing.assert_allclose(point_covariances_mm2([e1, e2], pts, iso, None), scalar, rtol=1e-9)
    np.testing.assert_allclose(point_covariances_mm2([e1, e2], pts, 2 * iso, None), 2 * scalar, rtol=1e-9)
    # covariances missing (NaN, tables from before the film sigmas) fall back to the sigma
    np.testing.assert_allclose(point_covariances_mm2([e1, e2], pts, np.full((5, 2, 2, 2), np.nan), sigma_mm), scalar)
    with pytest.raises(ValueError):
        point_covariances_mm2([e1, e2], pts, None, None)


def test_errors_drawn_from_the_prediction_normalise_to_unit_normal():
    rng = np.random.default_rng(3)
    n = 4000
    a = rng.normal(size=(n, 3, 3))
    cov = a @ np.transpose(a, (0, 2, 1)) + 0.1 * np.eye(3)
    err = np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.standard_normal((n, 3)))
    z = normalised_errors(err, cov)
    # the RMS of n unit normals has a standard error of 1 / sqrt(2 n) (1.1 %): within 4 of them
    np.testing.assert_allclose(np.sqrt(np.mean(z**2, axis=0)), 1.0, atol=4 / np.sqrt(2 * n))
    d2 = mahalanobis2(err[:, :2], cov[:, :2, :2])
    assert stats.kstest(d2, stats.chi2(2).cdf).pvalue > 1e-3
    # the 95 % ellipse holds 95 % of them (binomial SE 0.34 %)
    assert np.mean(d2 <= stats.chi2.ppf(0.95, 2)) == pytest.approx(0.95, abs=4 * np.sqrt(0.95 * 0.05 / n))


def test_ellipse_axes_of_an_axis_aligned_and_a_rotated_covariance():
    k = stats.chi2.ppf(0.95, 2)
    w, h, ang = ellipse_axes(np.array([[[4.0, 0.0], [0.0, 1.0]]]))
    np.testing.assert_allclose([w[0], h[0]], [2 * np.sqrt(4 * k), 2 * np.sqrt(k)])
    assert np.isclose(ang[0] % 180, 0.0) or np.isclose(ang[0] % 180, 180.0)
    r = np.array([[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]])
    _, _, ang = ellipse_axes((r @ np.diag([4.0, 1.0]) @ r.T)[None])
    assert np.degrees(0.5) == pytest.approx(ang[0] % 180)


def test_normal_quantiles_and_their_band():
    q, lo, hi = normal_quantiles(101)
    assert q[50] == pytest.approx(0.0, abs=1e-12) and np.allclose(q, -q[::-1]) and np.all(np.diff(q) > 0)
    assert np.all((lo < q) & (q < hi)) and np.allclose(lo, -hi[::-1])
    # the band narrows with the sample: the middle order statistic of 10x the values is ~sqrt(10) tighter
    _, lo10, hi10 = normal_quantiles(1001)
    assert (hi10[500] - lo10[500]) * np.sqrt(10) == pytest.approx(hi[50] - lo[50], rel=0.05)


def test_downsample_keeps_the_mean_and_the_aspect():
    image = np.random.default_rng(1).integers(0, 256, (3000, 2000), dtype=np.uint8)
    small = downsample(image, 400)
    assert small.shape == (600, 400) and small.dtype == np.uint8
    assert abs(float(small.mean()) - float(image.mean())) < 0.6  # area averaging, not point sampling
    assert float(small.std()) < 0.3 * float(image.std())  # 5 x 5 blocks of noise average out
    assert downsample(image[:300, :200], 400) is not None and downsample(image[:300, :200], 400).shape == (300, 200)


def test_every_figure_is_deterministic_png(quick):
    config, obj, (e1, e2) = quick
    rng = np.random.default_rng(7)
    ids = np.arange(0, len(obj.points_m), 3)
    pts = obj.points_m[ids]
    cov = point_covariances_mm2([e1, e2], pts, None, 0.005)
    err = np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.standard_normal((len(ids), 3)))
    _twice(lambda: error_ellipses(pts, err, cov, obj.plane[ids], config.test_object.planes_y_m, "t"))
    z = normalised_errors(err, cov)
    _twice(lambda: qq_plot({"image mode": z, "comparator mode": z[:10]}, "t"))
    ratio = np.array([[1.0, 1.1, 0.7], [0.95, 1.0, 1.02]])
    _twice(lambda: figures.ratio_plot(["a", "b"], ratio, ratio * 0 + 0.9, ratio * 0 + 1.1, "t", band=(0.85, 1.15)))
    image = rng.integers(0, 256, (500, 700), dtype=np.uint8)
    uv = rng.uniform(0, 500, (20, 2))
    _twice(lambda: detections_overlay(image, uv, np.arange(20), uv[:3] + 5, "t", max_width_px=300))
    # no rejection and no detection still draw
    assert _is_png(detections_overlay(image, np.zeros((0, 2)), np.zeros(0, int), np.zeros((0, 2)), "t"))


def test_the_acceptance_band_changes_the_ratio_figure():
    r = np.ones((2, 3))
    assert figures.ratio_plot(["a", "b"], r, r * 0.9, r * 1.1, "t", band=(0.85, 1.15)) != figures.ratio_plot(
        ["a", "b"], r, r * 0.9, r * 1.1, "t"
    )


def test_scale_bar_is_a_round_length_in_a_unit_with_its_digits():
    assert scale_bar(33.3, 0.0061) == "5 µm ≈ 0.17 m"
    assert scale_bar(0.5, 1.7) == "2 mm ≈ 1 m"
    assert scale_bar(1.0, 0.08) == "0.1 mm ≈ 0.1 m"  # 0.1 mm keeps its digit in mm
    assert scale_bar(1.0, 0.03) == "20 µm ≈ 0.02 m"
