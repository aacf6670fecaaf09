"""Per-point error ellipses: each target's predicted 95 % ellipse against its measured error, over the test
object's planes. Pure: arrays in, PNG bytes out."""

from __future__ import annotations

import numpy as np
from matplotlib.collections import EllipseCollection
from scipy import stats

from .figures import plt, png_bytes
from .markdown import length_unit
from .point_errors import ellipse_axes, mahalanobis2

# the two error components of each row: (X, Z) across the line of sight, (X, Y) with the depth
_ROWS = (((0, 2), "X →, Z ↑"), ((0, 1), "X →, Y (depth) ↑"))
_FILL = 0.4  # the median ellipse's semi-major axis is drawn this fraction of the targets' spacing


def _spacing_m(xz_m: np.ndarray) -> float:
    """Median distance of a target to its nearest neighbour on the same plane (the drawing's unit)."""
    if len(xz_m) < 2:
        return 1.0
    d = np.linalg.norm(xz_m[:, None] - xz_m[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return float(np.median(d.min(axis=1)))


def scale_bar(scale_m_per_mm: float, typical_mm: float) -> str:
    """'10 µm ≈ 0.33 m': a round error length near typical_mm (1, 2 or 5 of a power of ten) and how long it is
    drawn, in the unit that keeps its digits (markdown.length_unit)."""
    exponent = np.floor(np.log10(typical_mm)) if typical_mm > 0 else 0.0
    mantissa = typical_mm / 10**exponent
    length_mm = float(min((1, 2, 5, 10), key=lambda m: abs(m - mantissa)) * 10**exponent)
    unit, factor = length_unit(length_mm)
    return f"{length_mm * factor:g} {unit} ≈ {length_mm * scale_m_per_mm:.2g} m"


def error_ellipses(points_m: np.ndarray, errors_mm: np.ndarray, cov_mm2: np.ndarray, plane: np.ndarray,
                   planes_y_m, title: str) -> bytes:  # fmt: skip
    """One column per plane, two rows: at each target's (X, Z) position its predicted 95 % ellipse (grey) of
    the (X, Z) error (top) and the (X, Y) error (bottom), and its measured error as an arrow at the same scale,
    red when it lies outside the ellipse (5 % of them when the prediction is right).

    points_m: (N, 3) true points; errors_mm: (N, 3) measured (triangulated − true); cov_mm2: (N, 3, 3) predicted;
    plane: (N,) plane index.
    """
    n_planes = len(planes_y_m)
    fig, axs = plt.subplots(2, n_planes, figsize=(4.2 * n_planes, 7.4), squeeze=False)
    spacing = _spacing_m(points_m[:, [0, 2]][plane == np.bincount(plane).argmax()]) if len(plane) else 1.0
    limit = stats.chi2.ppf(0.95, 2)
    summary = []
    for row, ((a, b), what) in enumerate(_ROWS):
        sub = cov_mm2[:, [a, b]][:, :, [a, b]]
        width, height, angle = ellipse_axes(sub)
        typical_mm = float(np.median(width)) / 2 or 1.0
        scale = _FILL * spacing / typical_mm  # m of drawing per mm of error
        outside = mahalanobis2(errors_mm[:, [a, b]], sub) > limit
        summary.append(f"{what}: {int((~outside).sum())} of {len(outside)} inside")
        for k, ax in enumerate(axs[row]):
            on = plane == k
            xy = points_m[on][:, [0, 2]]
            ax.add_collection(EllipseCollection(width[on] * scale, height[on] * scale, angle[on], units="xy",
                                                offsets=xy, offset_transform=ax.transData, facecolors="0.85",
                                                edgecolors="0.45", linewidths=0.5))  # fmt: skip
            for bad, col in ((False, "tab:blue"), (True, "tab:red")):
                sel = outside[on] == bad
                ax.quiver(xy[sel, 0], xy[sel, 1], errors_mm[on][sel, a], errors_mm[on][sel, b], color=col,
                          angles="xy", scale_units="xy", scale=1 / scale, width=0.004)  # fmt: skip
            ax.plot(xy[:, 0], xy[:, 1], ".", color="k", ms=1.5)
            ax.set_title(f"plane {k + 1} (Y = {planes_y_m[k]:g} m): {int((~outside[on]).sum())} of {int(on.sum())} "
                         "inside", fontsize=8)  # fmt: skip
            ax.set_aspect("equal", adjustable="datalim")
            ax.margins(0.12)  # room for the outer targets' ellipses
            ax.autoscale_view()
            ax.grid(alpha=0.3)
            ax.set_xlabel("X (m)")
        axs[row][0].set_ylabel(f"{what} error; {scale_bar(scale, typical_mm)}\nat the target's Z (m)", fontsize=8)
    fig.suptitle(f"{title}: predicted 95 % ellipses (grey) against the measured errors (arrows; red: outside); "
                 + "; ".join(summary), fontsize=9)  # fmt: skip
    fig.tight_layout()
    return png_bytes(fig)
