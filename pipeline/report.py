"""Report stage: comparison tables as Markdown. Pure text generation; runfolder writes the files."""

from __future__ import annotations

import math

import numpy as np

from .accuracy import SQRT2
from .config import AXES, Config
from .predict import CaseResult

# Printed values are rounded to 0.1 mm (+-0.05 mm); 0.15 mm leaves 0.1 mm for the model itself.
PAPER_TOLERANCE_MM = 0.15
# Relative agreement asked of the simulation against the published Sim column.
PAPER_SIM_REL = 0.10


def _f(v: float, nd: int = 2) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{nd}f}"


def _counts(n) -> str:
    return "/".join(str(int(x)) for x in n) if n is not None else "–"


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
        base = case.stations[1].position_m[0] - case.stations[0].position_m[0]
        yc_pub = implied_centre_distance_m(pub.pro_mm[1], cam.principal_distance_mm, base, config.image_sigma_mm)
        lo = implied_centre_distance_m(pub.pro_mm[1] - 0.05, cam.principal_distance_mm, base, config.image_sigma_mm)
        hi = implied_centre_distance_m(pub.pro_mm[1] + 0.05, cam.principal_distance_mm, base, config.image_sigma_mm)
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


# --- the closed loop: measured against predicted -------------------------------------------------------------


def mode_columns(prefix: str, m) -> dict[str, object]:
    """comparison.csv columns of one noise mode (ModeResult); prefix '' for image mode, 'comparator_' else."""
    row: dict[str, object] = {
        f"{prefix}n_measured": m.n_points,
        f"{prefix}repetitions": m.repetitions,
        f"{prefix}sigma_image_um": m.sigma_image_um,
        f"{prefix}sigma_image_truth_um": m.sigma_image_truth_um,
        f"{prefix}repetition_correlation": m.repetition_correlation,
    }
    for k, a in enumerate(AXES):
        row[f"{prefix}measured_{a}_mm"] = float(m.measured_mm[k])
    for k, a in enumerate(AXES):
        row[f"{prefix}measured_eq456_{a}_mm"] = float(m.measured_eq456_mm[k])
    for k, a in enumerate(AXES):
        row[f"{prefix}predicted_covariance_{a}_mm"] = float(m.predicted_mm["covariance"][k])
    for method, vals in m.predicted_mm.items():
        for k, a in enumerate(AXES):
            row[f"{prefix}ratio_{method}_{a}"] = float(m.measured_mm[k] / vals[k])
    for k, a in enumerate(AXES):
        row[f"{prefix}ratio_lo_{a}"] = float(m.verdict.lo[k])
        row[f"{prefix}ratio_hi_{a}"] = float(m.verdict.hi[k])
    for k, a in enumerate(AXES):
        row[f"{prefix}p_{a}"] = float(m.verdict.p_value[k])
    row[f"{prefix}verdict"] = m.verdict.words
    return row


MODE_TEXT = {
    "image": "image mode: the detections as they are; predictions at the image σ estimated without truth from the "
    "intersection residuals (y-parallaxes); interval from F(ν, ν_σ), its degrees of freedom scaled by the "
    "repetitions' effective number K / (1 + (K − 1) ρ), ρ their shared share of the residual variance",
    "comparator": "comparator mode: N(0, σ) added to the detected film coordinates (the paper's simulation through "
    "real images); predictions at √(σ² + σ̂²), σ̂ the detector's own error; interval from χ²_ν",
}


# measured / predicted within 1 +- this on every axis is the acceptance line for a prediction that "told the truth"
AGREEMENT = 0.15


def _agreement(rows, mode: str) -> list[str]:
    """A sentence: how many cases have measured / covariance within 1 +- AGREEMENT on all axes, the worst one,
    and how wide the 95 % intervals were against that band (a band narrower than the interval decides nothing)."""
    ratios = np.array([o.modes[mode].verdict.ratio for o in rows])
    half = np.array([(o.modes[mode].verdict.hi - o.modes[mode].verdict.lo) / 2 for o in rows])
    inside = np.all(np.abs(ratios - 1) <= AGREEMENT, axis=1)
    worst = np.unravel_index(np.argmax(np.abs(ratios - 1)), ratios.shape)
    text = (f"measured / covariance within [{1 - AGREEMENT:.2f}, {1 + AGREEMENT:.2f}] on all three axes: "
            f"{int(inside.sum())} of {len(rows)} cases; farthest: case {rows[worst[0]].name} {AXES[worst[1]]} "
            f"{ratios[worst]:.3f}; 95 % interval half-widths {half.min():.3f}–{half.max():.3f} (median "
            f"{np.median(half):.3f})")  # fmt: skip
    if mode == "image":
        rho = np.array([o.modes[mode].repetition_correlation for o in rows])
        text += f"; repetition correlation ρ median {np.median(rho):.2f}, up to {rho.max():.2f}"
    outside = [f"{o.name} ({' / '.join(f'{x:.2f}' for x in r)})" for o, r, ok in zip(rows, ratios, inside) if not ok]
    if outside:
        text += "; outside: " + ", ".join(outside)
    return [text + ".", ""]


def _mode_table(outcomes, mode: str) -> list[str]:
    rows = [o for o in outcomes if o.ok and mode in o.modes]
    if not rows:
        return []
    out = [f"### {MODE_TEXT[mode]}", ""]
    out.append(
        "| case | points × reps | σ used (µm) | σ vs truth (µm) | measured X / Y / Z (mm) | covariance X / Y / Z (mm) "
        "| measured / covariance | 95 % interval | p | verdict |"
    )
    out.append("|---|---|---|---|---|---|---|---|---|---|")
    for o in rows:
        m = o.modes[mode]
        v = m.verdict
        out.append(
            f"| {o.name} | {m.n_points} × {m.repetitions} | {m.sigma_image_um:.3f} | {m.sigma_image_truth_um:.3f} | "
            f"{' / '.join(_f(x, 3) for x in m.measured_mm)} | "
            f"{' / '.join(_f(x, 3) for x in m.predicted_mm['covariance'])} | "
            f"{' / '.join(_f(x, 3) for x in v.ratio)} | "
            f"{' / '.join(f'{a:.2f}–{b:.2f}' for a, b in zip(v.lo, v.hi))} | "
            f"{' / '.join(f'{x:.2g}' for x in v.p_value)} | {v.words} |"
        )
    out.append("")
    if len(rows) >= 2:
        from .compare import calibration

        cal = calibration(np.array([o.modes[mode].verdict.p_value for o in rows]))
        out.append(
            f"All cases together (p = two-sided p-value of each ratio under its prediction): outside the 95 % "
            f"interval X / Y / Z: {' / '.join(str(int(x)) for x in cal['outside'])} of {cal['cases']} cases "
            f"({cal['expected']:.1f} expected by chance per axis; binomial tail p "
            f"{' / '.join(f'{x:.2g}' for x in cal['p_outside'])}); uniformity of the p-values (Kolmogorov–Smirnov) "
            f"p {' / '.join(f'{x:.2g}' for x in cal['p_uniform'])}. Small values here say the predictions are "
            "off as a whole, not by the chance of one case."
        )
        out.append("")
    out.extend(_agreement(rows, mode))
    out.append("measured / predicted for every model (X / Y / Z):")
    out.append("")
    methods = list(rows[0].modes[mode].predicted_mm)
    out.append("| case | " + " | ".join(methods) + " |")
    out.append("|---" * (len(methods) + 1) + "|")
    for o in rows:
        m = o.modes[mode]
        cells = [" / ".join(_f(m.measured_mm[k] / m.predicted_mm[meth][k], 3) for k in range(3)) for meth in methods]
        out.append(f"| {o.name} | " + " | ".join(cells) + " |")
    out.append("")
    return out


def run_markdown(config: Config, outcomes, figure_names: list[tuple[str, str]]) -> str:
    """The closed-loop report: Table 1 extended with measured columns, per-mode verdicts, failures, figures.

    outcomes: run.CaseOutcome list; figure_names: (file name under figures/, caption).
    """
    ok = [o for o in outcomes if o.ok]
    failed = [o for o in outcomes if not o.ok]
    out = [f"# Measured against predicted accuracy: {config.name}", ""]
    out.append(
        f"{len(ok)} of {len(outcomes)} cases finished. Measured = RMS of triangulated (least-squares intersection) "
        "minus true coordinates over the targets detected on both photos, pooled over repetitions. The 95 % "
        "interval is where measured / predicted falls when the prediction is right."
    )
    out.append("")
    if ok:
        out.append("## Table 1 extended (σ in mm; predictions at the configured image σ)")
        out.append("")
        out.append("| case | camera | paper Sim X / Y / Z | simulation | covariance | measured (image) | "
                   "measured (comparator) |")  # fmt: skip
        out.append("|---|---|---|---|---|---|---|")
        for o in ok:
            p = o.prediction
            pub = p.published
            sim_pub = " / ".join(_f(v, 1) for v in pub.sim_mm) if pub is not None and pub.sim_mm else "–"
            meas = {md: " / ".join(_f(x, 3) for x in o.modes[md].measured_mm) if md in o.modes else "–"
                    for md in ("image", "comparator")}  # fmt: skip
            out.append(
                f"| {o.name} | {p.camera} | {sim_pub} | {' / '.join(_f(x) for x in p.sigma_mm['simulation'])} | "
                f"{' / '.join(_f(x) for x in p.sigma_mm['covariance'])} | {meas['image']} | {meas['comparator']} |"
            )
        out.append("")
        out.append("## Verdicts")
        out.append("")
        for mode in ("comparator", "image"):
            out.extend(_mode_table(outcomes, mode))
    if failed:
        out.append("## Failed cases")
        out.append("")
        for o in failed:
            out.append(f"- case {o.name}: {o.error}")
        out.append("")
    if figure_names:
        out.append("## Figures")
        out.append("")
        for name, caption in figure_names:
            out.append(f"![{caption}](figures/{name})")
            out.append("")
    return "\n".join(out).rstrip() + "\n"


def markdown_to_html(markdown: str, images: dict[str, bytes], title: str) -> str:
    """A self-contained HTML page from the report's Markdown subset (headings, tables, lists, paragraphs,
    figures), with the figures inlined as data URIs so that the file can be mailed or archived alone."""
    import base64
    import html

    def inline(text: str) -> str:
        text = html.escape(text)
        # **bold**
        parts = text.split("**")
        return "".join(f"<b>{p}</b>" if i % 2 else p for i, p in enumerate(parts))

    body: list[str] = []
    lines = markdown.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            body.append(f"<h{level}>{inline(line[level:].strip())}</h{level}>")
        elif line.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append([c.strip() for c in lines[i].strip("|").split("|")])
                i += 1
            i -= 1
            head, data = rows[0], [r for r in rows[2:]]
            body.append("<table><thead><tr>" + "".join(f"<th>{inline(c)}</th>" for c in head) + "</tr></thead><tbody>")
            body.extend("<tr>" + "".join(f"<td>{inline(c)}</td>" for c in r) + "</tr>" for r in data)
            body.append("</tbody></table>")
        elif line.startswith("- "):
            items = []
            while i < len(lines) and lines[i].startswith("- "):
                items.append(lines[i][2:])
                i += 1
            i -= 1
            body.append("<ul>" + "".join(f"<li>{inline(t)}</li>" for t in items) + "</ul>")
        elif line.startswith("!["):
            caption, _, target = line[2:].rpartition("](")
            name = target.removesuffix(")").removeprefix("figures/")
            data = base64.b64encode(images[name]).decode("ascii")
            body.append(
                f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
                f"<figcaption>{inline(caption)}</figcaption></figure>"
            )
        elif line.strip():
            body.append(f"<p>{inline(line)}</p>")
        i += 1
    style = (
        "body{font-family:system-ui,sans-serif;margin:2em;max-width:1400px;color:#222}"
        "table{border-collapse:collapse;margin:1em 0;font-size:13px}"
        "th,td{border:1px solid #ccc;padding:3px 7px;text-align:right}th{background:#f0f0f0}"
        "td:first-child,th:first-child{text-align:left}img{max-width:100%}figcaption{font-size:13px;color:#555}"
    )
    return (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
        f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n"
    )
