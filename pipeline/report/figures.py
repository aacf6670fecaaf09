"""Report figures as PNG bytes (matplotlib, Agg). Pure: arrays in, bytes out; the run folder writes them."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

AXES = ("X", "Y", "Z")
COLOURS = ("tab:blue", "tab:orange", "tab:green")


def png_bytes(fig, dpi: int = 110) -> bytes:
    """The figure as PNG bytes, then closed. No Software entry: the same figure gives the same bytes whatever
    matplotlib wrote it (Agg writes no date)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def ratio_plot(cases: list[str], ratio: np.ndarray, lo: np.ndarray, hi: np.ndarray, title: str,
               band: tuple[float, float] | None = None) -> bytes:  # fmt: skip
    """Measured / predicted per case and axis with the 95 % interval under the prediction, and the acceptance
    band (lo, hi) shaded across the plot.

    ratio, lo, hi: (C, 3). The interval is drawn around 1 (where the ratio should fall when the prediction is
    right), the ratio as a point, hollow when it lies outside its interval.
    """
    fig, ax = plt.subplots(figsize=(max(6.0, 0.45 * len(cases) + 2), 3.8))
    x = np.arange(len(cases))
    if band is not None:
        ax.axhspan(band[0], band[1], color="tab:green", alpha=0.10, lw=0,
                   label=f"agreement band {band[0]:.2f}–{band[1]:.2f}")  # fmt: skip
    for k, (axis, col) in enumerate(zip(AXES, COLOURS)):
        off = (k - 1) * 0.22
        ax.vlines(x + off, lo[:, k], hi[:, k], color=col, alpha=0.35, lw=5)
        inside = (ratio[:, k] >= lo[:, k]) & (ratio[:, k] <= hi[:, k])
        ax.plot(x[inside] + off, ratio[inside, k], "o", color=col, ms=4, label=f"σ{axis} measured / predicted")
        ax.plot(x[~inside] + off, ratio[~inside, k], "o", mfc="white", mec=col, mew=1.5, ms=5)
    ax.vlines([], [], [], color="0.55", alpha=0.6, lw=5, label="95 % interval under the prediction (per axis)")
    ax.plot([], [], "o", mfc="white", mec="0.3", mew=1.5, ms=5, label="outside its interval")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xticks(x, cases)
    ax.set_xlabel("case")
    ax.set_ylabel("measured / predicted")
    ax.set_title(title)
    ax.legend(ncol=3, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.18), frameon=False)
    ax.grid(alpha=0.3)
    return png_bytes(fig)


def error_vectors(points_m: np.ndarray, errors_mm: np.ndarray, plane: np.ndarray, planes_y_m, title: str) -> bytes:
    """Triangulation error vectors (X, Z components) drawn at each target, one panel per plane; colour = Y error.

    points_m: (N, 3) true points; errors_mm: (N, 3); plane: (N,) plane index.
    """
    n = len(planes_y_m)
    span = np.ptp(points_m[:, [0, 2]], axis=0) if len(points_m) else np.ones(2)
    if span[0] > 2 * span[1]:  # a wide field: the planes one above the other, each as wide as the figure
        fig, axs = plt.subplots(n, 1, figsize=(8.4, n * (6.6 * span[1] / span[0] + 1.1) + 0.7), sharex=True,
                                squeeze=False)  # fmt: skip
        axs = axs.T
    else:
        fig, axs = plt.subplots(1, n, figsize=(4.2 * n, 3.6), sharey=True, squeeze=False)
    scale = np.percentile(np.hypot(errors_mm[:, 0], errors_mm[:, 2]), 90) or 1.0
    vmax = np.abs(errors_mm[:, 1]).max() or 1.0
    for k, ax in enumerate(axs[0]):
        on = plane == k
        if on.any():
            q = ax.quiver(points_m[on, 0], points_m[on, 2], errors_mm[on, 0], errors_mm[on, 2], errors_mm[on, 1],
                          cmap="coolwarm", clim=(-vmax, vmax), angles="xy", scale_units="xy",
                          scale=scale / 0.8)  # fmt: skip
        ax.set_title(f"plane {k + 1} (Y = {planes_y_m[k]:g} m), {int(on.sum())} points", fontsize=9)
        ax.set_xlabel("X (m)")
        ax.set_aspect("equal", adjustable="box")  # datalim with a shared axis shrank a wide field's X to its Z range
        ax.grid(alpha=0.3)
    for ax in axs[0] if span[0] > 2 * span[1] else axs[0][:1]:
        ax.set_ylabel("Z (m)")
    if plane.size:
        fig.colorbar(q, ax=axs[0].tolist(), label="Y error (mm)")
    fig.suptitle(f"{title}: arrows = (X, Z) error, {scale:.2g} mm ≈ 0.8 m")
    return png_bytes(fig)


def residual_histogram(residuals_um: np.ndarray, sigma_um: float, title: str) -> bytes:
    """Histogram of image residuals (detected - true film coordinates, µm) with the N(0, sigma) density."""
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    r = residuals_um[np.isfinite(residuals_um)]
    lim = max(4 * sigma_um, np.percentile(np.abs(r), 99.5)) if r.size else 1.0
    ax.hist(r, bins=60, range=(-lim, lim), density=True, color="tab:gray", alpha=0.7, label=f"{r.size} coordinates")
    t = np.linspace(-lim, lim, 400)
    ax.plot(
        t, np.exp(-0.5 * (t / sigma_um) ** 2) / (sigma_um * np.sqrt(2 * np.pi)), "k", label=f"N(0, {sigma_um:.3g} µm)"
    )
    ax.set_xlabel("detected − true film coordinate (µm)")
    ax.set_ylabel("density")
    ax.set_title(title)
    ax.legend(fontsize=8)
    return png_bytes(fig)


def orientation_map(grid_x_m, grid_z_m, m_plan_mm, m_height_mm, control_xz_m, check_xz_m, check_errors_mm,
                    title: str) -> bytes:  # fmt: skip
    """Two panels over the model in object (X, Z): Hallert's predicted plan m as contours with the check points'
    measured (X, Z) errors as arrows, and his height m with the check points coloured by their measured depth (Y)
    error. grid_*: (G, H) mesh; m_*: (G, H) mm; control_xz_m: (n, 2); check_xz_m: (M, 2); check_errors_mm: (M, 3).
    Targets of several planes at one plan position overlap: the control is drawn on top."""
    fig, (ax_p, ax_h) = plt.subplots(1, 2, figsize=(12.0, 5.2))
    for ax, m, what in ((ax_p, m_plan_mm, "plan (X, Z)"), (ax_h, m_height_mm, "height (depth Y)")):
        cs = ax.contourf(grid_x_m, grid_z_m, m, levels=12, cmap="Greys", alpha=0.55)
        ax.contour(grid_x_m, grid_z_m, m, levels=cs.levels, colors="k", linewidths=0.4, alpha=0.6)
        fig.colorbar(cs, ax=ax, orientation="horizontal", pad=0.14, shrink=0.8, label=f"Hallert m, {what} (mm)")
        ax.set_xlabel("X (m)")
        ax.set_ylabel("Z (m)")
        ax.set_aspect("equal", adjustable="box")
        ax.grid(alpha=0.3)
    e = check_errors_mm
    scale = float(np.percentile(np.hypot(e[:, 0], e[:, 2]), 90)) if len(e) else 1.0
    extent = float(np.ptp(np.concatenate([check_xz_m[:, 0], control_xz_m[:, 0]]))) or 1.0
    arrow_m = 0.08 * extent  # the 90th-percentile error drawn this long
    ax_p.quiver(check_xz_m[:, 0], check_xz_m[:, 1], e[:, 0], e[:, 2], color="tab:blue", angles="xy",
                scale_units="xy", scale=(scale or 1.0) / arrow_m, label="check: measured (X, Z) error")  # fmt: skip
    ax_p.set_title(f"plan: arrows {scale:.2g} mm ≈ {arrow_m:.2g} m", fontsize=9)
    vmax = float(np.abs(e[:, 1]).max()) if len(e) else 1.0
    sc = ax_h.scatter(check_xz_m[:, 0], check_xz_m[:, 1], c=e[:, 1], cmap="coolwarm", vmin=-vmax, vmax=vmax, s=30,
                      edgecolors="k", linewidths=0.3, zorder=3, label="check: measured Y error")  # fmt: skip
    fig.colorbar(sc, ax=ax_h, shrink=0.8, label="measured Y error (mm)")
    ax_h.set_title("height: check points coloured by their error", fontsize=9)
    for ax in (ax_p, ax_h):
        ax.plot(control_xz_m[:, 0], control_xz_m[:, 1], "^", color="tab:red", ms=8, zorder=4, label="control")
    ax_p.legend(fontsize=7, loc="upper right")
    fig.suptitle(title)
    return png_bytes(fig)
