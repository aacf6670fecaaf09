"""A block of photos through every adjustment of seed 002 and its statistics (compare/block_evaluation.py), on
synthetic measurements (true projections plus seeded noise, no renders): a tilted strip of 5 along X and a
convergent ring of 6 aimed at the field's centre. Noise-free recovery; the bundle's chi-square test, variance
factor and Table 11 ratio calibrated over comparator repetitions; the check points' joint covariance against
their scatter; D absorbing projector turns that A cannot; injected 6 sigma errors found at the w-test's predicted
rate; an approach that cannot be adjusted reported alone. Every Monte Carlo tolerance is 3 of its own SEs."""

import numpy as np
import pytest

from pipeline.adjustment.gross_errors import w_critical_value
from pipeline.camera.frames import cam_from_object
from pipeline.camera.model import CameraModel
from pipeline.compare.block_evaluation import evaluate_block
from pipeline.compare.block_realisation import BUNDLE, Measurements
from pipeline.config_adjustment import AdjustmentConfig

CAMERA = CameraModel(principal_distance_mm=28.0, pixel_pitch_mm=0.006, width_px=6000, height_px=4000, name="28")
SIGMA_MM = 0.3e-3  # the "detector's" film sigma, 0.3 um
COMPARATOR_UM = 1.0


def _grid() -> np.ndarray:
    """(T, 3) targets: two planes (Y = 0 and 1.5 m) of 10 x 4, X 0..13.5 m, Z 0..3 m, ids plane by plane."""
    x, z = np.meshgrid(np.arange(0.0, 14.0, 1.5), np.linspace(0, 3, 4))
    plane = np.column_stack([x.ravel(), np.zeros(x.size), z.ravel()])
    return np.concatenate([plane, plane + [0.0, 1.5, 0.0]])


def _aim(position_m, target_m, kappa_deg=0.0) -> np.ndarray:
    """cam_from_object looking from position_m at target_m (y_c from the scene back to the camera)."""
    back = (position_m - target_m) / np.linalg.norm(position_m - target_m)
    right = np.cross(back, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    r = np.stack([right, back, np.cross(right, back)])
    return cam_from_object((0.0, 0.0, kappa_deg)) @ r


def _layout(kind: str):
    """(cam_from_object (K, 3, 3), positions (K, 3)): the strip of configs/strip.yaml (2.5 m bases at 10 m, tilts
    of a degree) or a ring of 6 on a 3 m circle parallel to the field, aimed at its centre."""
    if kind == "strip":
        pos = np.array([[1.5 + 2.5 * k, 10.0 + 0.1 * (-1) ** k, 1.5] for k in range(5)])
        rot = np.stack([cam_from_object(a) for a in ([1, -1.5, 2], [-0.5, 1, -1], [0.8, 0.5, 1.5], [-1.2, -0.8, -2],
                                                     [0.4, 1.2, 0.5])])  # fmt: skip
        return rot, pos
    centre = np.array([6.5, 0.75, 1.5])
    th = np.radians(60.0 * np.arange(6))
    pos = np.column_stack([6.5 + 3 * np.cos(th), np.full(6, 10.0), 1.5 + 3 * np.sin(th)])
    return np.stack([_aim(p, centre, k) for p, k in zip(pos, (0, 4, -3, 2, -5, 3))]), pos


def _measure(kind: str, sigma_mm: float = SIGMA_MM, seed: int = 1) -> Measurements:
    """Every target inside each photo's format: ideal film coordinates plus N(0, sigma), covariance sigma^2."""
    rot, pos = _layout(kind)
    pts = _grid()
    rng = np.random.default_rng(seed)
    photo, target, film = [], [], []
    for k, (r, c) in enumerate(zip(rot, pos)):
        f, depth = CAMERA.film_from_camera((pts - c) @ r.T)
        ok = (depth > 0) & np.all(np.abs(f) < np.array(CAMERA.format_mm) / 2 - 0.5, axis=1)
        photo.append(np.full(ok.sum(), k))
        target.append(np.flatnonzero(ok))
        film.append(f[ok] + rng.normal(0.0, sigma_mm, (ok.sum(), 2)))
    m = sum(len(t) for t in target)
    cov = np.tile(np.eye(2) * max(sigma_mm, 1e-9) ** 2, (m, 1, 1))
    return Measurements(np.concatenate(photo), np.concatenate(target), np.concatenate(film), cov)


def _settings(kind: str, **changes) -> AdjustmentConfig:
    base = {"models": kind, "control": {"pattern": "spread8"}, "repetitions": 0}
    return AdjustmentConfig(**(base | changes))


def _rows(ev) -> dict:
    return {(r["approach"], r["weighting"]): r for r in ev.rows}


@pytest.mark.parametrize("kind", ["strip", "ring"])
def test_noise_free_blocks_recover_the_truth_in_every_approach_and_the_bundle(kind):
    ev = evaluate_block(
        _measure(kind, sigma_mm=0.0),
        [CAMERA] * len(_layout(kind)[1]),
        _grid(),
        _settings(kind, approaches=("A", "C", "D", "E", "F"), weightings=(7, 1)),
        COMPARATOR_UM,
        1,
    )
    assert len(ev.check_ids) > 25 and len(ev.control_ids) == 8
    for judged in ev.realisations[0]:
        assert not judged.error, judged.error
        assert np.abs(judged.check_errors_mm).max() < 1e-6, (judged.approach, judged.weighting)


@pytest.mark.parametrize("kind", ["strip", "ring"])
def test_the_bundle_is_calibrated_over_comparator_repetitions_and_the_check_points_share_their_errors(kind):
    """Over R = 40 seeded comparator repetitions: the bundle's mean sigma0_hat^2 / sigma0^2 (the global test's, before
    data snooping) is 1 within 3 SE (SE sqrt(2 / (df R))), its chi-square test accepts in 95 % of them (3 SE),
    Table 11's RMSE^2 / S^2 has mean 1 (3 SE of its repetitions), and the joint covariance predicts the variance
    of the check points' mean error per axis (3 SE: sqrt(2 / R)); the diagonal alone would predict far less."""
    reps = 40
    ev = evaluate_block(
        _measure(kind),
        [CAMERA] * len(_layout(kind)[1]),
        _grid(),
        _settings(kind, approaches=("A",), weightings=(7,), repetitions=reps),
        COMPARATOR_UM,
        7,
    )
    bundles = [next(j for j in r if j.approach == BUNDLE) for r in ev.realisations[1:]]
    ratio = np.array([b.sigma0_sq_um2 / b.sigma0_sq_um2_prior for b in bundles])
    dof = bundles[0].dof
    assert abs(ratio.mean() - 1) < 3 * np.sqrt(2 / (dof * reps))
    accepted = np.mean([b.accepted for b in bundles])
    assert accepted >= 0.95 - 3 * np.sqrt(0.95 * 0.05 / reps)
    row = _rows(ev)[(BUNDLE, "observed")]
    assert row["comparator_accept_rate"] == accepted and row["comparator_repetitions"] == reps
    r2 = np.array([np.sum(b.check_errors_mm**2, axis=0) / np.sum(b.check_var_mm2, axis=0) for b in bundles])
    assert np.all(np.abs(r2.mean(axis=0) - 1) < 3 * r2.std(axis=0, ddof=1) / np.sqrt(reps))
    n = len(bundles[0].check_ids)
    # the repetitions whose snooping rejected nothing share one geometry, and with it one covariance (a rejected
    # ray of a two-photo point weakens that point: its error and its sigma grow together)
    clean = [b for b in bundles if b.n_rejected == 0]
    ref = next(b for b in clean if b.check_cov_mm2.size)
    assert len(clean) >= 0.5 * reps
    means = np.array([b.check_errors_mm.mean(axis=0) for b in clean])  # (R', 3) U, V, W
    for axis in range(3):
        sel = 3 * np.arange(n) + axis
        joint = ref.check_cov_mm2[np.ix_(sel, sel)].sum() / n**2
        diagonal = ref.check_var_mm2[:, axis].sum() / n**2
        assert abs(np.mean(means[:, axis] ** 2) / joint - 1) < 3 * np.sqrt(2 / len(clean))
        assert diagonal < 0.5 * joint  # the correlation is what the joint covariance adds


@pytest.mark.parametrize("kind", ["strip", "ring"])
def test_d_takes_up_projector_turns_that_a_cannot(kind):
    """Each model's projectors turned by their own 1 mrad (the seed's disagreeing half-photos, Table 4B): D's
    half-photo rotations absorb it, A's one rotation per photo cannot (Table 4C: D far below A). Without turns D
    gains nothing over A's residual sum beyond its df (docs/adjustment.md)."""
    meas, cams = _measure(kind), [CAMERA] * len(_layout(kind)[1])
    turned = _rows(
        evaluate_block(
            meas,
            cams,
            _grid(),
            _settings(kind, approaches=("A", "D"), weightings=(7,), projector_sigma_mrad=1.0),
            COMPARATOR_UM,
            3,
        )
    )
    a, d = turned[("A", "case7")], turned[("D", "case7")]
    assert d["d_le_a"] == 1 and d["sigma0_sq_um2"] < 0.1 * a["sigma0_sq_um2"]
    own = _rows(evaluate_block(meas, cams, _grid(), _settings(kind, approaches=("A", "D"), weightings=(7,)),
                               COMPARATOR_UM, 3))  # fmt: skip
    a0, d0 = own[("A", "case7")], own[("D", "case7")]
    assert d0["sigma0_sq_um2"] * d0["dof"] <= a0["sigma0_sq_um2"] * a0["dof"] * (1 + 1e-9)  # nested: never larger
    assert abs(d["sigma0_sq_um2"] / d0["sigma0_sq_um2"] - 1) < 0.05  # D unmoved by the turns


def test_injected_six_sigma_errors_are_found_at_the_w_tests_predicted_rate():
    """4 errors of 6 sigma per repetition (31 realisations) among the coordinates whose redundancy number is
    >= 0.68 (where P(|N(6 sqrt(r), 1)| > 3.29) >= 95 %): data snooping in the bundle finds >= 95 % of them, at its
    predicted rate within 3 SE, and rejects <= 1 % of the good observations (alpha0 = 0.001 each)."""
    reps = 30
    settings = _settings("ring", approaches=("A",), weightings=(7,), repetitions=reps,
                         gross_errors={"count": 4, "size_sigma": 6.0, "min_redundancy": 0.68, "seed": 5})  # fmt: skip
    row = _rows(evaluate_block(_measure("ring"), [CAMERA] * 6, _grid(), settings, COMPARATOR_UM, 11))[
        (BUNDLE, "observed")
    ]
    n = row["table6_injected"]
    assert n == 4 * (reps + 1)
    found, expected = row["table6_found_rate"], row["table6_expected_found_rate"]
    assert found >= 0.95 and expected >= 0.95
    assert abs(found - expected) < 3 * np.sqrt(expected * (1 - expected) / n) + 1 / n
    assert row["table6_false_rate"] <= 0.01
    good = row["table6_observations"] - n
    assert row["table6_false_rejections"] <= good * 0.001 + 3 * np.sqrt(good * 0.001)  # alpha0 per observation
    assert w_critical_value(0.001) == pytest.approx(3.29, abs=0.005)


def test_an_approach_that_cannot_be_adjusted_is_reported_and_the_others_go_on(monkeypatch):
    """An approach whose normal equations are singular (C's shifts where the block cannot tell them from the
    photos' shifts: seen on a 3-photo strip of 10 points per model) fails alone: its row carries the reason and no
    figures, A and the bundle are adjusted. The failure is forced here, so that the test does not hang on a
    geometry."""
    from pipeline.compare import block_realisation
    from pipeline.errors import AdjustmentError

    real = block_realisation.adjust_models

    def singular_c(models, control, approach, *args, **kwargs):
        if approach == "C":
            raise AdjustmentError("adjust_models: expected the unknowns determined, found them singular")
        return real(models, control, approach, *args, **kwargs)

    monkeypatch.setattr(block_realisation, "adjust_models", singular_c)
    ev = evaluate_block(
        _measure("strip"),
        [CAMERA] * 5,
        _grid(),
        _settings("strip", approaches=("C", "A"), weightings=(7,), repetitions=2),
        COMPARATOR_UM,
        1,
    )
    rows = _rows(ev)
    assert "singular" in rows[("C", "case7")]["error"] and "sigma0_sq_um2" not in rows[("C", "case7")]
    assert rows[("A", "case7")]["dof"] > 0 and rows[(BUNDLE, "observed")]["dof"] > 0
    assert rows[("A", "case7")]["comparator_repetitions"] == 2
    assert all(r["error"] for r in ev.repetitions if r["approach"] == "C")


def test_models_measured_on_their_own_have_the_covariance_their_errors_show():
    """A photo's detections in both its models count every shared measurement twice, and the models' adjustment
    then understates its check-point errors; with each model measured on its own (its own comparator draw, as a
    stereoplotter measures each model) D's a-priori covariance is right: mean RMSE^2 / S^2 is 1 within 3 SE of the
    repetitions, where the shared measurements give more than 1 + 3 SE on some axis (measured 1.27 / 1.66 / 1.68).
    Measured on their own, D's global test at unit weight is a chi-square with df - sum_j (N_j - 5) (each model's
    derived coordinates are its measured ones projected onto its coplanarity: 3 N_j + 5 values in 4 N_j)."""
    reps, meas = 25, _measure("ring")
    r2, calibration = {}, {}
    for how in ("shared", "independent"):
        settings = _settings("ring", approaches=("D",), weightings=(7,), bundle=False, repetitions=reps,
                             model_measurements=how)  # fmt: skip
        ev = evaluate_block(meas, [CAMERA] * 6, _grid(), settings, COMPARATOR_UM, 13)
        r2[how] = np.array([np.sum(j.check_errors_mm**2, axis=0) / np.sum(j.check_var_mm2, axis=0)
                            for (j,) in ev.realisations[1:]])  # fmt: skip
        # the global test's statistic against the derived observations' own count of values
        calibration[how] = np.array([j.sigma0_sq_um2 * j.dof / j.sigma0_sq_um2_prior / j.dof_derived
                                     for (j,) in ev.realisations[1:]])  # fmt: skip
    se = {k: v.std(axis=0, ddof=1) / np.sqrt(reps) for k, v in r2.items()}
    assert np.all(np.abs(r2["independent"].mean(axis=0) - 1) < 3 * se["independent"])
    assert np.any(r2["shared"].mean(axis=0) > 1 + 3 * se["shared"])
    # measured on their own, D's chi-square at unit weight has df - sum_j (N_j - 5): mean 1 within 3 SE
    dof = ev.realisations[1][0].dof_derived
    assert abs(calibration["independent"].mean() - 1) < 3 * np.sqrt(2 / (dof * reps))
    assert calibration["shared"].mean() < 1 - 3 * np.sqrt(2 / (dof * reps))  # shared: the count is too high


def test_an_observation_whose_removal_leaves_the_adjustment_unsolvable_is_kept():
    """Data snooping once took a point's last depth-fixing ray (a point on two level photos without its second x):
    the bundle refused the singular point and the whole case failed. The rejection now keeps such an observation
    and tries the next largest: here observation 2 (score 9) cannot go, observation 5 (score 6) can."""
    from pipeline.compare.block_realisation import reject_one_at_a_time
    from pipeline.errors import AdjustmentError

    scores = np.array([0.5, 1.0, 9.0, 0.2, 0.1, 6.0, 0.3, 0.4])

    class Result:
        def __init__(self, keep):
            self.keep, self.dof = keep, 10

    def adjust(keep):
        if not keep[2]:
            raise AdjustmentError("bundle: a point block singular")
        return Result(keep)

    first, last, keep, rejected = reject_one_at_a_time(adjust, 8, lambda r: scores[r.keep], 3.29)
    assert rejected == [5] and keep[2] and not keep[5] and first.keep.all() and last.keep is keep
