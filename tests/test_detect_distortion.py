"""A distorted camera end to end through the detector: Mitsuba renders through the camera model's distortion, and
the detector, given the model, fits each disc in ideal pixels and reports ideal film coordinates. Noise-free
renders, so every error here is the method's own."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.camera.exposure import case_exposures
from pipeline.config import parse_config
from pipeline.detect.detector import detect_image
from pipeline.imaging.render.renderer import Renderer

from .render_helpers import dump_on_failure, tiny_config

# corners move by ~33 px: a 9.6 x 7.2 mm format at 10 um behind a 20 mm lens, k1 = -1.2e-3 mm^-2 at r = 6 mm
DISTORTION = {"k1": -1.2e-3, "k2": 4.0e-6, "p1": 6.0e-5, "p2": -4.0e-5}


@pytest.fixture(scope="module")
def distorted_render():
    data = tiny_config(spp=64, format_mm=(9.6, 7.2), c_mm=20.0, distance_m=16.0, x=(-3, 5, 1), z=(-2, 4, 1.0),
                       station_xz=(1.0, 1.0), principal_point_mm=(0.15, -0.1)).model_dump(mode="json")  # fmt: skip
    data["cameras"]["tiny"]["distortion"] = DISTORTION
    data["test_object"]["target_diameter_m"] = 0.24
    cfg = parse_config(data)
    renderer = Renderer(cfg)
    if renderer.variant == "scalar_rgb":
        pytest.skip("lens distortion is rendered by the JIT tracer only (no libLLVM here)")
    exposure = case_exposures(cfg, cfg.cases[0])[0]
    return cfg, renderer, exposure, renderer.render(exposure, np.random.SeedSequence(5))


def _matched(result, truth):
    ids = np.array([d.target_id for d in result.detections])
    uv = np.array([[d.u_px, d.v_px] for d in result.detections])
    ideal = np.array([d.ideal_px for d in result.detections])
    return ids, uv, ideal, np.column_stack([truth["u_px"], truth["v_px"]])[ids]


def test_the_lens_moves_the_corners_by_more_than_20_px(distorted_render):
    _, _, exposure, _ = distorted_render
    cam = exposure.camera
    corners = np.array([[0, 0], [cam.width_px - 1, 0], [0, cam.height_px - 1], [cam.width_px - 1, cam.height_px - 1]])
    moved = np.hypot(*(cam.ideal_pixel_from_pixel(corners.astype(float)) - corners).T)
    assert moved.min() > 20.0


def test_distorted_discs_are_found_and_centred_to_a_hundredth_of_a_pixel(distorted_render, tmp_path):
    """Every measurable target found, none misidentified, image-pixel centres within 0.003 px of the distorted
    projection of the target point and ideal pixels within 0.003 px of its pinhole projection (measured: 0.0008 px
    worst, 0.0003 RMS over 35 targets of 15 px radius; the render's rim sampling at 1024 spp is of that order)."""
    _, renderer, exposure, res = distorted_render
    cam = exposure.camera
    result = detect_image(res.image, renderer.layout, len(renderer.obj.target_id), camera=cam)
    ids, uv, ideal, true_uv = _matched(result, res.truth)
    visible = set(np.flatnonzero(res.truth["visible"]))
    assert len(visible) >= 20, "the layout must put targets into the distorted corners"
    true_ideal = cam.pixel_from_film(exposure.project_film_mm(renderer.obj.points_m[ids])[0])
    with dump_on_failure(tmp_path, distorted=res.image):
        assert visible <= set(ids.tolist())
        assert np.abs(uv - true_uv).max() < 0.003
        assert np.abs(ideal - true_ideal).max() < 0.003


def _as_pinhole(distorted_render):
    """The render's detections by a detector told the camera is a pinhole: (ids, image uv, film-derived ideal
    pixels, the true ideal pixels of those ids, the true camera)."""
    _, renderer, exposure, res = distorted_render
    cam = exposure.camera
    pinhole = dataclasses.replace(cam, k1=0.0, k2=0.0, k3=0.0, p1=0.0, p2=0.0)
    result = detect_image(res.image, renderer.layout, len(renderer.obj.target_id), camera=pinhole)
    ids, uv, ideal, _ = _matched(result, res.truth)
    true_ideal = cam.pixel_from_film(exposure.project_film_mm(renderer.obj.points_m[ids])[0])
    return ids, uv, ideal, true_ideal, cam


def test_a_pinhole_detector_on_the_same_photograph_is_off_by_the_distortion(distorted_render):
    """The failure the camera model removes: treated as a pinhole, the same detections' film coordinates are off
    by the distortion (pixels, not hundredths), so a test of the distorted path is not passing by accident."""
    _, _, ideal, true_ideal, _ = _as_pinhole(distorted_render)
    assert np.abs(ideal - true_ideal).max() > 5.0


def test_fitting_in_image_pixels_and_undistorting_the_centre_is_biased(distorted_render):
    """Why the fit runs in ideal pixels: a distorted circle is not an ellipse, and an ellipse fitted to it in image
    pixels has its centre off by the distortion's curvature across the disc (measured 0.029 px worst here, 35 x
    the ideal-pixel fit's error), which undistorting the centre afterwards does not remove."""
    _, uv, _, true_ideal, cam = _as_pinhole(distorted_render)
    assert np.abs(cam.ideal_pixel_from_pixel(uv) - true_ideal).max() > 0.01
