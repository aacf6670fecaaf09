"""The report of strips and rings (stages/adjust.py left cases/<case>/adjustment.csv, adjustment_points.csv and
adjustment.json): comparison.csv columns, the report.md section with seed 002's tables recomputed (4C / 5 / 7:
sigma0_hat^2 with eq. 12A; 6: gross errors; 11: check-point RMSE / eq. 17 S), and the figure of a case's check-point
errors. Cells arrive as the CSV's text (an empty cell: does not apply)."""

from __future__ import annotations

import math

import numpy as np

from . import figures
from .markdown import significant

BUNDLE = "bundle"


def _f(row: dict, key: str) -> float:
    v = row.get(key, "")
    return float(v) if v not in ("", None) else math.nan


def _g(v: float, digits: int = 4) -> str:
    return significant(v, digits)


def _p(v: float) -> str:
    """A p-value: 2 significant digits, and "< 0.0001" below (derived observations reach 1e-50)."""
    return "–" if not math.isfinite(v) else ("< 0.0001" if v < 1e-4 else significant(v, 2))


def _rate(row: dict, key: str) -> str:
    """A comparator acceptance rate with its Clopper-Pearson interval, "–" without repetitions."""
    if row.get(f"{key}_rate", "") == "":
        return "–"
    return f"{_f(row, key + '_rate'):.0%} ({_f(row, key + '_lo'):.0%}–{_f(row, key + '_hi'):.0%})"


def _inside(v: float, lo: float, hi: float) -> bool:
    return lo < v < hi


def _ratio(row: dict, key: str) -> str:
    """ratio (lo–hi), bold when outside."""
    v, lo, hi = _f(row, key), _f(row, f"{key}_lo"), _f(row, f"{key}_hi")
    if not math.isfinite(v):
        return "–"
    text = f"{v:.3f} ({lo:.2f}–{hi:.2f})"
    return text if _inside(v, lo, hi) else f"**{text}**"


def _bundle(rows: list[dict]) -> dict | None:
    return next((r for r in rows if r["approach"] == BUNDLE), None)


def adjustment_columns(rows: list[dict], summary: dict) -> dict[str, object]:
    """comparison.csv columns of a strip or ring: its counts and the bundle's headline figures."""
    out: dict[str, object] = {
        "n_photos": summary["n_photos"],
        "adjustment_n_models": len(summary["models"]),
        "adjustment_n_control": len(summary["control_ids"]),
        "adjustment_n_check": len(summary["check_ids"]),
    }
    b = _bundle(rows)
    if b is not None:
        if b.get("error", ""):
            out["bundle_error"] = b["error"]
            return out
        out["bundle_variance_ratio"] = _f(b, "sigma0_sq_um2") / _f(b, "sigma0_sq_prior_um2")
        for key in ("dof", "chi2_p", "comparator_accept_rate", "check_ratio_U", "check_ratio_V", "check_ratio_W"):
            if b.get(key, "") != "":
                out[f"bundle_{key}"] = _f(b, key)
    return out


def adjustment_markdown(adjusted: list[tuple[str, object]]) -> list[str]:
    """The section for every strip or ring: (case name, stages.adjust.AdjustedCase)."""
    if not adjusted:
        return []
    out = ["## Strips and rings: seed 002's adjustments {#adjustment}", "",
           "Each model (a consecutive pair of photos; a ring also closes on its first) is relatively oriented from "
           "its own detections, turned into derived image coordinates (eq. 1A/1B) and adjusted simultaneously with "
           "the others in each approach (A: 6 elements per photo; C: A + principal-point shift; D: a rotation per "
           "half-photo) and weighting case (Table 2); the bundle adjusts the original film coordinates. Image mode "
           "= the detections as measured; comparator mode = N(0, σ_c) added, repeated. σ0² = the a-priori variance "
           "of unit weight (the film coordinates' mean variance); accepted = σ0² inside eq. 12A's 95 % interval. "
           "Check points: every block point that is not control; U = X, V = Z (plan), W = Y (depth). Table 11's "
           "interval takes the check points' joint covariance (they share the photos' errors); bold = outside.",
           ""]  # fmt: skip
    for name, case in adjusted:
        out.extend(_case_section(name, case.rows, case.summary))
    return out


def _case_section(name: str, rows: list[dict], summary: dict) -> list[str]:
    reps = summary["repetitions"]
    failed = [r for r in rows if r.get("error", "")]
    rows = [r for r in rows if not r.get("error", "")]
    prior = _f(rows[0], "sigma0_sq_prior_um2") if rows else math.nan
    out = [f"### Case {name} {{#adjustment-{name}}}", "",
           f"{summary['n_photos']} photos, {len(summary['models'])} models "
           f"({', '.join(f'{a + 1}–{b + 1}' for a, b in summary['models'])}), {len(summary['control_ids'])} control "
           f"and {len(summary['check_ids'])} check points; {reps} comparator repetitions at σ_c = "
           f"{summary['comparator_sigma_um']:g} µm; a-priori σ0 = {math.sqrt(prior):.3g} "
           "µm in image mode (the detector's film σ, quadratic mean); projectors turned by "
           f"{summary.get('projector_sigma_mrad', 0):g} mrad; models measured "
           f"{'on their own' if summary.get('model_measurements') == 'independent' else 'from shared detections'} "
           "in comparator mode.", "",
           "Tables 4C, 5 and 7 (image mode: σ̂0² in µm² and over σ0², eq. 12A's interval for σ0² over σ0², so "
           "that accepted = 1 inside, its p and its power against σ1² = "
           f"{summary.get('power_variance_ratio', 1.5):g} σ0²; rejected: by the 4 σ̂0 rule (models) or data "
           "snooping (bundle); comparator: the share of repetitions whose test accepts, with its 95 % interval, and "
           "the mean σ̂0² / σ0²; derived df: the same test with df − Σ (N_j − 5), the values a model's derived "
           "coordinates carry, exact at unit weight (case 7) when each model is measured on its own):", "",
           "| approach | weighting | σ̂0² | σ̂0² / σ0² | df | interval / σ0² | p | accepted | rejected | power | "
           "comparator accepted | σ̂0² / σ0² | derived df | comparator accepted, derived df |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        acc = "yes" if _f(r, "chi2_accepted") == 1 else "**no**"
        comp = _rate(r, "comparator_accept")
        prior = _f(r, "sigma0_sq_prior_um2")
        out.append(f"| {r['approach']} | {r['weighting']} | {_g(_f(r, 'sigma0_sq_um2'))} | "
                   f"{_g(_f(r, 'sigma0_sq_um2') / prior, 3)} | {int(_f(r, 'dof'))} | "
                   f"{_g(_f(r, 'chi2_lo_um2') / prior, 3)}–{_g(_f(r, 'chi2_hi_um2') / prior, 3)} | "
                   f"{_p(_f(r, 'chi2_p'))} | {acc} | {int(_f(r, 'n_rejected'))} | {_g(_f(r, 'chi2_power'), 2)} | "
                   f"{comp} | {_g(_f(r, 'comparator_variance_ratio'), 3)} | {int(_f(r, 'dof_derived'))} | "
                   f"{_rate(r, 'comparator_accept_derived')} |")  # fmt: skip
    out += ["", "Table 11 (image mode): eq. 17's S over the check points, their RMSE against truth, and RMSE / S "
            "with its 95 % interval; comparator: √(mean RMSE² / S²) over the repetitions, interval from their "
            "scatter; Δ / σ: the difference from the bundle's check points in the bundle's σ, RMS and largest "
            "(image mode; comparator: RMS over the repetitions).", "",
            "| approach | weighting | S_U / S_V / S_W (mm) | RMSE X / Z / Y (mm) | U | V | W | comparator U / V / W | "
            "Δ / σ RMS, max | comparator Δ / σ RMS |", "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        s = " / ".join(_g(_f(r, f"S_{a}_mm"), 3) for a in "UVW")
        e = " / ".join(_g(_f(r, f"check_rmse_{a}_mm"), 3) for a in "XZY")
        comp = " / ".join(_ratio(r, f"comparator_check_ratio_{a}") for a in "UVW")
        out.append(f"| {r['approach']} | {r['weighting']} | {s} | {e} | {_ratio(r, 'check_ratio_U')} | "
                   f"{_ratio(r, 'check_ratio_V')} | {_ratio(r, 'check_ratio_W')} | {comp} | "
                   f"{_g(_f(r, 'vs_bundle_rms_z'), 2)}, {_g(_f(r, 'vs_bundle_max_z'), 2)} | "
                   f"{_g(_f(r, 'comparator_vs_bundle_rms_z'), 2)} |")  # fmt: skip
    b = _bundle(rows)
    if b is not None and b.get("table6_injected", "") != "":
        out += ["", "Table 6 (the bundle, data snooping over every repetition):", "",
                "| observations | rejected | injected | injected rejected | missed | false rejections | found | "
                "false |",
                "|---|---|---|---|---|---|---|---|",
                f"| {int(_f(b, 'table6_observations'))} | {int(_f(b, 'table6_rejected'))} | "
                f"{int(_f(b, 'table6_injected'))} | {int(_f(b, 'table6_injected_rejected'))} | "
                f"{int(_f(b, 'table6_missed'))} | {int(_f(b, 'table6_false_rejections'))} | "
                f"{_f(b, 'table6_found_rate'):.1%} | {_f(b, 'table6_false_rate'):.2%} |"]  # fmt: skip
    if failed:
        out += ["", "Could not be adjusted:", ""]
        out += [f"- {r['approach']} {r['weighting']}: {r['error']}" for r in failed]
    out.append("")
    return out


def check_point_figure(points: list[dict], planes_y_m, title: str, approach: str = BUNDLE) -> bytes | None:
    """The check points' errors of one adjustment (image mode) over the planes, None without points."""
    mine = [p for p in points if p["approach"] == approach]
    if not mine:
        return None
    xyz = np.array([[float(p[f"{a}_m"]) for a in "XYZ"] for p in mine])
    err = np.array([[float(p[f"error_{a}_mm"]) for a in "XYZ"] for p in mine])
    plane = np.array([int(np.argmin(np.abs(np.asarray(planes_y_m) - y))) for y in xyz[:, 1]])
    return figures.error_vectors(xyz, err, plane, planes_y_m, title)
