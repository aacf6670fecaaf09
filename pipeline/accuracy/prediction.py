"""Predictions: every accuracy model for every case of a config. Pure (config in, results out); the predict
stage (stages/predict.py) writes them."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from ..camera.exposure import case_exposures, is_normal_case
from ..config import AXES, CaseConfig, Config, PublishedCase
from ..detect.settings import DEFAULT_SETTINGS as DETECTOR  # whose margins decide what is measurable
from ..errors import AdjustmentError, PipelineError
from ..testfield.grid import TestObject, build_test_object
from ..testfield.plates import plate_layout
from ..testfield.visibility import REASONS, StereoMeasurability, stereo_measurability, stereo_view
from . import abdel_aziz as accuracy
from .abdel_aziz import SQRT2
from .covariance import intersection_covariance_m2, rms_sigma_m

# Methods in the order they appear in comparison.csv and the report.
METHODS = ("present", "proposed", "integration", "simulation", "covariance")
# Two rays whose lines meet at an angle of sine below this do not fix a point: the normal matrix A^T A of its
# intersection has a condition number of about 4 / sine^2 (4e12 here), beyond which its inverse loses the digits
# that sigma^2 (A^T A)^-1 reports. Only a target on the line through both stations comes near it.
MIN_RAY_SINE = 1e-6


@dataclass(frozen=True)
class CaseResult:
    """Predictions for one case; every sigma in mm, (3,) arrays ordered (X, Y, Z), NaN where a model does
    not apply (the reason is in `notes`)."""

    name: str
    camera: str
    n_per_plane: np.ndarray  # (P,)
    sigma_mm: dict[str, np.ndarray]
    simulation_se_mm: np.ndarray  # (3,) Monte Carlo standard error of the simulation RMS
    single_trial_band_mm: np.ndarray  # (2, 3) 2.5 and 97.5 percentiles of the RMS of one noise draw per point
    single_trial_rms_mm: np.ndarray | None  # (T, 3), for the published-Sim test; None when not simulated
    centre_distance_m: float  # Yc of the proposed formulas (NaN when not applicable)
    coverage_m: accuracy.Coverage | None  # stereo coverage on the farthest plane, relative to station 1
    published: PublishedCase | None
    notes: tuple[str, ...] = ()
    # the proposed formulas re-evaluated with the paper's own inputs, to explain differences
    proposed_with_paper_counts_mm: np.ndarray | None = None
    proposed_with_paper_inputs_mm: np.ndarray | None = None
    # what the photographs can measure (testfield.visibility: sensor bounds, marker footprint, occlusion), the
    # set the closed loop detects; None when predicting for a given measured set
    measurable: StereoMeasurability | None = None
    measurable_covariance_mm: np.ndarray | None = None  # (3,) the rigorous prediction over the measurable set
    measurable_reasons: dict[str, np.ndarray] | None = None  # visibility.REASONS -> (P,) targets failing for it


def _nan3() -> np.ndarray:
    return np.full(3, np.nan)


def _coverage_on_plane(obj: TestObject, visible: np.ndarray, plane: int, station_m: np.ndarray):
    on = visible & (obj.plane == plane)
    if not on.any():
        return None
    pts = obj.points_m[on]
    return accuracy.Coverage(
        h1b_m=float(pts[:, 0].min() - station_m[0]),
        h2b_m=float(pts[:, 0].max() - station_m[0]),
        v1b_m=float(pts[:, 2].min() - station_m[2]),
        v2b_m=float(pts[:, 2].max() - station_m[2]),
    )


def check_intersections(case: CaseConfig, obj: TestObject, ids: np.ndarray, e1, e2) -> None:
    """Raise AdjustmentError naming the case and the cause when a target among `ids` (those a prediction uses)
    has its two rays on one line: it lies on the line through both stations (beyond them, or between two cameras
    facing each other), where the intersection, and with it every model's sigma, is undetermined."""
    p = obj.points_m[ids]
    u, v = p - e1.position_m, p - e2.position_m
    sine = np.linalg.norm(np.cross(u, v), axis=1) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
    bad = np.flatnonzero(~(sine >= MIN_RAY_SINE))
    if len(bad):
        k = int(ids[bad[0]])
        where = ", ".join(f"{x:g}" for x in obj.points_m[k])
        raise AdjustmentError(
            f"case {case.name!r}: expected the two rays of every target seen on both photos to meet at an angle "
            f"(sine >= {MIN_RAY_SINE:g}), found {len(bad)} target(s) on the line through both stations, e.g. "
            f"target {k} (plane {int(obj.plane[k]) + 1}, at [{where}] m, sine {sine[bad[0]]:.2g}): its intersection "
            "is undetermined (singular normal matrix); fix: move a station off that line, so that the base runs "
            "across the viewing direction (along X in the normal case)"
        )


def _rigorous_sigma_mm(case: CaseConfig, jacobians: list[np.ndarray], sigma_mm: float, what: str) -> np.ndarray:
    """(3,) RMS sigma (mm) of the least-squares intersection (covariance.py), refused when it is not finite and
    positive (a normal matrix singular to rounding: check_intersections keeps the geometry away from it)."""
    out = rms_sigma_m(intersection_covariance_m2(jacobians, sigma_mm)) * 1e3
    if not np.all(np.isfinite(out) & (out > 0)):
        raise AdjustmentError(
            f"case {case.name!r}: expected a finite, positive rigorous sigma over {what}, found {out.tolist()} mm "
            "(a normal matrix singular to rounding); fix: widen the base or bring the stations nearer the object"
        )
    return out


def predict_case(
    config: Config,
    case: CaseConfig,
    obj: TestObject,
    seed: np.random.SeedSequence,
    workers: int | None = None,
    sigma_mm: float | None = None,
    measured: np.ndarray | None = None,
) -> CaseResult:
    """Every model for one case.

    sigma_mm: image sigma (default: the config's); measured: (N,) bool over the targets, to predict for the
    points actually measured (e.g. detected on both photos) instead of the paper's covered set (every target
    centre inside both covered film areas). Without `measured`, the measurable set and its covariance
    prediction are given as well.
    """
    e1, e2 = case_exposures(config, case)
    view = stereo_view(obj, e1, e2)
    sigma_mm = config.image_sigma_mm if sigma_mm is None else sigma_mm
    extra: dict = {}
    if measured is not None:
        # the paper's coverage test is centred on the principal point: with an offset it would drop detected
        # targets near one edge, so the measured set is taken as it is
        visible = np.asarray(measured, dtype=bool)
        view = replace(view, visible=visible, n_per_plane=np.bincount(obj.plane[visible], minlength=obj.n_planes))
    else:
        meas = stereo_measurability(obj, e1, e2, plate_layout(config.test_object), DETECTOR.edge_margin_px,
                                    DETECTOR.min_marker_side_px)  # fmt: skip
        check_intersections(case, obj, np.flatnonzero(meas.measurable), e1, e2)
        mpts = obj.points_m[meas.measurable]
        mcov = np.full(3, np.nan)
        if len(mpts):
            jac = [e1.film_jacobian_mm_per_m(mpts), e2.film_jacobian_mm_per_m(mpts)]
            mcov = _rigorous_sigma_mm(case, jac, sigma_mm, "the measurable targets")
        extra = {"measurable": meas, "measurable_covariance_mm": mcov,
                 "measurable_reasons": meas.reason_counts(obj.plane, obj.n_planes)}  # fmt: skip
    c_mm = e1.c_mm
    notes: list[str] = []
    out = {m: _nan3() for m in METHODS}
    common = dict(name=case.name, camera=case.camera, n_per_plane=view.n_per_plane, published=case.published,
                  **extra)  # fmt: skip
    pts = obj.points_m[view.visible]
    if len(pts) == 0:
        notes.append("no target is inside the format on both photos; nothing to predict")
        return CaseResult(
            sigma_mm=out, simulation_se_mm=_nan3(), single_trial_band_mm=np.full((2, 3), np.nan),
            single_trial_rms_mm=None, centre_distance_m=float("nan"), coverage_m=None, notes=tuple(notes), **common,
        )  # fmt: skip

    check_intersections(case, obj, np.flatnonzero(view.visible), e1, e2)
    jac = [e1.film_jacobian_mm_per_m(pts), e2.film_jacobian_mm_per_m(pts)]
    out["covariance"] = _rigorous_sigma_mm(case, jac, sigma_mm, "the targets covered on both photos")

    if not is_normal_case(e1, e2):
        notes.append(
            "not a normal case (stations at different Y or Z, or rotated cameras): equations 1-18 and the "
            "simulation through equations 4-6 do not apply; only the rigorous covariance is given"
        )
        return CaseResult(
            sigma_mm=out, simulation_se_mm=_nan3(), single_trial_band_mm=np.full((2, 3), np.nan),
            single_trial_rms_mm=None, centre_distance_m=float("nan"), coverage_m=None, notes=tuple(notes), **common,
        )  # fmt: skip

    s1 = e1.position_m
    base_m = float(e2.position_m[0] - s1[0])
    plane_dist_m = s1[1] - obj.planes_y_m  # (P,)
    rel = np.stack([pts[:, 0] - s1[0], s1[1] - pts[:, 1], pts[:, 2] - s1[2]])  # (3, N)

    out["present"] = accuracy.present_sigma_m(float(plane_dist_m.mean()), c_mm, base_m, sigma_mm) * 1e3

    per_point = accuracy.per_point_sigma_m(rel[0], rel[1], rel[2], c_mm, base_m, sigma_mm)
    out["integration"] = accuracy.integration_sigma_m(per_point) * 1e3

    far = int(np.argmax(plane_dist_m))
    coverage = _coverage_on_plane(obj, view.visible, far, s1)
    yc = float("nan")
    pro_paper_counts = pro_paper_inputs = None
    if coverage is None:
        notes.append("no target of the farthest plane is covered: the proposed formulas need its coverage")
    else:
        pro = accuracy.proposed_sigma_m(
            coverage, plane_dist_m[far], plane_dist_m, view.n_per_plane, c_mm, base_m, sigma_mm
        )
        out["proposed"], yc = pro.sigma_m * 1e3, pro.centre_distance_m
        pub = case.published
        if pub is not None and pub.n_points is not None and sum(pub.n_points) > 0:
            counts = np.asarray(pub.n_points)
            pro_paper_counts = (
                1e3
                * accuracy.proposed_sigma_m(
                    coverage, plane_dist_m[far], plane_dist_m, counts, c_mm, base_m, sigma_mm
                ).sigma_m
            )
            pc = pub.coverage_m
            if pc is not None and None not in (pc.H1B, pc.H2B, pc.V1B, pc.V2B):
                paper_cov = accuracy.Coverage(pc.H1B, pc.H2B, pc.V1B, pc.V2B)
                pro_paper_inputs = (
                    1e3
                    * accuracy.proposed_sigma_m(
                        paper_cov, plane_dist_m[far], plane_dist_m, counts, c_mm, base_m, sigma_mm
                    ).sigma_m
                )

    sim = accuracy.simulate_normal_case(
        view.film1_mm[view.visible], view.film2_mm[view.visible], rel, base_m, c_mm, sigma_mm,
        config.simulation.trials, seed, workers,
    )  # fmt: skip
    if sim.n_nonpositive_parallax or not np.isfinite(sim.rms_m).all():
        p_min = float((view.film1_mm[view.visible, 0] - view.film2_mm[view.visible, 0]).min())
        notes.append(
            f"the image noise reaches the parallax: {sim.n_nonpositive_parallax} of the "
            f"{config.simulation.trials * len(pts)} simulated parallaxes x1 - x2 came out <= 0 (the smallest true "
            f"parallax is {p_min:.3g} mm against a noise of {SQRT2 * sigma_mm:.3g} mm), where equations 4-6 have no "
            "finite mean square; the simulation is not given (fix: a longer base or a nearer object)"
        )
        return CaseResult(
            sigma_mm=out, simulation_se_mm=_nan3(), single_trial_band_mm=np.full((2, 3), np.nan),
            single_trial_rms_mm=None, centre_distance_m=yc, coverage_m=coverage, notes=tuple(notes),
            proposed_with_paper_counts_mm=pro_paper_counts, proposed_with_paper_inputs_mm=pro_paper_inputs, **common,
        )  # fmt: skip
    out["simulation"] = sim.rms_m * 1e3
    band = np.percentile(sim.trial_rms_m, [2.5, 97.5], axis=0) * 1e3

    return CaseResult(
        sigma_mm=out,
        simulation_se_mm=sim.se_m * 1e3,
        single_trial_band_mm=band,
        single_trial_rms_mm=sim.trial_rms_m * 1e3,
        centre_distance_m=yc,
        coverage_m=coverage,
        notes=tuple(notes),
        proposed_with_paper_counts_mm=pro_paper_counts,
        proposed_with_paper_inputs_mm=pro_paper_inputs,
        **common,
    )


def case_seed(config: Config, index: int) -> np.random.SeedSequence:
    """The seed of case `index`: a child of the config seed keyed by the case's position."""
    return np.random.SeedSequence(config.simulation.seed, spawn_key=(index,))


def predict(
    config: Config, workers: int | None = None, progress: Callable[[str], None] | None = None,
    failed: dict[str, str] | None = None,
) -> list[CaseResult]:  # fmt: skip
    """All stereo cases of a config, in order (a case with an `adjustment:` block has no stereo prediction: its
    adjustments predict their own precision, stages/adjust.py). `progress(case_name)` is called after each case.
    A case that cannot be predicted (a PipelineError: its geometry is singular) raises, unless `failed` is given:
    then it is left out of the list, its "ErrorClass: message" is stored under its name, and the other cases go
    on."""
    obj = build_test_object(config.test_object)
    plate_layout(config.test_object)  # plates that overlap are the whole test object's error (a ConfigError)
    results = []
    for i, case in enumerate(config.cases):
        if case.adjustment is not None:
            if progress is not None:
                progress(case.name)
            continue
        try:
            results.append(predict_case(config, case, obj, case_seed(config, i), workers))
        except PipelineError as exc:
            if failed is None:
                raise
            failed[case.name] = f"{type(exc).__name__}: {exc}"
        if progress is not None:
            progress(case.name)
    return results


def comparison_rows(results: list[CaseResult]) -> list[dict[str, object]]:
    """One flat row per case with the comparison.csv columns (sigmas in mm)."""
    rows = []
    for r in results:
        row: dict[str, object] = {"case": r.name, "camera": r.camera}
        for k, n in enumerate(r.n_per_plane, start=1):
            row[f"n_plane{k}"] = int(n)
        for m in METHODS:
            for a, v in zip(AXES, r.sigma_mm[m]):
                row[f"{m}_{a}_mm"] = float(v)
        for a, v in zip(AXES, r.simulation_se_mm):
            row[f"simulation_se_{a}_mm"] = float(v)
        row["centre_distance_m"] = r.centre_distance_m
        pub = r.published
        if pub is not None:
            for key, vals in (("sim", pub.sim_mm), ("pro", pub.pro_mm), ("pre", pub.pre_mm)):
                for a, v in zip(AXES, vals if vals is not None else (np.nan,) * 3):
                    row[f"paper_{key}_{a}_mm"] = float(v)
            if pub.n_points is not None:
                for k, n in enumerate(pub.n_points, start=1):
                    row[f"paper_n_plane{k}"] = int(n)
        rows.append(row)
    return rows


# visibility.csv's columns, in visibility_rows' order (the header of a table with no rows)
VISIBILITY_COLUMNS = ("case", "plane", "n_covered", "n_measurable", *("n_" + r.replace(" ", "_") for r in REASONS),
                      *(f"measurable_covariance_{a}_mm" for a in AXES))  # fmt: skip


def visibility_rows(results: list[CaseResult]) -> list[dict[str, object]]:
    """visibility.csv: per case and plane the paper's covered count, the measurable count (what the closed
    loop will detect), why the others are not measurable, and the covariance prediction over the measurable
    set (on the case's first row)."""
    rows = []
    for r in results:
        if r.measurable is None:
            continue
        n_planes = len(r.n_per_plane)
        counts = r.measurable_reasons or {}
        for k in range(n_planes):
            row: dict[str, object] = {"case": r.name, "plane": k + 1, "n_covered": int(r.n_per_plane[k]),
                                      "n_measurable": int(r.measurable.n_per_plane[k])}  # fmt: skip
            for reason, c in counts.items():
                row["n_" + reason.replace(" ", "_")] = int(c[k])
            for a, v in zip(AXES, r.measurable_covariance_mm):
                row[f"measurable_covariance_{a}_mm"] = float(v) if k == 0 else ""
            rows.append(row)
    return rows
