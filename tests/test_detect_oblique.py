"""The detector on tilted plates: which of the two plate normals an ellipse allows (normals.py), the pooled edge
width (detector.pooled_edge_width_px) and the efficiency it buys."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.camera.exposure import Exposure
from pipeline.camera.frames import cam_from_object
from pipeline.camera.model import CameraModel
from pipeline.config import SensorConfig
from pipeline.config import TestObjectConfig as _TestObjectConfig
from pipeline.detect import bound
from pipeline.detect.detector import detect_image, pooled_edge_width_px
from pipeline.detect.disc_fit import fit_disc, refit_weighted
from pipeline.detect.normals import CLUSTER_DEG, consensus_choice, oriented
from pipeline.detect.settings import DetectSettings
from pipeline.imaging import synthetic
from pipeline.imaging.sensor import apply_sensor, noise_model
from pipeline.testfield.plates import plate_layout


@pytest.fixture(scope="module")
def layout():
    return plate_layout(_TestObjectConfig())


def _mirror(n: np.ndarray, sight: np.ndarray) -> np.ndarray:
    """n turned by 180° about the line of sight: the other normal an ellipse allows."""
    s = sight / np.linalg.norm(sight)
    return 2 * (n @ s) * s - n


def test_consensus_takes_the_normal_parallel_plates_share():
    rng = np.random.default_rng(4)
    n_a = np.array([0.5, -0.1, 0.86])
    n_a /= np.linalg.norm(n_a)
    n_b = np.array([-0.6, 0.0, 0.8])  # a second wall of plates
    cands, truth = [], []
    for k in range(20):
        n_true = n_a if k < 14 else n_b
        sight = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), 1.0])
        # within a degree of the plane's normal (plates set by hand), in a random order
        n_true = n_true + rng.normal(0, math.radians(0.5), 3)
        pair = oriented(np.array([n_true, _mirror(n_true, sight)]), sight)
        order = rng.permutation(2)
        cands.append(pair[order])
        truth.append(int(np.flatnonzero(order == 0)[0]))
    # a lone plate facing elsewhere belongs to no cluster
    sight = np.array([0.1, 0.1, 1.0])
    lone = np.array([0.0, 0.7, 0.7])
    cands.append(oriented(np.array([lone, _mirror(lone, sight)]), sight))
    choice = consensus_choice(cands)
    assert choice[:-1] == truth
    assert choice[-1] is None
    assert CLUSTER_DEG < 2 * 15  # a mirror at 15° incidence lies 30° away: never inside a cluster


def test_convergent_photo_gets_every_eccentricity_right(layout):
    """A plane of plates seen at 30° incidence and rolled 20°: with the normal nearer the optical axis (the rule
    before) about half the discs took the mirror normal and were off by twice their eccentricity (~0.1 px);
    with the consensus every disc is right to the image's own accuracy."""
    c_px, shape = 2500.0, (1300, 1700)
    cam = CameraModel(principal_distance_mm=c_px * 0.01, pixel_pitch_mm=0.01, width_px=shape[1], height_px=shape[0],
                      principal_point_mm=(0.04, -0.03))  # fmt: skip
    xs, zs = np.meshgrid(np.arange(5) * 0.75, np.arange(4) * 0.45)
    points = np.column_stack([xs.ravel(), np.zeros(xs.size), zs.ravel()])
    rot = cam_from_object((0.0, 30.0, 20.0))
    centre = points.mean(axis=0)
    position = centre - 12.5 * (rot.T @ np.array([0.0, -1.0, 0.0]))
    exposure = Exposure(cam, position, rot, (17.0, 13.0))
    plates = synthetic.exposure_plates(exposure, points)
    image = synthetic.synthetic_image(shape, layout, plates)
    res = detect_image(image, layout, len(points), camera=cam)
    assert len(res.detections) == len(points), [r.reason for r in res.rejections]
    truth = {p.marker_id: p.centre_px for p in plates}
    err = np.array([[d.u_px, d.v_px] - truth[d.target_id] for d in res.detections])
    ecc = np.array([math.hypot(d.quality["ecc_u_px"], d.quality["ecc_v_px"]) for d in res.detections])
    assert ecc.min() > 0.04  # the mirror normal would put every centre > 0.08 px off
    assert np.abs(err).max() <= 0.005, np.abs(err).max(axis=0)
    assert all(d.quality["normal_by_consensus"] == 1.0 for d in res.detections)


class _Fit:
    def __init__(self, width, converged=True):
        self.params = np.array([0, 0, 1, 0, 1, 0, 1, width], dtype=float)
        self.converged = converged


def test_edge_width_is_pooled_only_when_the_discs_agree():
    settings = DetectSettings()
    agree = [_Fit(w) for w in (0.70, 0.71, 0.69, 0.72, 0.70, 0.68)]
    assert pooled_edge_width_px(agree, settings) == pytest.approx(0.70, abs=1e-9)
    spread = [_Fit(w) for w in (0.5, 0.8, 1.1, 0.6, 1.4, 0.9)]
    assert pooled_edge_width_px(spread, settings) is None
    assert pooled_edge_width_px(agree[:4], settings) is None  # too few to pool
    assert pooled_edge_width_px(agree + [_Fit(9.0, converged=False)], settings) == pytest.approx(0.70, abs=1e-9)


def test_pooled_edge_width_brings_the_fit_to_the_bound(layout):
    """Default sensor (no blur, photon noise), 22-px discs: with its own edge width each fit is 1.18 x the exact
    bound (300 discs), with the width held at the pooled value 1.06. 160 discs here: RMS has a 4 % standard
    error, so the pooled fit must be within 1.15 (2 standard errors above 1.06) and better than the free one."""
    sensor = SensorConfig()
    blur, variance = noise_model(sensor)
    rho = 22.0
    crlb = bound.crlb_disc_px(rho, 0.0, 1.0, blur, variance)
    rng = np.random.default_rng(21)
    size, settings = 84, DetectSettings()
    first, truth = [], []
    for _ in range(160):
        c = np.array([size / 2, size / 2]) + rng.uniform(-0.5, 0.5, 2)
        plate = synthetic.PlateInstance(0, synthetic.fronto_parallel(tuple(c), rho / layout.disc_radius_m))
        image = apply_sensor(synthetic.synthetic_image((size, size), layout, [plate], fine=64), sensor, rng)
        first.append(fit_disc(image.astype(np.float64), c + 0.2, np.eye(2) * rho, settings, 4.0, 0.0, 1.0,
                              refit=False))  # fmt: skip
        truth.append(c)
    width = pooled_edge_width_px(first, settings)
    assert width is not None and width < 0.05
    rms = {}
    for key, w in (("free", None), ("pooled", width)):
        err = np.array([refit_weighted(f, settings, w).centre_px - c for f, c in zip(first, truth)])
        rms[key] = float(np.sqrt(np.mean(err**2))) / crlb
    assert rms["pooled"] <= 1.15, rms
    assert rms["pooled"] < rms["free"], rms
