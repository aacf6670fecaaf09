"""A block (a strip or ring of photos) through every adjustment of seed 002, in image mode (the detections as
measured) and over seeded comparator-mode repetitions (N(0, sigma_c) added to them), with what its statistics say:
the rows of cases/<case>/adjustment.csv, one per approach x weighting case and one for the bundle, and of
adjustment_repetitions.csv, one per repetition and adjustment (docs/adjustment.md, "The adjust stage"). Pure
numpy/scipy, no I/O.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy import stats

from ..adjustment.derived_observations import ring_models, strip_models
from ..adjustment.gross_errors import inject_gross_errors, rejection_summary, w_test_power
from ..adjustment.statistical_tests import chi2_power_variance_ratio, nested_f_test
from ..camera.model import CameraModel
from ..config_adjustment import AdjustmentConfig
from ..testfield.control import check_control_measured, control_ids, control_noise_m
from .block_realisation import BUNDLE, Judged, Measurements, adjust_realisation, block_points, shared_targets

# Nested approaches: each of these contains A (C: zero shifts; D and F: equal half rotations), so the F test of A
# inside it is exact (statistical_tests.nested_f_test). E is A by its conditions.
_CONTAINS_A = ("C", "D", "F")


@dataclass(frozen=True)
class BlockEvaluation:
    """rows: adjustment.csv (image-mode columns, then comparator_*); repetitions: adjustment_repetitions.csv;
    points: adjustment_points.csv (every adjustment's check points in image mode); realisations: the judged
    adjustments behind them, per repetition; control_ids, check_ids: the block's control and check targets;
    pairs: the models' photos."""

    rows: list[dict]
    repetitions: list[dict]
    points: list[dict]
    control_ids: np.ndarray
    check_ids: np.ndarray
    pairs: list[tuple[int, int]]
    realisations: list[list[Judged]]  # every repetition's judged adjustments (image mode first); the check points'
    # joint covariance is kept for image mode and the comparator repetitions up to the first without rejections


def model_pairs(settings: AdjustmentConfig, n_photos: int) -> list[tuple[int, int]]:
    return ring_models(n_photos) if settings.models == "ring" else strip_models(n_photos)


def _sigma0_um(meas: Measurements) -> float:
    """The a-priori sigma0 of a realisation: the quadratic mean of its film coordinates' standard deviations (um);
    the unit weight of Table 2's case 7, and the unit in which the bundle's variance factor is reported."""
    return float(np.sqrt(np.mean(np.einsum("mii->mi", meas.cov_mm2))) * 1e3)


def _seed(seed: int, *key: int) -> np.random.SeedSequence:
    return np.random.SeedSequence(seed, spawn_key=key)


def _realisation(meas: Measurements, rep: int, sigma_c_mm: float, seed: int, pairs=None) -> Measurements:
    """Repetition 0: the detections as measured; k >= 1: N(0, sigma_c) added to every film coordinate, its
    variance added to their covariance. pairs (models measured on their own): every model's rows are its two
    photos' measurements of the points they share, each with its own draw."""
    if rep == 0:
        return meas
    model = None
    if pairs is not None:
        rows, model = [], []
        for j, (a, b) in enumerate(pairs):
            at = np.flatnonzero(np.isin(meas.photo, (a, b)) & np.isin(meas.target, shared_targets(meas, a, b)))
            rows.append(at)
            model.append(np.full(len(at), j))
        meas = meas.subset(np.concatenate(rows))
        model = np.concatenate(model)
    noise = sigma_c_mm * np.random.default_rng(_seed(seed, rep)).standard_normal(meas.film_mm.shape)
    return Measurements(meas.photo, meas.target, meas.film_mm + noise, meas.cov_mm2 + sigma_c_mm**2 * np.eye(2),
                        model)  # fmt: skip


def _with_gross_errors(meas: Measurements, settings: AdjustmentConfig, rep: int, candidates: np.ndarray):
    """(measurements, injected film-coordinate indices): gross errors of size_sigma times their coordinate's sigma,
    seeded per repetition, among the candidate coordinates (2 per measurement)."""
    ge = settings.gross_errors
    if ge.count == 0:
        return meas, np.zeros(0, dtype=int)
    sigma_um = np.sqrt(np.einsum("mii->mi", meas.cov_mm2)).ravel() * 1e3
    inj = inject_gross_errors(meas.film_mm.ravel() * 1e3, sigma_um, min(ge.count, len(candidates)), ge.size_sigma,
                              np.random.default_rng(_seed(ge.seed, rep)), candidates)  # fmt: skip
    film = inj.observations_um.reshape(-1, 2) * 1e-3
    return Measurements(meas.photo, meas.target, film, meas.cov_mm2, meas.model), inj.indices


def _control_given_m(truth_m: np.ndarray, ids: np.ndarray, settings: AdjustmentConfig, rep: int) -> np.ndarray:
    """The control's given coordinates: true, plus survey noise N(0, control_sigma_mm) drawn anew per repetition
    (repetition 0 with control_noise_seed itself, as the orient stage draws it)."""
    sigma_m = settings.control_sigma_mm * 1e-3
    if sigma_m == 0:
        return truth_m[ids]
    seed = settings.control_noise_seed if rep == 0 else _seed(settings.control_noise_seed, rep)
    return truth_m[ids] + control_noise_m(len(truth_m), sigma_m, seed)[ids]


def _candidates(meas: Measurements, cameras, pairs, ctrl, settings, truth_m) -> tuple[np.ndarray, np.ndarray]:
    """(film-coordinate indices where gross errors may go, every coordinate's redundancy number r_i in the clean
    image-mode bundle): all coordinates, or those with r_i >= gross_errors.min_redundancy (where the w-test can
    find them). r_i gives each injected error's chance to be found, P(|N(size sqrt(r_i), 1)| > w_crit)."""
    n = 2 * len(meas.target)
    if settings.gross_errors.count == 0:
        return np.arange(n), np.full(n, np.nan)
    probe = settings.model_copy(update={"approaches": ("A",), "weightings": (7,), "bundle": True})
    _, bundle = adjust_realisation(meas, cameras, pairs, ctrl, _control_given_m(truth_m, ctrl, settings, 0), probe,
                                   _sigma0_um(meas), truth_m, np.random.default_rng(0))  # fmt: skip
    r = bundle.whitened_residuals()[1][:n]
    return np.flatnonzero(r >= settings.gross_errors.min_redundancy), r


def evaluate_block(meas: Measurements, cameras: Sequence[CameraModel], truth_m: np.ndarray,
                   settings: AdjustmentConfig, comparator_sigma_um: float, seed: int,
                   progress: Callable[[int, int], None] | None = None) -> BlockEvaluation:  # fmt: skip
    """meas: every photo's detections (repetition 0); cameras: one per photo; truth_m (T, 3) every target's true
    coordinates by id. progress(done, total) after each repetition."""
    n_photos = len(cameras)
    pairs = model_pairs(settings, n_photos)
    points = block_points(meas, pairs)
    meas = meas.subset(np.isin(meas.target, points))
    chosen = control_ids(settings.control, points, truth_m[points])
    mask = check_control_measured(
        chosen,
        points,
        truth_m[points],
        "adjustment control (among the block points, each measured on both photos of a model)",
    )
    ctrl, check = points[mask], points[~mask]
    candidates, redundancy = _candidates(meas, cameras, pairs, ctrl, settings, truth_m)
    total = 1 + settings.repetitions
    per_rep: list[list[Judged]] = []
    injected: list[np.ndarray] = []
    clean_kept = False
    independent = pairs if settings.model_measurements == "independent" else None
    for rep in range(total):
        real = _realisation(meas, rep, comparator_sigma_um * 1e-3, seed, independent)
        real, inj = _with_gross_errors(real, settings, rep, candidates)
        judged, _ = adjust_realisation(real, cameras, pairs, ctrl, _control_given_m(truth_m, ctrl, settings, rep),
                                       settings, _sigma0_um(real), truth_m,
                                       np.random.default_rng(_seed(seed, rep, 1)), diagnostics=rep == 0)  # fmt: skip
        # the joint covariance is (3n)^2 per adjustment: kept for image mode's Table 11 and for the comparator
        # repetitions up to the first whose bundle rejected nothing (their common geometry), dropped after
        if rep >= 1 and clean_kept:
            judged = [replace(j, check_cov_mm2=np.zeros((0, 0))) for j in judged]
        clean_kept = clean_kept or (rep >= 1 and all(j.n_rejected == 0 for j in judged if j.approach == BUNDLE))
        per_rep.append(judged)
        injected.append(inj)
        if progress is not None:
            progress(rep + 1, total)
    expected = _expected_found_rate(injected, redundancy, settings)
    rows = [_row(k, per_rep, injected, settings, comparator_sigma_um, expected) for k in range(len(per_rep[0]))]
    reps = [_repetition_row(rep, j) for rep, judged in enumerate(per_rep) for j in judged]
    return BlockEvaluation(rows, reps, _point_rows(per_rep[0], truth_m), ctrl, check, pairs, per_rep)


def _expected_found_rate(injected: list[np.ndarray], redundancy: np.ndarray, settings: AdjustmentConfig) -> float:
    """The w-test's mean power at the injected errors, sum_i P(|N(size sqrt(r_i), 1)| > w_crit) / n, with each
    coordinate's redundancy number from the clean bundle (gross_errors.w_test_power)."""
    idx = np.concatenate(injected) if injected else np.zeros(0, dtype=int)
    if idx.size == 0:
        return float("nan")
    delta = settings.gross_errors.size_sigma * np.sqrt(np.clip(redundancy[idx], 0.0, 1.0))
    return float(np.mean(w_test_power(delta, settings.w_test_alpha)))


def _point_rows(judged: list[Judged], truth_m: np.ndarray) -> list[dict]:
    """Per adjustment and check point (image mode): the true point, its error and its a-priori sigma (X, Y, Z)."""
    rows = []
    for j in (x for x in judged if not x.error):
        sigma_mm = np.sqrt(j.check_var_mm2)
        for k, t in enumerate(j.check_ids):
            row: dict[str, object] = {"approach": j.approach, "weighting": j.weighting, "target_id": int(t)}
            row.update({f"{a}_m": float(truth_m[t, i]) for i, a in enumerate("XYZ")})
            for a, u in zip("XYZ", (0, 2, 1)):  # U, V, W = X, Z, Y
                row[f"error_{a}_mm"] = float(j.check_errors_mm[k, u])
            for a, u in zip("XYZ", (0, 2, 1)):
                row[f"sigma_{a}_mm"] = float(sigma_mm[k, u])
            rows.append(row)
    return rows


def _uvw_row(j: Judged) -> dict:
    """Eq. 17's S and the check points' RMSE per axis."""
    eq17 = j.eq17()
    rmse = np.sqrt(np.mean(j.check_errors_mm**2, axis=0))  # U, V, W = X, Z, Y
    return {"S_U_mm": eq17.S_U_mm, "S_V_mm": eq17.S_V_mm, "S_W_mm": eq17.S_W_mm, "S_P_mm": eq17.S_P_mm,
            "check_rmse_X_mm": rmse[0], "check_rmse_Y_mm": rmse[2], "check_rmse_Z_mm": rmse[1]}  # fmt: skip


def _vs_bundle(j: Judged, bundle: Judged | None) -> tuple[float, float]:
    """(largest, RMS) |X_j - X_bundle| / sigma_bundle over the check points' coordinates."""
    if bundle is None or j is bundle:
        return float("nan"), float("nan")
    _, ij, ib = np.intersect1d(j.check_ids, bundle.check_ids, return_indices=True)
    z = (j.points_m[ij] - bundle.points_m[ib])[:, [0, 2, 1]] * 1e3 / np.sqrt(bundle.check_var_mm2[ib])
    return float(np.abs(z).max()), float(np.sqrt(np.mean(z**2)))


def _binomial_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Clopper-Pearson interval of a rate k / n."""
    a = (1 - level) / 2
    lo = stats.beta.ppf(a, k, n - k + 1) if k > 0 else 0.0
    hi = stats.beta.ppf(1 - a, k + 1, n - k) if k < n else 1.0
    return float(lo), float(hi)


def _row(k: int, per_rep: list[list[Judged]], injected, settings: AdjustmentConfig, sigma_c_um: float,
         expected_found: float) -> dict:  # fmt: skip
    j = per_rep[0][k]
    if j.error:
        return {"approach": j.approach, "weighting": j.weighting, "error": j.error}
    by_key = {(x.approach, x.weighting): x for x in per_rep[0] if not x.error}
    bundle = by_key.get((BUNDLE, "observed"))
    row: dict[str, object] = {"approach": j.approach, "weighting": j.weighting, "sigma0_sq_um2": j.sigma0_sq_um2,
                              "sigma0_sq_prior_um2": j.sigma0_sq_um2_prior, "dof": j.dof, "chi2_lo_um2": j.chi2_lo_um2,
                              "chi2_hi_um2": j.chi2_hi_um2, "chi2_p": j.chi2_p, "chi2_accepted": int(j.accepted),
                              "chi2_power": float(chi2_power_variance_ratio(j.dof, settings.power_variance_ratio,
                                                                            settings.alpha)),
                              "n_observations": j.n_observations, "n_rejected": j.n_rejected,
                              "sigma0_sq_after_rejection_um2": j.sigma0_sq_after_um2,
                              "dof_after_rejection": j.dof_after, "dof_derived": j.dof_derived,
                              "chi2_derived_p": j.chi2_derived_p,
                              "chi2_derived_accepted": int(j.accepted_derived(settings.alpha))}  # fmt: skip
    row.update(_uvw_row(j))
    for axis, r in j.table11().items():
        row.update({f"check_ratio_{axis}": r.ratio, f"check_ratio_{axis}_lo": r.lo, f"check_ratio_{axis}_hi": r.hi})
    row.update({"n_check": len(j.check_ids), "iterations": j.iterations, "normality_p": j.normality_p})
    a = by_key.get(("A", j.weighting))
    if j.approach in _CONTAINS_A and a is not None and a.dof > j.dof:
        f = nested_f_test(a.quadratic_form, a.dof, j.quadratic_form, j.dof, settings.alpha)
        row.update({"f_vs_A": f.statistic, "f_vs_A_p": f.p})
    if j.approach == "D" and a is not None:
        row["d_le_a"] = int(j.sigma0_sq_um2 <= a.sigma0_sq_um2)
    row["vs_bundle_max_z"], row["vs_bundle_rms_z"] = _vs_bundle(j, bundle)
    if j.approach == BUNDLE and settings.gross_errors.count > 0:
        summaries = [rejection_summary(r[k].n_observations, r[k].rejected, inj).as_row()
                     for r, inj in zip(per_rep, injected)]  # fmt: skip
        total = {key: sum(s[key] for s in summaries) for key in summaries[0]}
        row.update({f"table6_{key.removeprefix('n_')}": v for key, v in total.items()})
        good = total["n_observations"] - total["n_injected"]
        row["table6_found_rate"] = total["n_injected_rejected"] / max(total["n_injected"], 1)
        row["table6_expected_found_rate"] = expected_found
        row["table6_false_rate"] = total["n_false_rejections"] / max(good, 1)
    if len(per_rep) > 1:
        row.update(_comparator_columns(k, per_rep[1:], sigma_c_um, settings.alpha))
    return row


def _comparator_columns(k: int, reps: list[list[Judged]], sigma_c_um: float, alpha: float) -> dict:
    """Over the comparator repetitions: the chi-square test's acceptance rate with its Clopper-Pearson interval,
    the mean variance ratio, and the check points' pooled RMSE / S per axis with the interval its repetitions'
    own scatter gives (t on the mean of RMSE^2 / S^2, which is 1 when eq. 17's S is right: the repetitions are
    independent, while the check points of one repetition share its orientation errors)."""
    js = [r[k] for r in reps if not r[k].error]
    n = len(js)
    if n == 0:
        return {"comparator_repetitions": 0, "comparator_sigma_um": sigma_c_um}
    accepted = sum(j.accepted for j in js)
    lo, hi = _binomial_interval(accepted, n)
    accepted_derived = sum(j.accepted_derived(alpha) for j in js)
    lo_d, hi_d = _binomial_interval(accepted_derived, n)
    out: dict[str, object] = {"comparator_repetitions": n, "comparator_sigma_um": sigma_c_um,
                              "comparator_accept_rate": accepted / n, "comparator_accept_lo": lo,
                              "comparator_accept_hi": hi,
                              "comparator_variance_ratio": float(np.mean([j.sigma0_sq_um2 / j.sigma0_sq_um2_prior
                                                                          for j in js])),
                              "comparator_n_rejected_mean": float(np.mean([j.n_rejected for j in js])),
                              "comparator_accept_derived_rate": accepted_derived / n,
                              "comparator_accept_derived_lo": lo_d, "comparator_accept_derived_hi": hi_d}  # fmt: skip
    t = stats.t.ppf(0.975, n - 1) if n > 1 else float("nan")
    for axis, cols in (("U", [0]), ("V", [1]), ("W", [2]), ("P", [0, 1])):
        r2 = np.array([np.sum(j.check_errors_mm[:, cols] ** 2) / np.sum(j.check_var_mm2[:, cols]) for j in js])
        half = t * r2.std(ddof=1) / np.sqrt(n) if n > 1 else float("nan")
        out[f"comparator_check_ratio_{axis}"] = float(np.sqrt(r2.mean()))
        out[f"comparator_check_ratio_{axis}_lo"] = float(np.sqrt(max(1 - half, 0.0)))
        out[f"comparator_check_ratio_{axis}_hi"] = float(np.sqrt(1 + half))
    by_rep = [{(x.approach, x.weighting): x for x in r if not x.error} for r in reps if not r[k].error]
    j0 = js[0]
    if all((BUNDLE, "observed") in b for b in by_rep) and j0.approach != BUNDLE:
        z = [_vs_bundle(j, b[(BUNDLE, "observed")]) for j, b in zip(js, by_rep)]
        out["comparator_vs_bundle_max_z"] = max(m for m, _ in z)
        out["comparator_vs_bundle_rms_z"] = float(np.sqrt(np.mean([r**2 for _, r in z])))
    if j0.approach == "D" and all(("A", j0.weighting) in b for b in by_rep):
        out["comparator_d_le_a_rate"] = float(np.mean([j.sigma0_sq_um2 <= b[("A", j0.weighting)].sigma0_sq_um2
                                                       for j, b in zip(js, by_rep)]))  # fmt: skip
    return out


def _repetition_row(rep: int, j: Judged) -> dict:
    if j.error:
        return {"repetition": rep, "mode": "image" if rep == 0 else "comparator", "approach": j.approach,
                "weighting": j.weighting, "error": j.error}  # fmt: skip
    row: dict[str, object] = {"repetition": rep, "mode": "image" if rep == 0 else "comparator",
                              "approach": j.approach, "weighting": j.weighting, "sigma0_sq_um2": j.sigma0_sq_um2,
                              "sigma0_sq_prior_um2": j.sigma0_sq_um2_prior, "dof": j.dof, "chi2_p": j.chi2_p,
                              "chi2_accepted": int(j.accepted), "n_rejected": j.n_rejected,
                              "iterations": j.iterations}  # fmt: skip
    row.update(_uvw_row(j))
    return row
