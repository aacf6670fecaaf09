"""The predict report: every model beside the published figures, with the evidence for each difference.
Pure text generation; the stages write the files."""

from __future__ import annotations

import math

import numpy as np

from ..accuracy.abdel_aziz import SQRT2
from ..accuracy.prediction import CaseResult
from ..config import AXES, Config
from .markdown import counts_text as _counts
from .markdown import number as _f

# Printed values are rounded to 0.1 mm (+-0.05 mm); 0.15 mm leaves 0.1 mm for the model itself.
PAPER_TOLERANCE_MM = 0.15
# Relative agreement asked of the simulation against the published Sim column.
PAPER_SIM_REL = 0.10


def counts_match(r: CaseResult) -> bool:
    pub = r.published
    return pub is not None and pub.n_points is not None and tuple(int(x) for x in r.n_per_plane) == pub.n_points


def paper_differences(r: CaseResult) -> dict[str, np.ndarray]:
    """|ours - published| in mm for the formula columns, per axis."""
    pub = r.published
    out = {}
    if pub is None:
        return out
    for key, method in (("pro", "proposed"), ("pre", "present")):
        vals = getattr(pub, f"{key}_mm")
        if vals is not None:
            out[key] = np.abs(r.sigma_mm[method] - np.asarray(vals))
    return out


def sim_ratio(r: CaseResult) -> np.ndarray | None:
    """Our simulation / the published Sim column, per axis."""
    if r.published is None or r.published.sim_mm is None:
        return None
    return r.sigma_mm["simulation"] / np.asarray(r.published.sim_mm)


def single_trial_p(r: CaseResult) -> np.ndarray | None:
    """Two-sided tail probability of the published Sim value among studies with one noise draw per point."""
    if r.single_trial_rms_mm is None or r.published is None or r.published.sim_mm is None:
        return None
    t = r.single_trial_rms_mm
    pub = np.asarray(r.published.sim_mm)
    frac_below = (t < pub).mean(axis=0)
    return 2 * np.minimum(frac_below, 1 - frac_below)


def implied_centre_distance_m(pro_sigma_y_mm: float, c_mm: float, base_m: float, sigma_mm: float) -> float:
    """Invert equation 15: the Yc (m) a published proposed sigma_Y implies."""
    return math.sqrt(pro_sigma_y_mm * 1e-3 * c_mm * base_m / (SQRT2 * sigma_mm))


def _explain(config: Config, r: CaseResult, case_index: int) -> list[str]:
    """Evidence for every flagged difference of a case, computed, not asserted."""
    lines: list[str] = []
    pub = r.published
    diffs = paper_differences(r)
    flagged = {k: d for k, d in diffs.items() if np.any(d > PAPER_TOLERANCE_MM)}
    ratio = sim_ratio(r)
    sim_flag = ratio is not None and np.any(np.abs(ratio - 1) > PAPER_SIM_REL)
    if not flagged and not sim_flag:
        return lines
    match = counts_match(r)
    if not match and pub is not None and pub.n_points is not None:
        lines.append(
            f"visible counts differ: ours {_counts(r.n_per_plane)} from the geometry, paper {_counts(pub.n_points)}"
        )
    for key, d in flagged.items():
        axes = ", ".join(a for a, x in zip(AXES, d) if x > PAPER_TOLERANCE_MM)
        name = {"pro": "proposed", "pre": "present"}[key]
        lines.append(
            f"{name} differs from the paper by more than {PAPER_TOLERANCE_MM} mm in σ{axes} (max {d.max():.2f} mm)"
        )
    if "pro" in flagged:
        if r.proposed_with_paper_counts_mm is not None:
            dd = np.abs(r.proposed_with_paper_counts_mm - np.asarray(pub.pro_mm)).max()
            lines.append(
                f"proposed with the paper's counts: {' / '.join(_f(v) for v in r.proposed_with_paper_counts_mm)} mm "
                f"(max difference {dd:.2f} mm)"
            )
        if r.proposed_with_paper_inputs_mm is not None:
            dd = np.abs(r.proposed_with_paper_inputs_mm - np.asarray(pub.pro_mm)).max()
            pc = pub.coverage_m
            ours = r.coverage_m
            lines.append(
                f"proposed with the paper's counts and printed coverage (H1B {pc.H1B:g}, H2B {pc.H2B:g}, "
                f"V1B {pc.V1B:g}, "
                f"V2B {pc.V2B:g} m; geometry gives {ours.h1b_m:g}, {ours.h2b_m:g}, {ours.v1b_m:g}, {ours.v2b_m:g}): "
                f"{' / '.join(_f(v) for v in r.proposed_with_paper_inputs_mm)} mm (max difference {dd:.2f} mm)"
            )
        case = config.cases[case_index]
        cam = config.camera(case.camera)
        # the normal case's base; eq. 15 is in its length, whichever way round the stations are listed
        base = abs(case.stations[1].position_m[0] - case.stations[0].position_m[0])
        c_mm, sigma_mm = cam.principal_distance_mm, config.image_sigma_mm
        yc_pub = implied_centre_distance_m(pub.pro_mm[1], c_mm, base, sigma_mm)
        # a printed sigma below its own rounding (0.05 mm) bounds Yc from below by 0 only
        lo = implied_centre_distance_m(max(pub.pro_mm[1] - 0.05, 0.0), c_mm, base, sigma_mm)
        hi = implied_centre_distance_m(pub.pro_mm[1] + 0.05, c_mm, base, sigma_mm)
        lines.append(
            f"the printed Pro σY {pub.pro_mm[1]} mm implies Yc = {yc_pub:.2f} m ({lo:.2f}–{hi:.2f} m for the printed "
            f"rounding); ours is {r.centre_distance_m:.2f} m"
        )
    if sim_flag:
        p = single_trial_p(r)
        band = r.single_trial_band_mm
        axes = [a for a, x in zip(AXES, ratio) if abs(x - 1) > PAPER_SIM_REL]
        parts = []
        for a in axes:
            k = AXES.index(a)
            parts.append(
                f"σ{a}: ours {_f(r.sigma_mm['simulation'][k])} (ratio {ratio[k]:.3f}), a one-draw study of these "
                f"{int(r.n_per_plane.sum())} points gives {_f(band[0, k])}–{_f(band[1, k])} mm in 95 % of draws "
                f"(published value's two-sided p = {p[k]:.3f})"
            )
        lines.append(f"simulation differs from the published Sim by more than {PAPER_SIM_REL:.0%}: " + "; ".join(parts))
    if pub is not None and pub.note:
        lines.append(f"note: {pub.note}")
    for n in r.notes:
        lines.append(n)
    return lines


def predict_markdown(config: Config, results: list[CaseResult]) -> str:
    has_pub = any(r.published is not None for r in results)
    out = [f"# Accuracy prediction: {config.name}", ""]
    out.append(
        f"Image σ = {config.image_sigma_um:g} µm on every film coordinate; simulation: {config.simulation.trials} "
        f"trials, seed {config.simulation.seed}. All σ in mm, RMS over the points seen on both photos."
    )
    out.append("")
    overrides = [c for c in config.cases if c.coverage_mm is not None]
    if overrides:
        shown = sorted({(c.camera, tuple(c.coverage_mm)) for c in overrides})
        desc = "; ".join(
            f"{cam} {w:g} × {h:g} mm (format {'{:g} × {:g}'.format(*config.camera(cam).format_mm)} mm)"
            for cam, (w, h) in shown
        )
        out.append(f"Coverage override: {len(overrides)} case(s) count a point as covered inside {desc}.")
        out.append("")
    out.append(
        "Methods: **present** eq. 1–3 at the mean plane distance; **proposed** eq. 12, 14, 15 on the "
        "centre-of-gravity plane; **integration** eq. 16–18 (RMS of the per-point eq. 7–9; eq. 18 with (Yᵢ/c)², "
        "not the printed (Yᵢ/B)²); **simulation** N(0, σ) image errors through eq. 4–6 "
        "(± its Monte Carlo standard error); **covariance** rigorous least-squares intersection σ²(AᵀA)⁻¹."
    )
    out.append("")
    for k, axis in enumerate(AXES):
        out.append(f"## σ{axis} (mm)")
        out.append("")
        if has_pub:
            out.append(
                "| case | camera | points | paper points | simulation | paper Sim | proposed | paper Pro | "
                "present | paper Pre | integration | covariance |"
            )
            out.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
        else:
            out.append("| case | camera | points | simulation | proposed | present | integration | covariance |")
            out.append("|---|---|---|---|---|---|---|---|")
        out.extend(_table_row(r, k, has_pub) for r in results)
        out.append("")
    if has_pub:
        out.append(
            "⚠: more than ±0.15 mm from the published formula value, or more than 10 % from the published "
            "Sim; ≠: visible counts differ from the published ones."
        )
        out.append("")
    out.extend(_summary(results))
    out.extend(measurability_section(results))
    explained = [(r, _explain(config, r, i)) for i, r in enumerate(results)]
    explained = [(r, lines) for r, lines in explained if lines]
    plain_notes = [r for r in results if r.notes and r.published is None]
    if explained or plain_notes:
        out.append("## Differences and notes, case by case")
        out.append("")
        for r, lines in explained:
            out.append(f"**Case {r.name}**")
            out.append("")
            out.extend(f"- {line}" for line in lines)
            out.append("")
        for r in plain_notes:
            out.append(f"**Case {r.name}**")
            out.append("")
            out.extend(f"- {n}" for n in r.notes)
            out.append("")
    return "\n".join(out).rstrip() + "\n"


def _table_row(r: CaseResult, k: int, has_pub: bool) -> str:
    """One Markdown row of the axis-k table; ⚠ marks a difference beyond the stated tolerances."""
    s = r.sigma_mm
    sim = "–" if math.isnan(s["simulation"][k]) else f"{_f(s['simulation'][k])} ± {_f(r.simulation_se_mm[k], 3)}"
    if not has_pub:
        return (
            f"| {r.name} | {r.camera} | {_counts(r.n_per_plane)} | {sim} | {_f(s['proposed'][k])} | "
            f"{_f(s['present'][k])} | {_f(s['integration'][k])} | {_f(s['covariance'][k])} |"
        )
    pub = r.published
    d = paper_differences(r)
    ratio = sim_ratio(r)

    def flag(key: str) -> str:
        return " ⚠" if key in d and d[key][k] > PAPER_TOLERANCE_MM else ""

    def paper(name: str) -> str:
        vals = getattr(pub, name) if pub is not None else None
        return _f(vals[k], 1) if vals is not None else "–"

    sim_flag = " ⚠" if ratio is not None and abs(ratio[k] - 1) > PAPER_SIM_REL else ""
    cnt_flag = "" if pub is None or counts_match(r) else " ≠"
    pub_counts = _counts(pub.n_points) if pub is not None else "–"
    return (
        f"| {r.name} | {r.camera} | {_counts(r.n_per_plane)}{cnt_flag} | {pub_counts} | {sim}{sim_flag} | "
        f"{paper('sim_mm')} | {_f(s['proposed'][k])}{flag('pro')} | {paper('pro_mm')} | "
        f"{_f(s['present'][k])}{flag('pre')} | {paper('pre_mm')} | {_f(s['integration'][k])} | "
        f"{_f(s['covariance'][k])} |"
    )


def _summary(results: list[CaseResult]) -> list[str]:
    """Agreement figures across cases."""
    out = ["## Agreement", ""]
    sim = np.array([r.sigma_mm["simulation"] for r in results])
    cov = np.array([r.sigma_mm["covariance"] for r in results])
    integ = np.array([r.sigma_mm["integration"] for r in results])
    ok = ~np.isnan(sim).any(axis=1)
    if ok.any():
        rc = np.abs(sim[ok] / cov[ok] - 1).max()
        ri = np.abs(sim[ok] / integ[ok] - 1).max()
        out.append(f"- simulation vs covariance: max |ratio − 1| = {rc:.2%} over {int(ok.sum())} cases")
        out.append(f"- simulation vs integration: max |ratio − 1| = {ri:.2%}")
    matched = [r for r in results if counts_match(r)]
    if any(r.published is not None for r in results):
        out.append(
            f"- visible counts equal to the published ones in {len(matched)} of {len(results)} cases "
            f"({', '.join(r.name for r in matched) or 'none'})"
        )
        for key, name in (("pro", "proposed"), ("pre", "present")):
            d = [paper_differences(r).get(key) for r in matched]
            d = [x.max() for x in d if x is not None]
            if d:
                out.append(f"- {name} vs paper, cases with equal counts: max |difference| = {max(d):.3f} mm")
        ratios = [(r, sim_ratio(r)) for r in results]
        ratios = [(r, x) for r, x in ratios if x is not None and not np.isnan(x).any()]
        if ratios:
            worst = max(ratios, key=lambda t: np.abs(t[1] - 1).max())
            inside = sum(bool(np.all(np.abs(x - 1) <= PAPER_SIM_REL)) for _, x in ratios)
            out.append(
                f"- simulation vs paper Sim: within {PAPER_SIM_REL:.0%} on all axes in {inside} of {len(ratios)} "
                f"cases; "
                f"worst case {worst[0].name} (ratios {' / '.join(f'{v:.3f}' for v in worst[1])})"
            )
            pvals = [single_trial_p(r) for r, _ in ratios]
            pvals = [p for p in pvals if p is not None]
            if pvals:
                allp = np.concatenate(pvals)
                out.append(
                    f"- the published Sim values, read as one-noise-draw studies: {int((allp < 0.05).sum())} of "
                    f"{allp.size} axis values outside the central 95 % of such studies (5 % expected by chance)"
                )
    out.append("")
    return out


def measurability_section(results: list[CaseResult]) -> list[str]:
    """What the photographs can measure against the paper's covered count, per case and plane, each difference
    with its reasons (testfield/visibility.py), and the covariance prediction over the measurable set."""
    rows = [r for r in results if r.measurable is not None]
    if not rows:
        return []
    out = [
        "## What the photographs can measure",
        "",
        "The paper counts a target when its centre lies in the covered film area of both photos. A photograph "
        "measures it only when its disc (with the detector's fitting band) and its marker's quiet zone image "
        "inside the sensor, the marker is large enough to decode and no nearer plate hides either: the set the "
        "closed loop detects. Counts per plane, covered → measurable, and why the others are not measurable "
        "(the first failed test, photo 1 then photo 2); σ over the measurable set from the rigorous covariance.",
        "",
        "| case | covered | measurable | not measurable, why | covariance σX / σY / σZ mm (measurable) |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        why = []
        for reason, counts in (r.measurable_reasons or {}).items():
            if counts.sum():
                why.append(f"{reason} {_counts(counts)}")
        sig = " / ".join(_f(x, 3) for x in r.measurable_covariance_mm)
        out.append(f"| {r.name} | {_counts(r.n_per_plane)} | {_counts(r.measurable.n_per_plane)} | "
                   f"{'; '.join(why) or '–'} | {sig} |")  # fmt: skip
    out.append("")
    return out
