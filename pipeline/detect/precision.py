"""The detector's precision against truth: matching detections to true targets, errors, and the report."""

from __future__ import annotations

import math

import numpy as np

from .detector import ImageDetections


def evaluate(result: ImageDetections, truth: dict[str, np.ndarray], pitch_um: float, crlb_fn=None) -> dict:
    """Precision of one image's detections against its truth (truth.csv columns as arrays).

    A detection is *correct* when it lies within max(3 px, radius / 2) of its id's true centre,
    *misidentified* when it lies there for another target, *false* otherwise. Errors are statistics over every
    correct detection, the "hidden accepted" ones included (truth flags part of the plate as covered, the
    detector measured it anyway): triangulation uses them, so the precision must cover them. crlb_fn(centre_px
    (2,), m_px (2, 2)) → (2, 2) Cramér–Rao bound of that detection's disc (None: not computed).
    """
    tid = np.asarray(truth["target_id"], dtype=int)
    tuv = np.column_stack([truth["u_px"], truth["v_px"]]).astype(float)
    visible = np.asarray(truth["visible"]).astype(bool)
    in_image = np.asarray(truth.get("in_image", visible)).astype(bool)
    row_of = {int(t): k for k, t in enumerate(tid)}
    errors, shapes, sig = [], [], []
    found = set()
    n_false = n_misid = n_hidden = 0
    for d in result.detections:
        tol = max(3.0, 0.5 * d.quality.get("radius_px", 0.0))
        k = row_of.get(d.target_id)
        dist_own = np.hypot(*(tuv[k] - (d.u_px, d.v_px))) if k is not None else np.inf
        if dist_own <= tol:
            errors.append((d.u_px - tuv[k, 0], d.v_px - tuv[k, 1]))
            m = d.m_px if d.m_px is not None else d.quality.get("radius_px", np.nan) * np.eye(2)
            shapes.append((np.array([d.u_px, d.v_px]), m))
            sig.append(np.sqrt(np.diag(d.cov_px2)))
            if visible[k]:
                found.add(d.target_id)
            else:
                n_hidden += 1  # right place, but truth says part of it is hidden: counted apart, measured all the same
            continue
        cand = np.flatnonzero(in_image)
        near = cand[np.argmin(np.hypot(*(tuv[cand] - (d.u_px, d.v_px)).T))] if len(cand) else None
        if near is not None and np.hypot(*(tuv[near] - (d.u_px, d.v_px))) <= tol:
            n_misid += 1
        else:
            n_false += 1
    err = np.asarray(errors, dtype=float).reshape(-1, 2)
    n_vis = int(visible.sum())
    out = {
        "n_visible": n_vis,
        "n_detected": len(result.detections),
        "n_found": len(found),
        "found_fraction": len(found) / n_vis if n_vis else float("nan"),
        "n_misidentified": n_misid,
        "n_false": n_false,
        "n_hidden_accepted": n_hidden,
        "n_rejected": len(result.rejections),
        "noise_sigma": result.noise_sigma,
    }
    for ax, k in (("u", 0), ("v", 1)):
        e = err[:, k]
        mean = float(e.mean()) if len(e) else float("nan")
        rms = float(np.sqrt((e * e).mean())) if len(e) else float("nan")
        out[f"mean_{ax}_px"], out[f"rms_{ax}_px"] = mean, rms
        out[f"mean_{ax}_um"], out[f"rms_{ax}_um"] = mean * pitch_um, rms * pitch_um
        out[f"sigma_{ax}_px"] = float(np.sqrt(np.mean(np.asarray(sig)[:, k] ** 2))) if sig else float("nan")
    if crlb_fn is not None and shapes:
        bounds = np.array([np.diag(crlb_fn(c, m)) for c, m in shapes])  # (N, 2) per-axis variances
        for ax, k in (("u", 0), ("v", 1)):
            out[f"crlb_{ax}_px"] = float(np.sqrt(bounds[:, k].mean()))
            out[f"rms_over_crlb_{ax}"] = out[f"rms_{ax}_px"] / out[f"crlb_{ax}_px"]
            out[f"mean_over_crlb_{ax}"] = out[f"mean_{ax}_px"] / out[f"crlb_{ax}_px"]
        out["crlb_px"] = float(np.sqrt(bounds.mean()))
        rms2 = math.sqrt(0.5 * (out["rms_u_px"] ** 2 + out["rms_v_px"] ** 2))
        out["rms_over_crlb"] = rms2 / out["crlb_px"] if out["crlb_px"] > 0 else float("nan")
    return out


def report_markdown(config, summary: list[dict[str, object]], blur_sigma_px: float, noisy: bool) -> str:
    """Precision per image against truth, and the stage's done-when figures for the whole run."""

    def f(v, fmt="{:.4f}"):
        return "" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)

    lines = [
        f"# Detection precision — {config.name}",
        "",
        (
            f"Sensor: blur σ {blur_sigma_px} px, {'noise as configured' if noisy else 'no noise configured (CRLB 0)'}. "
            "Errors are detected minus true centre over correctly identified targets, hidden accepted ones "
            "included (triangulation uses them); the Cramér–Rao bound (CRLB) is the exact pixel-area bound of each "
            "detected disc's ellipse for this sensor, RMS over the targets."
        ),
        "",
        (
            "| case | exposure | found / visible | misid. | false | hidden acc. | rejected | mean u, v px "
            "| RMS u, v px | RMS u, v µm | σ̂ fit px | CRLB px | RMS / CRLB | MP/s | error |"
        ),
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        lines.append(
            f"| {r['case']} | {r['exposure']} | {r.get('n_found', '')} / {r.get('n_visible', '')} | "
            f"{r.get('n_misidentified', '')} | {r.get('n_false', '')} | {r.get('n_hidden_accepted', '')} | "
            f"{r.get('n_rejected', '')} | {f(r.get('mean_u_px'))}, {f(r.get('mean_v_px'))} | "
            f"{f(r.get('rms_u_px'))}, {f(r.get('rms_v_px'))} | {f(r.get('rms_u_um'), '{:.3f}')}, "
            f"{f(r.get('rms_v_um'), '{:.3f}')} | {f(r.get('sigma_u_px'))} | {f(r.get('crlb_px'))} | "
            f"{f(r.get('rms_over_crlb'), '{:.2f}')} | {f(r.get('megapixels_per_s'), '{:.1f}')} | {r.get('error', '')} |"
        )
    ok = [r for r in summary if not r.get("error") and "n_visible" in r]
    if ok:
        vis = sum(int(r["n_visible"]) for r in ok)
        found = sum(int(r["n_found"]) for r in ok)
        lines += [
            "",
            "## Done-when figures",
            "",
            f"- exposures measured: {len(ok)} of {len(summary)}",
            f"- found / visible: {found} / {vis} ({100 * found / max(vis, 1):.2f} %)",
            f"- misidentified: {sum(int(r['n_misidentified']) for r in ok)}; "
            f"false: {sum(int(r['n_false']) for r in ok)}",
            (
                f"- worst |mean| per axis: {max(max(abs(r['mean_u_px']), abs(r['mean_v_px'])) for r in ok):.4f} px; "
                f"worst RMS per axis: {max(max(r['rms_u_px'], r['rms_v_px']) for r in ok):.4f} px"
            ),
        ]
        ratios = [r["rms_over_crlb"] for r in ok if isinstance(r.get("rms_over_crlb"), float)]
        if ratios:
            lines.append(f"- RMS / CRLB: worst {max(ratios):.2f}, median {float(np.median(ratios)):.2f}")
    return "\n".join(lines) + "\n"
