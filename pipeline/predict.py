"""Predict stage: every accuracy model for every case of a config.

`predict_case` / `predict` are pure (config in, results out); `main` is the thin wrapper that writes the run
folder (comparison.csv, report.md, config.resolved.yaml, versions.json).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from . import accuracy
from .config import AXES, CaseConfig, Config, PublishedCase
from .geometry import TestObject, build_test_object, case_exposures, film_jacobian_mm_per_m, is_normal_case, stereo_view

# Methods in the order they appear in comparison.csv and the report.
METHODS = ("present", "proposed", "integration", "simulation", "covariance")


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
    points actually measured (e.g. detected on both photos) instead of every target inside both formats.
    """
    e1, e2 = case_exposures(config, case)
    view = stereo_view(obj, e1, e2)
    if measured is not None:
        visible = view.visible & measured
        view = replace(view, visible=visible, n_per_plane=np.bincount(obj.plane[visible], minlength=obj.n_planes))
    sigma_mm = config.image_sigma_mm if sigma_mm is None else sigma_mm
    c_mm = e1.c_mm
    notes: list[str] = []
    out = {m: _nan3() for m in METHODS}
    common = dict(name=case.name, camera=case.camera, n_per_plane=view.n_per_plane, published=case.published)
    pts = obj.points_m[view.visible]
    if len(pts) == 0:
        notes.append("no target is inside the format on both photos; nothing to predict")
        return CaseResult(
            sigma_mm=out, simulation_se_mm=_nan3(), single_trial_band_mm=np.full((2, 3), np.nan),
            single_trial_rms_mm=None, centre_distance_m=float("nan"), coverage_m=None, notes=tuple(notes), **common,
        )  # fmt: skip

    cov = accuracy.intersection_covariance_m2(
        [film_jacobian_mm_per_m(e1, pts), film_jacobian_mm_per_m(e2, pts)], sigma_mm
    )
    out["covariance"] = accuracy.rms_sigma_m(cov) * 1e3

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
    config: Config, workers: int | None = None, progress: Callable[[str], None] | None = None
) -> list[CaseResult]:
    """All cases of a config, in order. `progress(case_name)` is called after each case."""
    obj = build_test_object(config.test_object)
    results = []
    for i, case in enumerate(config.cases):
        results.append(predict_case(config, case, obj, case_seed(config, i), workers))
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


def main(
    config_path: str | Path,
    out_dir: str | Path | None = None,
    overwrite: bool = False,
    workers: int | None = None,
    show_progress: bool = True,
) -> Path:
    """Run the predict stage on a config file and write the run folder. Returns the folder."""
    from . import report, runfolder
    from .config import load_config

    config = load_config(config_path)
    run_dir = runfolder.prepare(out_dir, stem=f"predict-{Path(config_path).stem}", overwrite=overwrite)
    runfolder.write_inputs(run_dir, config)
    with runfolder.progress_bar("predict", total=len(config.cases), enabled=show_progress) as advance:
        results = predict(config, workers=workers, progress=advance)
    rows = comparison_rows(results)
    runfolder.write_csv(run_dir / "comparison.csv", rows)
    runfolder.write_text(run_dir / "report.md", report.predict_markdown(config, results))
    return run_dir
