"""The closed loop's report: per mode, measured against predicted with intervals and verdicts."""

from __future__ import annotations

import numpy as np

from ..compare.precision import FLAG_P
from ..compare.statistics import calibration
from ..config import AXES, Config
from .adjustment import adjustment_markdown
from .headline import MODES, headline_markdown
from .markdown import length_unit, lengths, sigma_um_px
from .markdown import number as _f
from .orientation import orientation_markdown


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
    for k, a in enumerate(AXES):
        row[f"{prefix}joint_lo_{a}"] = float(m.verdict.joint_lo[k])
        row[f"{prefix}joint_hi_{a}"] = float(m.verdict.joint_hi[k])
    row[f"{prefix}p_joint"] = m.verdict.p_joint
    row[f"{prefix}verdict"] = m.verdict.words
    pc = m.precision
    if pc is not None:
        row[f"{prefix}sigma_claimed_um"] = pc.sigma_claimed_um
        for name, (r, lo, hi) in (("hat", pc.hat_over_claimed), ("truth", pc.truth_over_claimed)):
            row[f"{prefix}sigma_{name}_over_claimed"] = r
            row[f"{prefix}sigma_{name}_over_claimed_lo"], row[f"{prefix}sigma_{name}_over_claimed_hi"] = lo, hi
        row[f"{prefix}mean_residual_um"] = pc.mean_residual_um
        row[f"{prefix}mean_residual_p"] = pc.mean_residual_p
        row[f"{prefix}precision_flags"] = "; ".join(pc.flags + _correlation_flags(m))
    c = m.correlation
    if c is not None:
        for k, a in enumerate(("x", "z")):
            row[f"{prefix}photo_correlation_{a}"] = float(c.r[k])
            row[f"{prefix}photo_correlation_{a}_lo"], row[f"{prefix}photo_correlation_{a}_hi"] = c.lo[k], c.hi[k]
        for k, a in enumerate(AXES):
            row[f"{prefix}ratio_correlated_{a}"] = float(m.measured_mm[k] / c.predicted_mm[k])
    return row


def _correlation_flags(m) -> tuple[str, ...]:
    return () if m.correlation is None else m.correlation.flags


MODE_TEXT = {
    "image": "image mode: the detections as they are, weighted by the detector's own covariances; predictions at "
    "those covariances (without them: at the σ from the intersection residuals, interval from F); interval from "
    "χ²_ν, its degrees of freedom scaled by the repetitions' effective number K / (1 + (K − 1) ρ²) (sums of "
    "squares), ρ their shared share of the residual variance; verdict: one joint 95 % test over the three axes, "
    "their correlation included (docs/compare.md)",
    "comparator": "comparator mode: N(0, σ) added to the detected film coordinates (the paper's simulation through "
    "real images); predictions at √(σ² + σ̂²), σ̂ the detector's own error; interval from χ²_ν; verdict: one joint "
    "95 % test over the three axes",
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


def _pitch_um(config: Config, case_name: str) -> float:
    """The pixel pitch (µm) of the camera of the case named case_name: the σ's in px beside µm."""
    case = next(c for c in config.cases if c.name == case_name)
    return float(config.camera(case.camera).pixel_pitch_um)


def _mode_table(config: Config, outcomes, mode: str) -> list[str]:
    rows = [o for o in outcomes if o.ok and mode in o.modes]
    if not rows:
        return []
    out = [f"### {mode} mode {{#verdicts-{mode}}}", "", MODE_TEXT[mode][0].upper() + MODE_TEXT[mode][1:] + ".", ""]
    # one unit for the measured and predicted columns, so that they read against each other digit by digit
    unit, factor = length_unit([[o.modes[mode].measured_mm, o.modes[mode].predicted_mm["covariance"]] for o in rows])
    out.append(
        f"| case | points × reps | σ used | σ vs truth | measured X / Y / Z ({unit}) | covariance X / Y / Z ({unit}) "
        "| measured / covariance | 95 % interval per axis | joint 95 % interval | p | verdict |"
    )
    out.append("|---|---|---|---|---|---|---|---|---|---|---|")
    for o in rows:
        m = o.modes[mode]
        v = m.verdict
        pitch = _pitch_um(config, o.name)
        out.append(
            f"| {o.name} | {m.n_points} × {m.repetitions} | {sigma_um_px(m.sigma_image_um, pitch)} | "
            f"{sigma_um_px(m.sigma_image_truth_um, pitch)} | {lengths(m.measured_mm, factor)} | "
            f"{lengths(m.predicted_mm['covariance'], factor)} | "
            f"{' / '.join(_f(x, 3) for x in v.ratio)} | "
            f"{' / '.join(f'{a:.2f}–{b:.2f}' for a, b in zip(v.lo, v.hi))} | "
            f"{' / '.join(f'{a:.2f}–{b:.2f}' for a, b in zip(v.joint_lo, v.joint_hi))} | "
            f"{' / '.join(f'{x:.2g}' for x in v.p_value)} | {v.words} |"
        )
    out.append("")
    checked = [o for o in rows if o.modes[mode].precision is not None]
    if checked:
        out.extend(_precision_table(config, checked, mode))
    if len(rows) >= 2:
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


def run_markdown(config: Config, outcomes, figure_names: list[tuple[str, str, str]]) -> str:
    """The closed-loop report: the headline, Table 1 extended with measured columns, per-plane counts, per-mode
    verdicts, failures, figures; each section and figure with a stable HTML id (`{#id}`, report/elements.py).

    outcomes: run.CaseOutcome list; figure_names: (file name under figures/, caption, element id).
    """
    finished = [o for o in outcomes if o.ok]
    ok = [o for o in finished if o.adjustment is None]  # the stereo cases; strips and rings have their section
    failed = [o for o in outcomes if not o.ok]
    out = [f"# Measured against predicted accuracy: {config.name}", ""]
    out.extend(headline_markdown(outcomes))
    stereo = any(c.adjustment is None for c in config.cases)
    out.append(
        f"{len(finished)} of {len(outcomes)} cases finished."
        + (" Measured = RMS of triangulated (least-squares intersection) minus true coordinates over the targets "
           "detected on both photos, pooled over repetitions. The 95 % interval is where measured / predicted "
           "falls when the prediction is right." if stereo else " Every case is a strip or ring (below).")
    )  # fmt: skip
    out.append("")
    if ok:
        out.extend(_table1(config, ok))
        out.extend(_count_section(config, ok))
        out.append("## Verdicts {#verdicts}")
        out.append("")
        for mode in MODES:
            out.extend(_mode_table(config, outcomes, mode))
        out.extend(orientation_markdown(ok))
    out.extend(adjustment_markdown([(o.name, o.adjustment) for o in finished if o.adjustment is not None]))
    if failed:
        out.append("## Failed cases {#failed-cases}")
        out.append("")
        for o in failed:
            out.append(f"- case {o.name}: {o.error}")
        out.append("")
    if figure_names:
        out.append("## Figures {#figures}")
        out.append("")
        for name, caption, element_id in figure_names:
            out.append(f"![{caption}](figures/{name}){{#{element_id}}}")
            out.append("")
    return "\n".join(out).rstrip() + "\n"


def _table1(config: Config, ok) -> list[str]:
    """Table 1 with the measured columns: the predictions and comparator mode at the configured σ, image mode at
    the detector's own σ with the covariance prediction at it (the image columns sit beside their own prediction,
    not beside one made for a σ hundreds of times larger). Each group in the unit that keeps 3 digits."""
    sigma_um = config.image_sigma_um
    pitches = {o.prediction.camera: _pitch_um(config, o.name) for o in ok}
    in_px = ", ".join(f"{sigma_um / pitch:.3g} px on {cam}" for cam, pitch in pitches.items())
    comp = [o.modes["comparator"].measured_mm for o in ok if "comparator" in o.modes]
    unit, factor = length_unit([[o.prediction.sigma_mm[m] for m in ("simulation", "covariance")] for o in ok] + comp)
    image = [o for o in ok if "image" in o.modes]
    i_unit, i_factor = length_unit([[o.modes["image"].measured_mm, o.modes["image"].predicted_mm["covariance"]]
                                    for o in image] or [[1.0]])  # fmt: skip
    out = ["## Table 1 extended {#table-1}", "",
           f"Predictions and comparator mode at the configured image σ = {sigma_um:g} µm ({in_px}); image mode at "
           "the detector's own σ, beside the covariance prediction at that σ.", "",
           f"| case | camera | paper Sim X / Y / Z (mm) | simulation ({unit}) | covariance ({unit}) | measured, "
           f"comparator ({unit}) | image mode σ | measured, image ({i_unit}) | covariance, image ({i_unit}) |",
           "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for o in ok:
        p = o.prediction
        pub = p.published
        sim_pub = " / ".join(_f(v, 1) for v in pub.sim_mm) if pub is not None and pub.sim_mm else "–"
        c = lengths(o.modes["comparator"].measured_mm, factor) if "comparator" in o.modes else "–"
        if "image" in o.modes:
            m = o.modes["image"]
            i_sigma = sigma_um_px(m.sigma_image_um, _pitch_um(config, o.name))
            i_meas, i_pred = lengths(m.measured_mm, i_factor), lengths(m.predicted_mm["covariance"], i_factor)
        else:
            i_sigma = i_meas = i_pred = "–"
        out.append(
            f"| {o.name} | {p.camera} | {sim_pub} | {lengths(p.sigma_mm['simulation'], factor)} | "
            f"{lengths(p.sigma_mm['covariance'], factor)} | {c} | {i_sigma} | {i_meas} | {i_pred} |"
        )
    out.append("")
    return out


def _count_section(config: Config, ok) -> list[str]:
    """Per plane: the paper's covered count, the predicted measurable and the detected targets; every difference
    between the last two listed with its reason."""
    rows = [o for o in ok if o.n_detected_per_plane is not None and o.prediction.measurable is not None]
    if not rows:
        return []
    planes = config.test_object.planes_y_m
    out = ["## Targets per plane: predicted against detected {#counts-per-plane}", "",
           "Each cell: covered (the paper's coverage test) / predicted measurable (plate on both sensors, marker "
           "decodable, unoccluded) / detected on both photos.", "",
           "| case | " + " | ".join(f"plane {k + 1} (Y = {y:g} m)" for k, y in enumerate(planes))
           + " | all planes | predicted = detected |",
           "|---" * (len(planes) + 3) + "|"]  # fmt: skip
    for o in rows:
        cov, pred, det = o.prediction.n_per_plane, o.prediction.measurable.n_per_plane, o.n_detected_per_plane
        cells = [f"{int(a)} / {int(b)} / {int(c)}" for a, b, c in zip(cov, pred, det)]
        total = f"{int(np.sum(cov))} / {int(np.sum(pred))} / {int(np.sum(det))}"
        same = "yes" if np.array_equal(pred, det) else f"no ({len(o.count_differences)} targets differ)"
        out.append(f"| {o.name} | " + " | ".join(cells) + f" | {total} | {same} |")
    out.append("")
    for o in rows:
        if o.count_differences:
            out.append(f"Case {o.name}:")
            out.append("")
            out.extend(f"- target {t}: {why}" for t, why in o.count_differences)
            out.append("")
    return out


def _precision_table(config: Config, rows, mode: str) -> list[str]:
    """σ̂ beside the detector's own σ and the error against truth, each ratio with its 95 % interval, the
    systematic-residual test, and every flag (compare/precision.py)."""

    def ratio(r):
        return "–" if r[0] != r[0] else f"{r[0]:.2f} ({r[1]:.2f}–{r[2]:.2f})"

    out = [
        "Image precision three ways: σ̂ from the residuals, the detector's own σ (its fits' covariances), the error "
        "against truth; ratios to the detector's σ with the 95 % interval if it were right; the residuals' mean "
        "along their main direction with its p-value; the correlation r of the two photos' errors against truth "
        "(x / z, with its 95 % interval), which the residuals cannot see, and measured / the covariance prediction "
        f"that includes it. Flags at p < {FLAG_P:g}.",
        "",
        "| case | σ̂ | detector σ | vs truth | σ̂ / detector | truth / detector "
        "| mean residual (µm), p | photo r x / z | measured / covariance with r | flags |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for o in rows:
        m = o.modes[mode]
        pc, c = m.precision, m.correlation
        if c is None:
            r_text = with_r = "–"
        else:
            r_text = " / ".join(f"{c.r[k]:+.3f} ({c.lo[k]:+.2f}–{c.hi[k]:+.2f})" for k in range(2))
            with_r = " / ".join(f"{x:.3f}" for x in m.measured_mm / c.predicted_mm)
        pitch = _pitch_um(config, o.name)
        out.append(
            f"| {o.name} | {sigma_um_px(pc.sigma_hat_um, pitch)} | {sigma_um_px(pc.sigma_claimed_um, pitch)} | "
            f"{sigma_um_px(pc.sigma_truth_um, pitch)} | "
            f"{ratio(pc.hat_over_claimed)} | {ratio(pc.truth_over_claimed)} | {pc.mean_residual_um:.5f}, "
            f"{pc.mean_residual_p:.2g} | {r_text} | {with_r} | {'; '.join(pc.flags + _correlation_flags(m)) or '–'} |"
        )
    out.append("")
    return out
