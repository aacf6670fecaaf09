"""The QQ plot of the normalised errors (measured error / predicted σ, per point and axis) against the
standard normal, with the pointwise 95 % band of a sample of that size. Pure: arrays in, PNG bytes out."""

from __future__ import annotations

import numpy as np

from .figures import AXES, COLOURS, plt, png_bytes
from .point_errors import normal_quantiles


def qq_plot(normalised: dict[str, np.ndarray], title: str) -> bytes:
    """One panel per entry of `normalised` (a label such as the noise mode -> (N, 3) errors / σ over X, Y, Z):
    each axis's sorted values against the standard normal quantiles, the line y = x where they fall when the
    prediction is right, and the 95 % band of one axis's sample (N values) about it."""
    fig, axs = plt.subplots(1, len(normalised), figsize=(4.6 * len(normalised), 4.4), squeeze=False)
    for ax, (label, z) in zip(axs[0], normalised.items()):
        z = np.asarray(z, dtype=float)
        n = len(z)
        if n:
            q, lo, hi = normal_quantiles(n)
            ax.fill_between(q, lo, hi, color="0.85", lw=0, label=f"95 % band ({n} values per axis)")
            for k, (axis, col) in enumerate(zip(AXES, COLOURS)):
                rms = float(np.sqrt(np.mean(z[:, k] ** 2)))
                ax.plot(q, np.sort(z[:, k]), ".", color=col, ms=3, label=f"{axis}: RMS {rms:.2f}")
            lim = float(max(np.abs(q).max(), np.nanmax(np.abs(z)))) * 1.05
            ax.plot([-lim, lim], [-lim, lim], "k", lw=0.8)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("standard normal quantile")
        ax.set_ylabel("measured error / predicted σ")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return png_bytes(fig)
