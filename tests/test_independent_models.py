"""Independent models (seed 002, steps 1-3): a strip of 5 photos along X over a 3-D point field and a convergent
ring of 6 around one; relative orientation per model, derived observations (eq. 1A/1B), the simultaneous adjustment
in approaches A, C, D, E, F; noise-free recovery, the chi-square calibration of sigma0_hat^2, E = A and F = D,
Table 4C's D < A and why, the weighting cases of Table 2 against Monte Carlo, and refused degenerate input."""

from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from pipeline.adjustment.derived_observations import (
    PhotoObservations,
    derive_model,
    derived_film_mm,
    form_models,
    radial_sigma_um,
    ring_models,
    strip_models,
)
from pipeline.adjustment.derived_weights import Weighting, derived_covariance, intersection_covariance_m2
from pipeline.adjustment.independent_models import APPROACHES, ControlPoints, adjust_all, adjust_models
from pipeline.adjustment.relative import base_direction, relative_orientation
from pipeline.adjustment.strip_formation import strip_formation
from pipeline.camera.frames import cam_from_object
from pipeline.camera.model import CameraModel
from pipeline.errors import AdjustmentError

CAM = CameraModel(principal_distance_mm=35.0, pixel_pitch_mm=0.006, width_px=6000, height_px=4000, name="35")
SIGMA_UM = 2.0


def _strip(rng):
    """5 stations 4 m apart along X at Y ~ 10 m (61 % overlap, 2.3 m triple overlap), rotations of a few degrees;
    150 points in X -1..17, Y -1.5..1.5 (depth), Z -3..3; control at the strip's ends and middle."""
    pos = np.array([[4.0 * k, 10.0, 0.0] for k in range(5)]) + rng.normal(0, 0.15, (5, 3))
    rots = np.stack([cam_from_object(rng.normal(0, 2.0, 3)) for _ in range(5)])
    pts = np.column_stack([rng.uniform(-1, 17, 150), rng.uniform(-1.5, 1.5, 150), rng.uniform(-3, 3, 150)])
    corners = [(0.5, 2.3), (0.5, -2.3), (8, 2.3), (8, -2.3), (15.5, 2.3), (15.5, -2.3)]
    ctrl = [int(np.argmin(np.linalg.norm(pts[:, [0, 2]] - c, axis=1))) for c in corners]
    return pos, rots, pts, strip_models(5), np.array(ctrl)


def _ring(rng):
    """6 stations 8 m around a 3 m cube of 60 points, looking at its centre (60 degrees apart, tilted ~5 degrees);
    every point on every photo; control: the 5 points farthest from the centre."""
    rots, pos = [], []
    for k in range(6):
        r = cam_from_object((-5 + rng.normal(0, 2), 60.0 * k + rng.normal(0, 2), rng.normal(0, 3)))
        rots.append(r)
        pos.append(8.0 * r.T @ [0.0, 1.0, 0.0] + rng.normal(0, 0.1, 3))  # the optical axis through the centre
    pts = rng.uniform(-1.5, 1.5, (60, 3))
    return np.array(pos), np.stack(rots), pts, ring_models(6), np.argsort(np.linalg.norm(pts, axis=1))[-5:]


def _photos(pos, rots, pts, rng=None):
    """Ideal film of every point inside the format, with N(0, SIGMA_UM) noise when rng is given."""
    out = []
    for c, r in zip(pos, rots):
        film, depth = CAM.film_from_camera((pts - c) @ r.T)
        ok = (depth > 0) & (np.abs(film[:, 0]) < 17.5) & (np.abs(film[:, 1]) < 11.5)
        noise = 0.0 if rng is None else rng.normal(0, SIGMA_UM * 1e-3, (ok.sum(), 2))
        out.append(PhotoObservations(np.flatnonzero(ok), film[ok] + noise, np.full(ok.sum(), SIGMA_UM)))
    return out


@pytest.fixture(scope="module", params=["strip", "ring"])
def case(request):
    rng = np.random.default_rng(11 if request.param == "strip" else 12)
    pos, rots, pts, pairs, ctrl = (_strip if request.param == "strip" else _ring)(rng)
    return {
        "name": request.param,
        "pos": pos,
        "rots": rots,
        "pts": pts,
        "control": ControlPoints(ctrl, pts[ctrl]),
        "clean": form_models(_photos(pos, rots, pts), CAM, pairs),
        "noisy": form_models(_photos(pos, rots, pts, np.random.default_rng(13)), CAM, pairs),
    }


def _quick(models, control, approach, weighting=7, **kw):
    return adjust_models(models, control, approach, weighting, sigma0_um=SIGMA_UM, diagnostics=False, **kw)


def test_noise_free_every_approach_recovers_stations_and_points(case):
    models, control = case["clean"], case["control"]
    assert all(m.relative.sigma0 < 1e-6 for m in models)
    start = strip_formation(models, 5 if case["name"] == "strip" else 6, control.ids, control.coords_m, None)
    rng = np.random.default_rng(5)  # a start off by ~0.1 m and ~0.5 degree, so that Gauss-Newton has work to do
    tilt = np.stack([cam_from_object(a) for a in rng.normal(0, 0.5, (len(start.half_photo), 3))])
    start = replace(
        start,
        half_cam_from_object=tilt @ start.half_cam_from_object,
        stations_m=start.stations_m + rng.normal(0, 0.1, start.stations_m.shape),
        points_m=start.points_m + rng.normal(0, 0.05, start.points_m.shape),
    )
    extent = np.ptp(case["pts"], axis=0).max()
    for approach in APPROACHES:
        res = _quick(models, control, approach, start=start)
        assert res.iterations >= 3
        np.testing.assert_allclose(res.stations_m, case["pos"], rtol=0, atol=1e-9 * extent)
        np.testing.assert_allclose(res.points_m, case["pts"][res.point_ids], rtol=0, atol=1e-9 * extent)
        np.testing.assert_allclose(res.cam_from_object, case["rots"][res.rotation_photo], rtol=0, atol=1e-9)
        assert np.abs(res.principal_point_shift_mm).max() < 1e-9 and res.sigma0_sq_hat_um2 < 1e-12
    # weighted control (pseudo-observations) gives the same truth
    res = _quick(models, replace(control, sigma_m=0.002), "D")
    np.testing.assert_allclose(res.points_m, case["pts"][res.point_ids], rtol=0, atol=1e-9 * extent)
    assert res.n_observations == 2 * len(res.residuals_um) + 3 * len(control.ids)


def test_unit_weight_sigma0_within_its_chi_square_interval(case):
    """The seed's statistical model (Case 7): derived observations uncorrelated with one sigma. With N(0, sigma)
    on them, sigma0_hat^2 df / sigma^2 is chi-square with df = n - u, for every approach."""
    rng = np.random.default_rng(21)
    noisy = []
    for m in case["clean"]:
        noise = rng.normal(0, SIGMA_UM * 1e-3, m.derived_film_mm.shape)
        noisy.append(replace(m, derived_film_mm=m.derived_film_mm + noise))
    for approach in "ACD":
        res = adjust_models(noisy, case["control"], approach, 7, sigma0_um=SIGMA_UM, diagnostics=approach == "D")
        k, h = len(res.stations_m), len(res.rotation_photo)
        per_photo = {"A": 6 * k, "C": 8 * k, "D": 3 * k + 3 * h}[approach]
        assert res.n_unknowns == per_photo + 3 * int((~res.point_fixed).sum())
        assert res.dof == res.n_observations - res.n_unknowns
        lo, hi = stats.chi2.ppf([0.005, 0.995], res.dof)
        assert lo < res.sigma0_sq_hat_um2 * res.dof / SIGMA_UM**2 < hi, (approach, res.sigma0_sq_hat_um2)
        if approach == "D":  # what the residual tests get: redundancy numbers summing to df (checked there)
            test = res.test_residuals()
            assert abs(test.sigma0_sq_hat_um2 - res.sigma0_sq_hat_um2) < 1e-9 * res.sigma0_sq_hat_um2
            assert abs(np.sum(test.redundancy_numbers) - res.dof) < 1e-6 * res.dof


def test_point_covariance_matches_monte_carlo():
    """The adjusted points' a-priori covariance (the seed's E_X1, eq. 17's input) against 16 seeded draws of
    N(0, sigma) on the strip's derived observations: the mean variance ratio within 1 +- 0.3 (one ratio's SE is
    35 % at 16 draws; the mean over the 3 P coordinates is several times better)."""
    rng = np.random.default_rng(11)
    pos, rots, pts, pairs, ctrl = _strip(rng)
    clean = form_models(_photos(pos, rots, pts), CAM, pairs)
    control = ControlPoints(ctrl, pts[ctrl])
    ref = _quick(clean, control, "D")
    errors = []
    for _ in range(16):
        noisy = [
            replace(m, derived_film_mm=m.derived_film_mm + rng.normal(0, 2e-3, m.derived_film_mm.shape)) for m in clean
        ]
        errors.append(_quick(noisy, control, "D").points_m - ref.points_m)
    free = ~ref.point_fixed
    ratio = np.mean(np.array(errors)[:, free] ** 2, axis=0) / np.diagonal(ref.point_cov_prior_m2[free], 0, 1, 2)
    assert 0.7 < ratio.mean() < 1.3, ratio.mean()


def test_a_gross_error_shows_in_its_w_and_keep_leaves_it_out():
    """What data snooping (gross_errors.py) needs: Baarda's w from the whitened residuals and cofactors flags an
    injected 20 sigma error in one derived coordinate, and the adjustment with that row left out (keep) is back
    inside its chi-square interval with one degree of freedom less -- in the raw (case 7) and the whitened
    (case 1, eq. 9C) form."""
    rng = np.random.default_rng(71)
    pos, rots, pts, pairs, ctrl = _strip(rng)
    clean = form_models(_photos(pos, rots, pts), CAM, pairs)
    models = [
        replace(m, derived_film_mm=m.derived_film_mm + rng.normal(0, 2e-3, m.derived_film_mm.shape)) for m in clean
    ]
    bad_model, bad_row = 1, 17  # model 1's 9th point, photo b, x
    film = models[bad_model].derived_film_mm.copy()
    film.reshape(-1)[bad_row] += 20 * SIGMA_UM * 1e-3
    models[bad_model] = replace(models[bad_model], derived_film_mm=film)
    bad = 4 * len(models[0].ids) + bad_row
    control = ControlPoints(ctrl, pts[ctrl], 0.005)
    for case_no in (7, 1):
        res = adjust_models(models, control, "D", case_no, sigma0_um=SIGMA_UM)
        w = res.whitened_residuals_um / (SIGMA_UM * np.sqrt(res.whitened_qvv))
        assert np.nanargmax(np.abs(w)) == bad and np.abs(w[bad]) > 10
        keep = np.ones(res.keep.size, bool)
        keep[bad] = False
        again = adjust_models(models, control, "D", case_no, sigma0_um=SIGMA_UM, keep=keep)
        assert again.dof == res.dof - 1 and again.n_observations == res.n_observations - 1
        test = again.test_residuals()  # the contract checks the redundancy numbers sum to dof
        assert test.v_um.size == keep.sum() and abs(test.sigma0_sq_hat_um2 - again.sigma0_sq_hat_um2) < 1e-9
        if case_no == 7:
            lo, hi = stats.chi2.ppf([0.005, 0.995], again.dof)
            assert lo < again.sigma0_sq_hat_um2 * again.dof / SIGMA_UM**2 < hi
            assert res.sigma0_sq_hat_um2 > 1.3 * again.sigma0_sq_hat_um2
    with pytest.raises(AdjustmentError, match=r"keep a boolean mask of shape"):
        adjust_models(models, control, "D", sigma0_um=SIGMA_UM, keep=keep[:-1])


def test_e_is_a_and_f_is_d_to_rounding(case):
    models, control = case["noisy"], case["control"]
    a, d, e, f = (_quick(models, control, x) for x in "ADEF")
    # E starts from the half-photo resections (Table 4B), which differ, and its conditions join them: A's solution
    assert e.n_independent_conditions == e.n_conditions == 3 * (len(e.rotation_photo) - len(e.stations_m))
    assert e.dof == a.dof and abs(e.sigma0_sq_hat_um2 / a.sigma0_sq_hat_um2 - 1) < 1e-9
    np.testing.assert_allclose(e.stations_m, a.stations_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(e.points_m, a.points_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(e.cam_from_object, a.cam_from_object[e.rotation_photo], rtol=0, atol=1e-10)
    # F: every pass point on both halves of a photo gives two space-angle conditions, none of them independent
    assert f.n_conditions > 0 and f.n_independent_conditions == 0 and f.condition_max_rad < 1e-12
    assert f.dof == d.dof and f.sigma0_sq_hat_um2 == d.sigma0_sq_hat_um2
    np.testing.assert_array_equal(f.points_m, d.points_m)


def test_d_absorbs_each_models_own_rotations_which_a_cannot(case):
    """Table 4C: D's sigma0_hat^2 far below A's. The seed's derived coordinates of one photo came from two models
    whose projector rotations A_R disagreed (up to 1 grad in Table 4B): here each model's A_R', A_R'' are turned by
    its own ~1 mrad before eq. 1A/1B. Each half-photo bundle is then rotated as a whole: D's half-photo rotations
    take that up (exactly without noise; with noise up to the turn's rescaling of the film residuals, ~1e-3 x the
    field angle) and A's one rotation per photo cannot."""

    def turned(models, rng):
        out = []
        for m in models:
            turns = [cam_from_object(np.degrees(rng.normal(0, 1e-3, 3))) for _ in range(2)]
            poses = zip(turns, m.cam_from_model, m.centres_m, m.c_mm)
            film = [derived_film_mm(m.model_points_m, t @ r, c0, c) for t, r, c0, c in poses]
            out.append(replace(m, derived_film_mm=np.stack(film, axis=1)))
        return out

    control, extent = case["control"], np.ptp(case["pts"], axis=0).max()
    clean = turned(case["clean"], np.random.default_rng(31))
    d, a = _quick(clean, control, "D"), _quick(clean, control, "A")
    np.testing.assert_allclose(d.points_m, case["pts"][d.point_ids], rtol=0, atol=1e-9 * extent)
    assert d.sigma0_sq_hat_um2 < 1e-12 and a.sigma0_sq_hat_um2 > 10.0
    noisy = turned(case["noisy"], np.random.default_rng(31))
    d0, a0 = (_quick(case["noisy"], control, x) for x in "DA")
    d1, a1, c1 = (_quick(noisy, control, x) for x in "DAC")
    assert abs(d1.sigma0_sq_hat_um2 / d0.sigma0_sq_hat_um2 - 1) < 2e-3
    sigma_m = np.sqrt(d0.point_cov_m2.max())
    np.testing.assert_allclose(d1.points_m, d0.points_m, rtol=0, atol=1e-2 * sigma_m)  # < 1 % of a sigma
    assert a1.sigma0_sq_hat_um2 > 100 * a0.sigma0_sq_hat_um2 and a1.sigma0_sq_hat_um2 > 100 * d1.sigma0_sq_hat_um2
    assert c1.quadratic_form <= a1.quadratic_form  # C contains A (zero shifts): nested, so never larger


def test_nested_residual_sums_and_why_d_gains_nothing_from_the_orientations_own_errors(case):
    """D contains A (equal half rotations are one of its solutions) and C contains A, so their residual sums are
    never larger; sigma0_hat^2 = sum / df is smaller only when the extra unknowns explain more than their share.
    With derived observations from a least-squares relative orientation they explain next to nothing: what makes
    a model's derived coordinates differ from the measured ones is its y-parallax residuals, and the orientation
    left them orthogonal to every rotation of either photo (its normal equations). In the ring both halves of a
    photo hold the same points, so D gains nothing at all to first order and its sigma0_hat^2 is A's times
    df_A / df_D; in the strip the halves hold different points and D gains a little."""
    a, c, d = (_quick(case["noisy"], case["control"], x) for x in "ACD")
    assert d.quadratic_form <= a.quadratic_form * (1 + 1e-12) and c.quadratic_form <= a.quadratic_form
    gain = (a.quadratic_form - d.quadratic_form) / a.quadratic_form
    if case["name"] == "ring":
        assert gain < 1e-8
        assert d.sigma0_sq_hat_um2 > a.sigma0_sq_hat_um2  # more unknowns, no better fit: a larger sigma0_hat^2
    else:
        assert gain > 1e-4


def test_radial_law_and_weighting_cases():
    # eq. 11B in um with r in mm: 4.1 at the centre, its minimum at r = C2 / (2 C3) = 15 mm, 8.1 at 100 mm
    np.testing.assert_allclose(radial_sigma_um([0.0, 15.0, 100.0]), [4.1, 4.1 - 0.017**2 / (4 * 0.000567), 8.07])
    with pytest.raises(AdjustmentError, match=r"S = C1 - C2 r \+ C3 r\^2 > 0 .* fix: choose C1..C3"):
        radial_sigma_um([0.0, 100.0], (1.0, 0.05, 0.0))
    rng = np.random.default_rng(41)
    pos, rots, pts, pairs, ctrl = _strip(rng)
    models = form_models(_photos(pos, rots, pts, rng), CAM, pairs)
    control = ControlPoints(ctrl, pts[ctrl])
    # Case 7 is S = sigma0 with C2 = C3 = 0 (Table 2)
    flat = Weighting("flat", "radial", (SIGMA_UM, 0.0, 0.0))
    res = adjust_all(models, control, ("D",), (7, flat, 1, 2), sigma0_um=SIGMA_UM)
    assert abs(res[("D", "flat")].sigma0_sq_hat_um2 / res[("D", "case7")].sigma0_sq_hat_um2 - 1) < 1e-12
    # the nuisance parameters of cases 1 and 2 are the dense weight matrix Sigma_Y^-1 of eq. 9A-9C exactly
    for case_no in (1, 2):
        r = res[("D", f"case{case_no}")]
        dense = 0.0
        for j, m in enumerate(models):
            v_mm = r.residuals_um[r.obs_model == j].ravel() * 1e-3
            cov = derived_covariance(m, Weighting.seed_case(case_no), SIGMA_UM).dense_mm2()
            dense += v_mm @ np.linalg.solve(cov, v_mm)
        assert abs(dense * SIGMA_UM**2 / r.dof / r.sigma0_sq_hat_um2 - 1) < 1e-9
        assert abs(r.test_residuals().sigma0_sq_hat_um2 / r.sigma0_sq_hat_um2 - 1) < 1e-9  # whitened
    c3, c4 = (derived_covariance(models[0], Weighting.seed_case(k), SIGMA_UM) for k in (3, 4))
    assert c3.nuisance_mm is None and np.all(c4.own_mm2[..., 0, 1] == 0)
    np.testing.assert_array_equal(np.diagonal(c4.own_mm2, axis1=2, axis2=3), np.diagonal(c3.own_mm2, axis1=2, axis2=3))


def test_propagated_covariance_matches_monte_carlo_of_the_derived_observations():
    """Eq. 9A/9B (case 1 with K = 1) against 100 seeded relative orientations of one model: the derived
    coordinates' variances; and the term the seed leaves out of 9C, B_1 Q_M B_2^T, is the photos' real
    correlation, without which Sigma_Y is regular (with it: rank 3N + 5 of 4N)."""
    rng = np.random.default_rng(51)
    pos, rots, pts, _, _ = _strip(rng)
    clean = _photos(pos[:2], rots[:2], pts)
    ids, ia, ib = np.intersect1d(clean[0].ids, clean[1].ids, return_indices=True)
    film = np.stack([clean[0].film_mm[ia], clean[1].film_mm[ib]], axis=1)
    sig = np.full(film.shape, SIGMA_UM * 1e-3)
    ref = derive_model(relative_orientation(film[:, 0], film[:, 1], CAM, sigma_mm=sig), (0, 1), ids, film, sig, True)
    x, m, c = ref.relative.parameters_rad, ref.model_points_m, CAM.principal_distance_mm
    for k in range(5):  # H_b = dY_b/dX_R at fixed M (eq. 8B's G before the model point moves) by central differences
        h = np.zeros(5)
        h[k] = 1e-6
        y = [
            derived_film_mm(m, cam_from_object(np.degrees(p[:3])), base_direction(p[3], p[4]), c)
            for p in (x + h, x - h)
        ]
        np.testing.assert_allclose((y[0] - y[1]) / 2e-6, ref.orientation_jacobian_mm_per_rad[:, 1, :, k], atol=1e-6)
    trials, n = 100, len(ids)
    draws = np.empty((trials, 4 * n))
    for t in range(trials):
        g = film + rng.normal(0, SIGMA_UM * 1e-3, film.shape)
        ro = relative_orientation(g[:, 0], g[:, 1], CAM, sigma_mm=sig)
        draws[t] = derive_model(ro, (0, 1), ids, g, sig, True).derived_film_mm.ravel() - ref.derived_film_mm.ravel()
    emp = draws.T @ draws / trials
    pred = derived_covariance(ref, replace(Weighting.seed_case(1), k_from_relative=False), SIGMA_UM).dense_mm2()
    ratio = np.diag(emp) / np.diag(pred)
    # 0.98-0.99 over three seeds (the orientation's own term is ~4 % of the variance here; one ratio's SE 14 %)
    assert abs(ratio.mean() - 1) < 0.05, ratio.mean()
    q_m, _ = intersection_covariance_m2(ref)
    omitted = np.einsum("nai,nij,nbj->nab", ref.film_jacobian_mm_per_m[:, 0], q_m, ref.film_jacobian_mm_per_m[:, 1])
    emp_ab = emp.reshape(n, 2, 2, n, 2, 2)[np.arange(n), 0, :, np.arange(n), 1, :]
    pred_ab = pred.reshape(n, 2, 2, n, 2, 2)[np.arange(n), 0, :, np.arange(n), 1, :]
    assert np.corrcoef(emp_ab.ravel(), (pred_ab + omitted).ravel())[0, 1] > 0.9
    full = pred.copy().reshape(n, 2, 2, n, 2, 2)
    full[np.arange(n), 0, :, np.arange(n), 1, :] += omitted
    full[np.arange(n), 1, :, np.arange(n), 0, :] += omitted.transpose(0, 2, 1)
    ev = np.linalg.eigvalsh(full.reshape(4 * n, 4 * n))
    assert np.sum(ev > 1e-10 * ev[-1]) == 3 * n + 5 and np.linalg.eigvalsh(pred)[0] > 0


def test_degenerate_input_is_refused_with_expected_found_fix():
    rng = np.random.default_rng(61)
    pos, rots, pts, pairs, ctrl = _strip(rng)
    photos = _photos(pos, rots, pts)
    models = form_models(photos, CAM, pairs)
    # control on one line: the strip's rotation about it is free
    off_line = 10 * np.abs(pts[:, 2]) + 10 * np.abs(pts[:, 1])
    along = np.array([int(np.argmin(np.abs(pts[:, 0] - x) + off_line)) for x in (0.0, 8.0, 16.0)])
    flat = pts[along] * [1.0, 0.0, 0.0] + [0.0, 0.3, 0.1]  # given coordinates exactly on one line
    with pytest.raises(AdjustmentError, match=r"equations singular .* fix: add control \(>= 3 points not on a line"):
        adjust_models(models, ControlPoints(along, flat), "A", sigma0_um=SIGMA_UM)
    two = ctrl[np.isin(ctrl, np.concatenate([m.ids for m in models]))][:2]
    with pytest.raises(AdjustmentError, match=r"at least 3 control points among the models' points .* found 2"):
        adjust_models(models, ControlPoints(two, pts[two]), "A", sigma0_um=SIGMA_UM)
    # models 0 and 2 share no photo, and without model 1 nothing joins them
    with pytest.raises(AdjustmentError, match=r"models \[1, 2\] unconnected; fix: list models that form one strip"):
        adjust_models([models[0], models[2], models[3]], ControlPoints(ctrl, pts[ctrl]), "A", sigma0_um=SIGMA_UM)
    with pytest.raises(AdjustmentError, match=r"model 1 \(photos 0, 4\) to share at least 6 measured points, found 0"):
        form_models(photos, CAM, [(0, 1), (0, 4)])
    with pytest.raises(AdjustmentError, match=r"expected approach one of .* found 'B'"):
        adjust_models(models, ControlPoints(ctrl, pts[ctrl]), "B", sigma0_um=SIGMA_UM)
    with pytest.raises(AdjustmentError, match=r"ids an \(M,\) array of unique integers"):
        PhotoObservations(np.array([1, 1]), np.zeros((2, 2)))
