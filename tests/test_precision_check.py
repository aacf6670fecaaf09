"""The image precision three ways (compare/precision.py): a detector that is as precise as it says raises no flag,
one 10 x noisier than it says and a 0.1 px shift on one photo are each reported as what they are, both by the flags
and by the verdict, which predicts at the detector's own covariances (a prediction at σ̂ would follow the noise and
read "consistent", and the shift would read "better than predicted"). Errors shared by the two photos are measured
against truth (compare/correlation.py) and the prediction that includes them is right where the plain one is not."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.adjustment.intersection import intersect_lsq
from pipeline.camera.exposure import case_exposures
from pipeline.compare import modes
from pipeline.compare.precision import FLAG_P, precision_check
from pipeline.compare.statistics import sigma_from_residuals_mm
from pipeline.testfield.grid import build_test_object
from pipeline.testfield.visibility import stereo_view

SIGMA_MM = 0.0002  # 0.02 px at 10 um
CASE = 11  # paper case 12


@pytest.fixture(scope="module")
def case12(paper_config):
    cfg = paper_config.model_copy(update={"simulation": paper_config.simulation.model_copy(update={"trials": 50})})
    obj = build_test_object(cfg.test_object)
    e1, e2 = case_exposures(cfg, cfg.cases[CASE])
    view = stereo_view(obj, e1, e2)
    ids = np.flatnonzero(view.visible)
    film = np.stack([view.film1_mm[ids], view.film2_mm[ids]], axis=1)
    return cfg, obj, (e1, e2), ids, film


def _observations(ids, film, rng, noise_mm, claimed_mm, shift_z1_mm=0.0, k=3):
    out = []
    for _ in range(k):
        f = film + noise_mm * rng.standard_normal(film.shape)
        f[:, 0, 1] += shift_z1_mm
        out.append((ids, f, np.broadcast_to(claimed_mm**2 * np.eye(2), (*film.shape[:2], 2, 2))))
    return out


def test_a_detector_as_precise_as_it_says_raises_no_flag(case12):
    cfg, obj, _, ids, film = case12
    img = modes.evaluate(cfg, CASE, obj, _observations(ids, film, np.random.default_rng(1), SIGMA_MM, SIGMA_MM),
                         "image", None)  # fmt: skip
    assert img.precision.flags == ()
    assert img.precision.hat_over_claimed[0] == pytest.approx(1.0, abs=0.05)  # 1434 residual dof: SE 1.9 %
    assert img.verdict.words == "consistent"


def test_a_detector_ten_times_noisier_than_it_says_is_reported_so(case12):
    cfg, obj, _, ids, film = case12
    obs = _observations(ids, film, np.random.default_rng(2), 10 * SIGMA_MM, SIGMA_MM)
    img = modes.evaluate(cfg, CASE, obj, obs, "image", None)
    assert img.verdict.words == "worse than predicted in XYZ"
    assert img.verdict.ratio == pytest.approx(np.full(3, 10.0), rel=0.1)  # the detector's claim, not σ̂, predicts
    assert any(f.startswith("detector noisier than it claims: σ̂ from the residuals") for f in img.precision.flags)
    assert any(f.startswith("detector noisier than it claims: the error against truth") for f in img.precision.flags)
    assert img.precision.hat_over_claimed[0] == pytest.approx(10.0, rel=0.05)


def test_a_tenth_of_a_pixel_shift_on_one_photo_is_reported_as_a_systematic_residual(case12):
    cfg, obj, _, ids, film = case12
    obs = _observations(ids, film, np.random.default_rng(3), SIGMA_MM, SIGMA_MM, shift_z1_mm=0.001)  # 0.1 px
    img = modes.evaluate(cfg, CASE, obj, obs, "image", None)
    # the shift moves Z by half of it on every point; Z's own error, mostly Y's through the ray, is 8 x larger
    assert img.verdict.words == "worse than predicted in Z", img.verdict.ratio
    systematic = [f for f in img.precision.flags if f.startswith("systematic residual")]
    assert systematic, img.precision.flags
    # the y-parallax of a z shift on photo 1 is the shift itself, shared by the two z residuals: 1 um / sqrt(2)
    assert abs(img.precision.mean_residual_um) == pytest.approx(1.0 / np.sqrt(2), rel=0.1)


def test_flags_are_rare_when_nothing_is_wrong(case12):
    """400 right detectors: each of the three checks flags at p < 0.001, so ~1.2 flags are expected in all; more
    than 5 has a Poisson probability of 0.2 %."""
    _, _, (e1, e2), ids, film = case12
    rng = np.random.default_rng(4)
    flags = 0
    for _ in range(400):
        f = film + SIGMA_MM * rng.standard_normal(film.shape)
        lsq = intersect_lsq([e1, e2], f)
        sigma = sigma_from_residuals_mm(lsq.residuals_mm, redundancy=1)
        err = (f - film).ravel()
        pc = precision_check([lsq.residuals_mm], sigma, len(ids), np.full(err.shape, SIGMA_MM), err, len(err), 1.0, 1)
        flags += len(pc.flags)
    assert flags <= 5, (flags, FLAG_P)


def test_weights_from_the_detector_make_the_prediction_right_where_a_pooled_sigma_is_not(case12):
    """Image noise growing off-axis (sigma x (1 + 4 (r / r_max)^2), a lens softer in the corners): the points that
    carry the largest geometric factors in X and Z also carry the largest noise, so one pooled sigma predicts X and
    Z 15-28 % too well (measured on paper cases 5, 12 and 17). With the detector's covariances as weights and the
    prediction made at them, measured / predicted is inside the joint interval."""
    cfg, obj, _, ids, film = case12
    radius = np.hypot(film[..., 0], film[..., 1])
    sigma = SIGMA_MM * (1 + 4 * (radius / radius.max()) ** 2)  # (N, 2)
    rng = np.random.default_rng(5)
    weighted_obs = []
    for _ in range(4):
        cov = np.zeros((*film.shape[:2], 2, 2))
        cov[..., 0, 0] = cov[..., 1, 1] = sigma**2
        weighted_obs.append((ids, film + sigma[..., None] * rng.standard_normal(film.shape), cov))
    weighted = modes.evaluate(cfg, CASE, obj, weighted_obs, "image", None)
    pooled = modes.evaluate(cfg, CASE, obj, [o[:2] for o in weighted_obs], "image", None)
    assert weighted.weighted and not pooled.weighted
    assert weighted.verdict.words == "consistent", weighted.verdict.ratio
    assert pooled.verdict.words == "worse than predicted in XZ", pooled.verdict.ratio
    assert weighted.precision.hat_over_claimed[0] == pytest.approx(1.0, abs=0.05)  # the weights were right


def test_errors_shared_by_the_photos_are_measured_and_the_prediction_with_them_is_right(case12):
    """Errors correlated between the photos (a target has the same row and size on both): r = +0.5 in z, which the
    y-parallax (the z difference) sees as sqrt(1 - r) = 0.71 of the noise, and r = -0.5 in x, which the residuals do
    not see at all while Y, from the x-parallax, carries sqrt(1 - r) = 1.22 x its predicted error. Both
    correlations are measured against truth within their intervals and flagged, the plain verdict says Y is worse
    than predicted, and the covariance prediction that includes them is inside the per-axis intervals."""
    cfg, obj, _, ids, film = case12
    rng = np.random.default_rng(6)
    r = np.array([-0.5, 0.5])  # x, z
    obs = []
    for _ in range(4):
        shared = rng.standard_normal((len(ids), 1, 2))
        own = rng.standard_normal(film.shape)
        sign = np.stack([np.ones(2), np.sign(r)])[None]  # photo 2 takes the shared part with r's sign
        noise = np.sqrt(np.abs(r)) * shared * sign + np.sqrt(1 - np.abs(r)) * own  # unit variance, corr r
        obs.append((ids, film + SIGMA_MM * noise, np.broadcast_to(SIGMA_MM**2 * np.eye(2), (*film.shape[:2], 2, 2))))
    img = modes.evaluate(cfg, CASE, obj, obs, "image", None)
    c = img.correlation
    assert np.all((c.lo <= r) & (r <= c.hi)), (c.r, c.lo, c.hi)
    assert any(f.startswith("errors correlate between the photos in x") for f in c.flags)
    assert any(f.startswith("errors correlate between the photos in z") for f in c.flags)
    assert "worse than predicted in" in img.verdict.words and "Y" in img.verdict.words, img.verdict.ratio
    with_r = img.measured_mm / c.predicted_mm
    assert np.all((img.verdict.lo <= with_r) & (with_r <= img.verdict.hi)), (with_r, img.verdict.lo, img.verdict.hi)
    assert img.precision.hat_over_claimed[0] == pytest.approx(np.sqrt(1 - r[1]), rel=0.06)  # 1434 dof: SE 1.9 %
