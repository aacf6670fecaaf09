"""The exact rim coverage (imaging/render/disc_coverage.py): each pixel gets the area of it that the disc's image
covers, with perspective and lens distortion, and the renderer uses it where nothing else shares the pixel."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.camera.exposure import case_exposures
from pipeline.config import parse_config
from pipeline.imaging.render.disc_coverage import _Rims, analytic_discs, rim_coverage
from pipeline.imaging.render.renderer import Renderer
from pipeline.testfield.grid import build_test_object
from pipeline.testfield.plates import plate_layout, scene_description
from pipeline.testfield.visibility import occlusion

from .render_helpers import tiny_config


def _setup(distortion=None, **kw):
    cfg = tiny_config(**kw)
    if distortion:
        data = cfg.model_dump(mode="json")
        data["cameras"]["tiny"]["distortion"] = distortion
        cfg = parse_config(data)
    exposure = case_exposures(cfg, cfg.cases[0])[0]
    obj = build_test_object(cfg.test_object)
    layout = plate_layout(cfg.test_object, scene_description())
    return cfg, exposure, obj, layout


def _polygon_area_and_centroid(rims: _Rims, disc: int, n: int = 1 << 20):
    """Shoelace area and centroid of the rim's image sampled at n points: an independent reference, exact to
    ~(perimeter / n)^2 * curvature of a pixel's area."""
    t = 2 * math.pi * np.arange(n) / n
    uv = rims.at(np.full(n, disc), t)
    u, v = uv[:, 0], uv[:, 1]
    u1, v1 = np.roll(u, -1), np.roll(v, -1)
    cross = u * v1 - u1 * v
    area = 0.5 * cross.sum()
    return abs(area), np.array([((u + u1) * cross).sum(), ((v + v1) * cross).sum()]) / (6 * area)


def _whole(exposure, obj, layout, disc: int, radius_px: float):
    rims = _Rims(exposure, obj.points_m[disc : disc + 1], layout.disc_radius_m)
    rows, cols, area = rim_coverage(rims, np.array([radius_px]), whole=True)[0]
    centroid = np.array([(area * (cols + 0.5)).sum(), (area * (rows + 0.5)).sum()]) / area.sum()
    return rims, rows, cols, area, centroid


@pytest.mark.parametrize("distance_m", [100.0, 1000.0])
def test_a_fronto_parallel_disc_covers_exactly_its_circle(distance_m):
    """Normal case: the image is a circle of radius c r / D px (10 px, and 1 px: a disc inside a few pixels).
    Its total covered area is pi R^2 and its centroid the projected centre, both to 1e-9 of a pixel."""
    _, exposure, obj, layout = _setup(distance_m=distance_m)
    radius_px = exposure.camera.c_px * layout.disc_radius_m / distance_m
    for disc in range(2):
        _, _, _, area, centroid = _whole(exposure, obj, layout, disc, radius_px)
        assert abs(area.sum() - math.pi * radius_px**2) < 1e-9 * max(1.0, radius_px**2)
        uv, _ = exposure.project_px(obj.points_m[disc : disc + 1])
        assert np.abs(centroid - (uv[0] + 0.5)).max() < 1e-9  # Mitsuba pixel coordinates = OpenCV + 0.5
        assert area.min() >= 0.0 and area.max() <= 1.0


def _sliced_area(rims: _Rims, row: int, col: int) -> float:
    """The area of pixel (row, col) inside rim 0's image by another route: adaptive quadrature over U of the
    region's vertical chord, whose ends come from solving U(t) = x on the two halves of the rim (brentq)."""
    from scipy.integrate import quad
    from scipy.optimize import brentq, minimize_scalar

    def u(t):
        return rims.at(np.zeros(1, dtype=int), np.array([t]))[0]

    t_min = minimize_scalar(lambda t: u(t)[0], bounds=(0.0, 2 * math.pi), method="bounded",
                            options={"xatol": 1e-12}).x  # fmt: skip
    coarse = np.linspace(t_min, t_min + 2 * math.pi, 4097)
    t_max = coarse[np.argmax(rims.at(np.zeros(len(coarse), dtype=int), coarse)[:, 0])]
    t_max = minimize_scalar(lambda t: -u(t)[0], bounds=(t_max - 0.01, t_max + 0.01), method="bounded",
                            options={"xatol": 1e-12}).x  # fmt: skip
    u_lo, u_hi = u(t_min)[0], u(t_max)[0]

    def chord(x):
        if not u_lo < x < u_hi:
            return 0.0
        v = [u(brentq(lambda t: u(t)[0] - x, a, b, xtol=1e-14))[1]
             for a, b in ((t_min, t_max), (t_max, t_min + 2 * math.pi))]  # fmt: skip
        return max(0.0, min(row + 1.0, max(v)) - max(float(row), min(v)))

    return quad(chord, col, col + 1.0, epsabs=1e-12, epsrel=1e-12, limit=200)[0]


@pytest.mark.parametrize("distortion", [None, {"k1": 1e-3, "p1": 1e-4, "p2": -5e-5}], ids=["pinhole", "distorted"])
def test_an_oblique_disc_covers_each_pixel_as_its_exact_image_does(distortion):
    """A 20 mm camera turned by omega, phi, kappa 10 m from the discs: each image is an ellipse (perspective)
    or a distorted one. The total area equals the shoelace reference of the exact curve to 1e-7 relative; the
    area of a partly covered pixel of each equals another route's (vertical slices) to 1e-9."""
    _, exposure, obj, layout = _setup(distortion, rotation_deg=(14.0, 12.0, 35.0), distance_m=10.4, c_mm=20.0,
                                      format_mm=(23.6, 15.6), station_xz=(0.92, 3.53), x=(0, 6, 1.5),
                                      z=(0, 3, 0.5))  # fmt: skip
    uv, _ = exposure.project_px(obj.points_m)
    film = exposure.camera
    in_frame = (uv[:, 0] > 0) & (uv[:, 0] < film.width_px) & (uv[:, 1] > 0) & (uv[:, 1] < film.height_px)
    discs = np.flatnonzero(analytic_discs(obj, exposure, layout) & in_frame)
    assert len(discs) >= 2
    radius_px = exposure.camera.c_px * layout.disc_radius_m / 10.4
    for disc in discs[:2]:
        rims, rows, cols, area, _ = _whole(exposure, obj, layout, disc, radius_px)
        ref_area, _ = _polygon_area_and_centroid(rims, 0)
        assert abs(area.sum() - ref_area) < 1e-7 * ref_area
        partial = np.flatnonzero((area > 0) & (area < 1))
        assert len(partial) > 100 and area.max() <= 1.0 and area.min() >= 0.0
        i = partial[len(partial) // 3]
        assert abs(area[i] - _sliced_area(rims, rows[i], cols[i])) < 1e-9


def test_exact_rim_pixels_are_what_the_tracer_estimates():
    """Pixel by pixel, the exact area is the mean of the tracer's estimate: two traced estimates at 4096 spp
    with different seeds differ from the exact value by no more than from each other (RMS ratio below the
    F(n, n) 99.9 % point's root, n ~ 170 pixels: 1.3), and their mean difference is within 4 SE of 0.
    Distorted, tilted camera."""
    cfg, exposure, _, _ = _setup({"k1": 1e-3, "p1": 1e-4, "p2": -5e-5}, spp=4, x=(0, 3, 1),
                                 rotation_deg=(0.3, 0.4, 25.0), station_xz=(1.3, 0.7), distance_m=40.0)  # fmt: skip
    renderer = Renderer(cfg)
    if renderer.variant == "scalar_rgb":
        pytest.skip("tracing a pixel list needs a JIT variant")
    plan = renderer.rim_plan(exposure)
    partial = (plan.exact_value > 0) & (plan.exact_value < 1)
    index = plan.exact_index[partial]
    assert len(index) > 100
    scene, _ = renderer.aim(exposure)
    one = renderer.trace_pixels(scene, index, 11, 4096).astype(float)
    two = renderer.trace_pixels(scene, index, 12, 4096).astype(float)
    exact = plan.exact_value[partial].astype(float)
    noise = np.sqrt(np.mean((one - two) ** 2) / 2)
    for traced in (one, two):
        diff = exact - traced
        assert np.sqrt(np.mean(diff**2)) < 1.3 * noise
        assert abs(diff.mean()) < 4 * diff.std() / np.sqrt(len(diff))
    # pixels the rim does not cross are exactly 0 or 1, as the tracer sees them
    whole = plan.exact_value[~partial]
    assert np.isin(whole, (0.0, 1.0)).all()
    traced_whole = renderer.trace_pixels(scene, plan.exact_index[~partial], 13, 64)
    assert np.array_equal(traced_whole, whole)


def test_discs_that_share_their_pixels_with_an_occluder_stay_traced():
    """Three planes seen obliquely: a disc hidden in part by a nearer plate is not analytic, its rim pixels are
    traced, and no exact pixel lies on its rim."""
    cfg, exposure, obj, layout = _setup(spp=4, planes=(0.0, 0.5, 1.0), x=(0, 3, 1), rotation_deg=(0.3, 0.4, 5.0),
                                        station_xz=(1.3, 0.7), render={"edge_spp": 64})  # fmt: skip
    occluded, _ = occlusion(exposure.position_m, obj.points_m, obj.plane, obj.planes_y_m, layout)
    analytic = analytic_discs(obj, exposure, layout)
    assert occluded.any() and not (analytic & occluded).any() and analytic.sum() >= 4
    renderer = Renderer(cfg)
    plan = renderer.rim_plan(exposure)
    from pipeline.imaging.render.truth import disc_rim_pixels

    hidden_rims = disc_rim_pixels(obj, exposure, layout, discs=occluded)
    assert np.isin(hidden_rims, plan.traced_index).all()
    assert not np.isin(plan.exact_index, hidden_rims).any()


def test_a_disc_seen_from_behind_is_not_analytic():
    """The discs emit towards +Y only; a station behind the field sees their black backs."""
    _, exposure, obj, layout = _setup(distance_m=-100.0, rotation_deg=(0.0, 180.0, 0.0))
    assert not analytic_discs(obj, exposure, layout).any()
