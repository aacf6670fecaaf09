"""The report of the photos command: the headline figures, each camera's parameters with their sigmas, the rig,
the check points against their prediction (and, where they disagree, the evidence for a systematic effect), the
photos used and skipped, the residuals in the image, and the detections drawn over every photo. Pure: the
calibration and the downsampled photos in; Markdown, HTML and PNG bytes out."""

from __future__ import annotations

from dataclasses import dataclass
from dataclasses import field as dataclass_field

import numpy as np

from ..adjustment.self_calibration import INTRINSICS
from ..calibration.diagnostics import diagnostics
from ..calibration.tables import reprojection_rms_px
from .detections_overlay import downsample
from .figures import AXES, plt, png_bytes
from .html import markdown_to_html
from .markdown import CONSISTENT, length_unit, significant, verdict_class

_UNITS = {"c_px": "px", "cx_px": "px", "cy_px": "px"}  # the others are dimensionless
SMALL_WIDTH_PX = 640  # each overlay photo: a few dozen photos stay a page of ~100 kB images each


def overlay_image(image: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
    """(downsampled image, (W, H) of the original): what the report keeps of a photo, not the full frame."""
    return downsample(image, SMALL_WIDTH_PX), (image.shape[1], image.shape[0])


def _overlay(small: np.ndarray, size: tuple[int, int], used_uv: np.ndarray, rejected_uv: np.ndarray,
             refused_uv: np.ndarray, title: str) -> bytes:  # fmt: skip
    w, h = size
    fig, ax = plt.subplots(figsize=(6.4, 6.4 * h / w + 0.5))
    ax.imshow(small, cmap="gray", vmin=0, vmax=1, extent=(-0.5, w - 0.5, h - 0.5, -0.5), interpolation="none")
    for uv, style, label in (
        (used_uv, dict(marker="o", mfc="none", mec="lime", ms=5, mew=0.8, ls=""), "used"),
        (rejected_uv, dict(marker="x", color="red", ms=8, mew=1.5, ls=""), "rejected by the adjustment"),
        (refused_uv, dict(marker="+", color="orange", ms=8, mew=1.2, ls=""), "refused by the detector"),
    ):
        if len(uv):
            ax.plot(uv[:, 0], uv[:, 1], **style, label=f"{label} ({len(uv)})")
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_title(title, fontsize=9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="lower right", framealpha=0.8)
    return png_bytes(fig, dpi=90)


def _residual_field(cal, names, sizes) -> bytes:
    """Residual vectors (measured - adjusted) over the image, per camera, scaled so the RMS is 3 % of the width."""
    n = len(names.cameras)
    fig, axes = plt.subplots(1, n, figsize=(6.0 * n, 4.2), squeeze=False)
    res, net = cal.result.residuals_px, cal.network
    for c, name in enumerate(names.cameras):
        ax = axes[0, c]
        mine = net.camera_of_photo[net.photo] == c
        uv, v = net.uv_px[mine], res[mine]
        w, h = sizes[name]
        rms = float(np.sqrt(np.mean(v**2))) or 1.0
        scale = 0.03 * w / rms
        ax.quiver(uv[:, 0], uv[:, 1], v[:, 0] * scale, -v[:, 1] * scale, angles="xy", scale_units="xy", scale=1,
                  width=0.002, color="tab:blue")  # fmt: skip
        ax.set_xlim(0, w)
        ax.set_ylim(h, 0)
        ax.set_aspect("equal")
        ax.set_title(f"camera {name}: residuals x {scale:.0f} (RMS {rms:.3f} px per coordinate)", fontsize=9)
    return png_bytes(fig)


def _check_figure(cal) -> bytes:
    ck = cal.check
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    x = np.arange(3)
    ax.errorbar(x, np.ones(3), yerr=[1 - ck.lo, ck.hi - 1], fmt="none", ecolor="grey", capsize=6,
                label="95 % interval under the model")  # fmt: skip
    ax.plot(x, ck.ratio, "o", color="tab:blue", label="check-point RMSE / predicted")
    ax.set_xticks(x, AXES)
    ax.axhline(1.0, color="k", lw=0.5)
    ax.set_ylabel("ratio")
    ax.legend(fontsize=8)
    return png_bytes(fig)


def _systematic_evidence(diag) -> list[str]:
    """Lines that say which systematic effect the check points show (calibration/diagnostics.py)."""
    se = 1.0 / np.sqrt(max(diag.neighbour_pairs, 1))
    lines = [
        f"- neighbouring image points have correlated residuals: ρ = {diag.neighbour_rho[0]:.2f} in u and "
        f"{diag.neighbour_rho[1]:.2f} in v over {diag.neighbour_pairs} pairs (independent errors: 0 ± {se:.2f}). "
        "A smooth error pattern the model lacks (distortion beyond k1–k3, p1, p2, or a warped field) makes the "
        "adjustment's covariance, which takes the errors as independent, too optimistic.",
        "- mean error per axis: " + ", ".join(f"{a} {significant(m)} m ({t:+.1f} σ)" for a, m, t in
                                              zip(AXES, diag.mean_m, diag.mean_t))
        + "; beyond ±3 σ is a shift of the field the photos do not share.",
        "- scale error per axis (errors against position from the field's centre): "
        + ", ".join(f"{a} {s * 1e3:+.2f}‰ ({t:+.1f} σ)" for a, s, t in zip(AXES, diag.scale, diag.scale_t)
                    if np.isfinite(s))
        + "; beyond ±3 σ the field is not at the stated scale (a print or monitor scaled).",
    ]  # fmt: skip
    if diag.bowl_share is not None:
        lines.append(
            f"- out of the field's plane the errors have RMS {significant(diag.out_of_plane_rms_m)} m against a "
            f"predicted {significant(diag.out_of_plane_sigma_m)} m; a bowl a + b ρ² (ρ from the centre) explains "
            f"{100 * diag.bowl_share:.0f} % of their spread: a high share with a large RMS says the field is not "
            "flat (a bent print), which no camera parameter absorbs."
        )
    return lines


@dataclass(frozen=True)
class Twin:
    """The twin's part of the report: comparison rows (calibration/twin_comparison.py) or None, a note when it was
    not rendered, and {photo: overlay_image(...)} of the renders."""

    rows: list[dict] | None = None
    note: str = ""
    shown: dict = dataclass_field(default_factory=dict)


def _twin_section(twin: Twin, overlays: dict, figures: dict) -> list[str]:
    md = ["## Synthetic twin {#twin}", ""]
    if twin.rows is None:
        return md + [f"The twin was {twin.note}.", ""]
    md += [
        "The estimated network (poses, interior orientation, distortion, the field) rendered with Mitsuba and "
        "measured and adjusted again. The twin's truth is the real estimate: twin − real in the twin's σ says "
        "whether the adjustment recovers its own network; where the real figures are larger, the difference is what "
        "the model and the sensor model leave out.",
        "",
        "| quantity | real | twin | twin − real | twin / real | (twin − real) / σ |",
        "|---|---|---|---|---|---|",
    ]
    for r in twin.rows:
        cells = [significant(r[k], d) if isinstance(r.get(k), float) else str(r.get(k, "–"))
                 for k, d in (("real", 6), ("twin", 6), ("twin_minus_real", 3))]  # fmt: skip
        ratio = f"{r['ratio']:.2f}" if "ratio" in r else "–"
        z = f"{r['twin_minus_real_sigma']:+.2f}" if "twin_minus_real_sigma" in r else "–"
        unit = f" ({r['unit']})" if r["unit"] else ""
        md.append(f"| {r['quantity']}{unit} | {cells[0]} | {cells[1]} | {cells[2]} | {ratio} | {z} |")
    md.append("")
    first = next(iter(twin.shown), None)
    if first is not None:
        (real, size), (synthetic, _) = overlays[first], twin.shown[first]
        fig, axes = plt.subplots(1, 2, figsize=(11.0, 11.0 * size[1] / size[0] / 2 + 0.6))
        for ax, img, title in ((axes[0], real, f"{first} (real)"), (axes[1], synthetic, "its twin")):
            ax.imshow(img, cmap="gray", vmin=0, vmax=1, interpolation="none")
            ax.set_title(title, fontsize=9)
            ax.set_axis_off()
        figures["twin.png"] = png_bytes(fig)
        md += [f"![{first} and its twin, side by side](figures/twin.png){{#fig-twin}}", ""]
    return md


def photos_report(config, cal, photos, skipped, field, names, result: dict, sizes: dict, overlays: dict,
                  refused: dict, twin: Twin = Twin()):  # fmt: skip
    """(Markdown, HTML, {figure file: PNG bytes}). sizes: camera name -> (W, H) of its photos; overlays: photo name
    -> overlay_image(...); refused: photo name -> (k, 2) candidates the detector refused; twin: the synthetic twin's
    comparison."""
    figures: dict[str, bytes] = {}
    md = [f"# Photos: {config.name}", ""]
    md.append(
        f"{result['n_photos_used']} photos used, {result['n_photos_skipped']} skipped; "
        f"{result['n_image_points']} image points, {result['n_rejected']} rejected (|standardized residual| > "
        f"{config.rejection_k:g}). Reprojection RMS **{result['reprojection_rms_px']:.3f} px** (OpenCV's: √mean "
        f"|e|² per point; {result['rms_per_coordinate_px']:.3f} px per coordinate), σ̂0 "
        f"{result['sigma0_px']:.3f} px, redundancy {result['redundancy']}."
    )
    ck = cal.check
    if ck is not None:
        verdict = CONSISTENT if ck.inside.all() else "inconsistent"
        md.append("")
        md.append(
            f"Check points ({len(ck.point)}): RMSE / predicted = "
            + ", ".join(f"{a} {r:.2f} ({lo:.2f}–{hi:.2f})" for a, r, lo, hi in zip(AXES, ck.ratio, ck.lo, ck.hi))
            + f": **{verdict}** with the adjustment's covariance at σ̂0."
        )
    if "variance_test" in result:
        vt = result["variance_test"]
        md += ["", f"Global test of σ̂0² against the a-priori σ = {config.image_sigma_px:g} px: σ̂0²/σ² = "
               f"{vt['sigma0_sq_hat']:.3f}, interval {vt['interval'][0]:.3f}–{vt['interval'][1]:.3f}, p = "
               f"{vt['p']:.3g}."]  # fmt: skip
    md += ["", "## Cameras {#cameras}", ""]
    for name in names.cameras:
        cam = result["cameras"][name]
        md += [f"### {name}", "", "| parameter | value | σ |", "|---|---|---|"]
        for p in INTRINSICS:
            s = cam.get(f"sigma_{p}")
            md.append(f"| {p} | {cam[p]:.6g} {_UNITS.get(p, '')} | {'fixed' if s is None else f'{s:.3g}'} |")
        if "c_mm" in cam:
            md.append(f"| c | {cam['c_mm']:.4f} mm | |")
        if "max_correlation" in cam:
            mc = cam["max_correlation"]
            strong = cam.get("strong_correlations", [])
            listed = ", ".join(f"{c['between'][0]}–{c['between'][1]} {c['r']:+.3f}" for c in strong)
            tail = f"; |r| ≥ 0.9: {listed}." if strong else "."
            md += ["", f"Largest correlation: {mc['between'][0]}–{mc['between'][1]} r = {mc['r']:+.3f}{tail} The full "
                   "matrix is in summary.json."]  # fmt: skip
        md.append("")
    for rig in result["rig"]:
        md += [f"Rig: {rig['camera']} relative to {rig['reference']}: baseline {rig['baseline']:.5g} ± "
               f"{rig['sigma_baseline']:.2g} (the field's unit), rotation {rig['rotation_deg']:.4f}° ± "
               f"{rig['sigma_rotation_deg']:.2g}°.", ""]  # fmt: skip
    if ck is not None:
        figures["check_points.png"] = _check_figure(cal)
        unit, factor = length_unit(np.concatenate([ck.rmse_m, ck.predicted_m]) * 1e3)
        md += [
            "## Check points {#check-points}",
            "",
            f"| axis | RMSE ({unit}) | predicted ({unit}) | ratio | 95 % interval | ν | p |",
            "|---|---|---|---|---|---|---|",
        ]
        for a in range(3):
            rmse, pred = (significant(v * 1e3 * factor) for v in (ck.rmse_m[a], ck.predicted_m[a]))
            md.append(
                f"| {AXES[a]} | {rmse} | {pred} | {ck.ratio[a]:.2f} | {ck.lo[a]:.2f}–{ck.hi[a]:.2f} | {ck.nu[a]:.1f} | "
                f"{ck.p[a]:.3g} |"
            )
        md += ["", "![Check-point RMSE over its prediction per axis](figures/check_points.png){#fig-check-points}", ""]
        if not ck.inside.all():
            md += (
                ["Where the ratio leaves its interval, the evidence:", ""]
                + _systematic_evidence(diagnostics(cal, field))
                + [""]
            )
    figures["residuals.png"] = _residual_field(cal, names, sizes)
    md += ["## Residuals {#residuals}", "", "![Image residuals per camera](figures/residuals.png){#fig-residuals}", ""]
    md += ["## Photos {#photos}", "", "| photo | camera | points | rejected | RMS (px) |", "|---|---|---|---|---|"]
    rejected_at = cal.all_points.photo[cal.rejected]
    for i, p in enumerate(photos):
        mine = cal.network.photo == i
        res = cal.result.residuals_px[mine]
        rms = reprojection_rms_px(res) if res.size else float("nan")
        md.append(f"| {p.name} | {names.cameras[p.camera]} | {int(mine.sum())} | {int((rejected_at == i).sum())} | "
                  f"{rms:.3f} |")  # fmt: skip
    for p in skipped:
        md.append(f"| {p.name} | {p.camera} | skipped: {p.reason} | | |")
    md.append("")
    if config.twin is not None:
        md += _twin_section(twin, overlays, figures)
    for i, p in enumerate(photos + skipped):
        small, size = overlays[p.name]
        if i < len(photos):
            mine = cal.network.photo == i
            used = cal.network.uv_px[mine]
            rej = cal.all_points.uv_px[cal.rejected[rejected_at == i]]
        else:
            used, rej = p.uv_px, np.zeros((0, 2))
        fname = f"photo_{i:03d}.png"
        figures[fname] = _overlay(small, size, used, rej, refused.get(p.name, np.zeros((0, 2))), p.name)
        md += [f"![Detections in {p.name}](figures/{fname}){{#fig-photo-{i:03d}}}", ""]
    text = "\n".join(md)
    return text, markdown_to_html(text, figures, f"Photos: {config.name}", verdict_class), figures
