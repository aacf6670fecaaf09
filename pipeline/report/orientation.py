"""The report of orientation from the photos: comparison.csv columns, the report.md section and the figure of a
case's check points (stages/orient.py left them in the run folder; docs/orientation.md)."""

from __future__ import annotations

import numpy as np

from ..accuracy.hallert import height_mean_error_m, plan_mean_error_m
from ..compare.orientation import CheckStatistic, ComparatorCheck, OrientationSummary
from . import figures

_GRID = 60  # contour grid points per axis
_PAD = 0.05  # the contour map reaches this fraction of the measured extent beyond it


def _statistic_columns(prefix: str, s: CheckStatistic) -> dict[str, object]:
    return {f"{prefix}": s.ratio, f"{prefix}_lo": s.lo, f"{prefix}_hi": s.hi, f"{prefix}_p": s.p, f"{prefix}_nu": s.nu}


def _check_columns(prefix: str, s: OrientationSummary | ComparatorCheck) -> dict[str, object]:
    """The check-point columns of one mode (prefix `check` for image mode, `comparator_check`): measured and
    predicted RMS, ratio with interval against the rigorous prediction and Hallert's, and the joint verdict."""
    row: dict[str, object] = {}
    for q in ("plan", "height"):
        rig, hal = getattr(s, f"rigorous_{q}"), getattr(s, f"hallert_{q}")
        row[f"{prefix}_measured_{q}_mm"] = rig.measured_mm
        row[f"{prefix}_rigorous_{q}_mm"] = rig.predicted_mm
        row.update(_statistic_columns(f"{prefix}_ratio_rigorous_{q}", rig))
        row[f"{prefix}_hallert_measured_{q}_mm"] = hal.measured_mm
        row[f"{prefix}_hallert_{q}_mm"] = hal.predicted_mm
        row.update(_statistic_columns(f"{prefix}_ratio_hallert_{q}", hal))
    row[f"{prefix}_p_joint"] = s.rigorous_p_joint
    row[f"{prefix}_verdict"] = s.rigorous_verdict
    return row


def orientation_columns(s: OrientationSummary) -> dict[str, object]:
    """comparison.csv columns of a case oriented from its photos (plan = object X, Z per coordinate; height =
    depth Y; RMS over the check points)."""
    row: dict[str, object] = {
        "orientation_n_control": s.n_control,
        "orientation_n_check": s.n_check,
        "orientation_relative_sigma0": s.relative_sigma0,
        "orientation_similarity_sigma0": s.similarity_sigma0,
        "orientation_scale_m": s.scale_m,
        "mu_plan_mm": s.mu_plan_mm,
        "mu_height_mm": s.mu_height_mm,
        "pointing_plan_mm": s.pointing_plan_mm,
        "pointing_height_mm": s.pointing_height_mm,
    }
    row.update(_check_columns("check", s))
    if s.comparator is not None:
        row["comparator_check_repetitions"] = s.comparator.repetitions
        row.update(_check_columns("comparator_check", s.comparator))
    return row


def _g(v: float) -> str:
    """4 significant digits: check-point errors range from micrometres to millimetres between layouts."""
    return f"{v:.4g}"


def _pair(a: CheckStatistic, b: CheckStatistic, attr: str) -> str:
    return f"{_g(getattr(a, attr))} / {_g(getattr(b, attr))}"


def _interval(a: CheckStatistic, b: CheckStatistic) -> str:
    return f"{a.lo:.2f}–{a.hi:.2f} / {b.lo:.2f}–{b.hi:.2f}"


def orientation_markdown(outcomes) -> list[str]:
    """The report.md section for the cases oriented from their photos (none: nothing)."""
    rows = [o for o in outcomes if o.orientation is not None]
    if not rows:
        return []
    out = [
        "## Orientation from the photographs",
        "",
        "Relative orientation of each pair from its first repetition's detections (coplanarity, weighted by the "
        "detector's covariances), absolute orientation by the 7-parameter similarity to the control points (their "
        "coordinates with N(0, control σ) noise), every other measured target a check point. Plan = object X and "
        "Z (per coordinate), height = depth Y. Measured = RMS of object − true over the check points (one "
        "realisation). Rigorous = the covariance propagated from the film covariances through the relative "
        "orientation, the model and the similarity, with the control σ; 95 % interval from χ²_ν, ν = (tr C)² / "
        "tr(C²) of the check points' joint covariance C (they share the orientation's error, so ν is small). "
        "Hallert = his separate plan and height adjustments of the oriented model on the same control, "
        "m = μ √(1/n + S²/[ss] + k) and μ √(Q_v + k), k = i²/μ², i the point's own pointing error; interval "
        "F(ν, ν_μ), his μ estimated (docs/orientation.md).",
        "",
        "| case | control / check | σ0 relative / similarity | base (m) | measured plan / height (mm) | rigorous "
        "plan / height (mm) | measured / rigorous | 95 % interval | ν | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for o in rows:
        s = o.orientation.summary
        p, h = s.rigorous_plan, s.rigorous_height
        out.append(
            f"| {o.name} | {s.n_control} / {s.n_check} | {s.relative_sigma0:.3f} / {s.similarity_sigma0:.3f} | "
            f"{s.scale_m:.4f} | {_pair(p, h, 'measured_mm')} | {_pair(p, h, 'predicted_mm')} | "
            f"{_pair(p, h, 'ratio')} | {_interval(p, h)} | {p.nu:.1f} / {h.nu:.1f} | {s.rigorous_verdict} |"
        )
    out += [
        "",
        "| case | μ plan / height (mm) | i plan / height (mm) | measured plan / height (mm) | Hallert m plan / "
        "height (mm) | measured / Hallert | 95 % interval | inside |",
        "|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for o in rows:
        s = o.orientation.summary
        p, h = s.hallert_plan, s.hallert_height
        inside = " / ".join("yes" if x.inside else "no" for x in (p, h))
        out.append(
            f"| {o.name} | {_g(s.mu_plan_mm)} / {_g(s.mu_height_mm)} | {_g(s.pointing_plan_mm)} / "
            f"{_g(s.pointing_height_mm)} | {_pair(p, h, 'measured_mm')} | {_pair(p, h, 'predicted_mm')} | "
            f"{_pair(p, h, 'ratio')} | {_interval(p, h)} | {inside} |"
        )
    comparators = [o for o in rows if o.orientation.summary.comparator is not None]
    if comparators:
        out += [
            "",
            "Comparator mode: the pair oriented again from each comparator draw (the detected film coordinates plus "
            "N(0, comparator σ), the draws of the known-orientation comparator), each with its own draw of the "
            "control's noise; the draws' sums of squares pooled, ν summed.",
            "",
            "| case | draws × σ (µm) | measured plan / height (mm) | measured / rigorous | 95 % interval | "
            "measured / Hallert | 95 % interval | verdict (rigorous) |",
            "|---|---|---|---|---|---|---|---|",
        ]  # fmt: skip
        for o in comparators:
            c = o.orientation.summary.comparator
            p, h, hp, hh = c.rigorous_plan, c.rigorous_height, c.hallert_plan, c.hallert_height
            out.append(
                f"| {o.name} | {c.repetitions} × {c.sigma_um:g} | {_pair(p, h, 'measured_mm')} | "
                f"{_pair(p, h, 'ratio')} | {_interval(p, h)} | {_pair(hp, hh, 'ratio')} | {_interval(hp, hh)} | "
                f"{c.rigorous_verdict} |"
            )
    out.append("")
    return out


def orientation_figure(oriented, title: str) -> bytes:
    """PNG: Hallert's predicted m in plan and in height over the model (object X, Z), with the check points'
    measured errors on it (oriented: stages/orient.OrientedCase). The contours use the check points' RMS
    pointing error for i, one k for the whole map."""
    pts, s = oriented.points, oriented.summary
    control = pts["role"] == "control"
    check = oriented.check
    xz = np.column_stack([pts["X_m"], pts["Z_m"]])
    given = np.column_stack([pts["control_X_m"], pts["control_Z_m"]])[control]
    lo, hi = xz.min(axis=0), xz.max(axis=0)
    pad = _PAD * np.maximum(hi - lo, 1e-9)
    gx, gz = np.meshgrid(np.linspace(lo[0] - pad[0], hi[0] + pad[0], _GRID),
                         np.linspace(lo[1] - pad[1], hi[1] + pad[1], _GRID))  # fmt: skip
    grid = np.column_stack([gx.ravel(), gz.ravel()])
    m_plan = plan_mean_error_m(given, grid, s.mu_plan_mm, s.pointing_plan_mm).reshape(gx.shape)
    m_height = height_mean_error_m(given, grid, s.mu_height_mm, s.pointing_height_mm).reshape(gx.shape)
    errors = np.column_stack([pts["error_X_mm"], pts["error_Y_mm"], pts["error_Z_mm"]])
    return figures.orientation_map(gx, gz, m_plan, m_height, xz[control], xz[check], errors[check], title)
