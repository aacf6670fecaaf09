"""Real photos against their synthetic twin, side by side: the twin is the estimated network rendered and measured
again, so its figures are what that network gives with a camera the model describes exactly (and the twin's
sensor); the real ones differ by what the model and the sensor model leave out. For the estimated parameters the
twin's truth is the real estimate: twin - real in the twin's sigma says whether the adjustment recovers its own
network. Pure: two summary.json dicts in, rows out."""

from __future__ import annotations

AXES = ("X", "Y", "Z")


def _row(quantity: str, real, twin, unit: str = "", sigma: float | None = None) -> dict:
    diff = None if real is None or twin is None else twin - real
    row = {"quantity": quantity, "unit": unit, "real": real, "twin": twin, "twin_minus_real": diff}
    row["ratio"] = twin / real if real not in (None, 0) and twin is not None else None
    row["twin_minus_real_sigma"] = diff / sigma if diff is not None and sigma and sigma > 0 else None
    return {k: v for k, v in row.items() if v is not None}  # a blank cell, not "None", where it does not apply


def comparison_rows(real: dict, twin: dict) -> list[dict]:
    """Rows quantity, unit, real, twin, twin - real, twin / real, (twin - real) / sigma_twin where it applies."""
    rows = [
        _row("reprojection RMS", real["reprojection_rms_px"], twin["reprojection_rms_px"], "px"),
        _row("sigma0", real["sigma0_px"], twin["sigma0_px"], "px"),
        _row("image points", real["n_image_points"], twin["n_image_points"]),
        _row("rejected", real["n_rejected"], twin["n_rejected"]),
    ]
    for name, cam in real["cameras"].items():
        other = twin["cameras"].get(name)
        if other is None:
            continue
        for key in cam.get("free", []):
            if key in other:
                rows.append(_row(f"{name} {key}", cam[key], other[key], "px" if key.endswith("_px") else "",
                                 other.get(f"sigma_{key}")))  # fmt: skip
    for r, t in zip(real.get("rig", []), twin.get("rig", [])):
        rows.append(_row(f"rig {r['camera']} baseline", r["baseline"], t["baseline"], "", t["sigma_baseline"]))
        rows.append(_row(f"rig {r['camera']} rotation", r["rotation_deg"], t["rotation_deg"], "deg",
                         t["sigma_rotation_deg"]))  # fmt: skip
    if "check_rmse_m" in real and "check_rmse_m" in twin:
        for a, axis in enumerate(AXES):
            rows.append(_row(f"check RMSE {axis}", real["check_rmse_m"][a], twin["check_rmse_m"][a], "m"))
        for a, axis in enumerate(AXES):
            rows.append(_row(f"check RMSE / predicted {axis}", real["check_ratio"][a], twin["check_ratio"][a]))
    return rows
