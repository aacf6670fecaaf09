"""The detections over a downsampled photograph: each detected centre with its target id, and the rejected
candidates marked. Pure: the image array in, PNG bytes out."""

from __future__ import annotations

import cv2
import numpy as np

from .figures import plt, png_bytes

MAX_WIDTH_PX = 800  # the photo is shown at most this wide: 64-137 Mpx photos would make megabyte pages


def downsample(image: np.ndarray, max_width_px: int = MAX_WIDTH_PX) -> np.ndarray:
    """image (H, W) shrunk by area averaging (cv2.INTER_AREA: no aliasing of the discs' rims) to at most
    max_width_px wide, the aspect kept; an image already that small is returned as it is."""
    h, w = image.shape[:2]
    if w <= max_width_px:
        return image
    f = max_width_px / w
    return cv2.resize(image, (max_width_px, max(1, round(h * f))), interpolation=cv2.INTER_AREA)


def detections_overlay(image: np.ndarray, detected_uv_px: np.ndarray, detected_ids: np.ndarray,
                       rejected_uv_px: np.ndarray, title: str, max_width_px: int = MAX_WIDTH_PX) -> bytes:  # fmt: skip
    """image (H, W) grey, full resolution; detected_uv_px (N, 2) and rejected_uv_px (M, 2) in its OpenCV
    pixels (centres at integers); detected_ids (N,). The photo is downsampled (downsample) and drawn over the
    full-resolution pixel grid, so the marks need no rescaling."""
    h, w = image.shape[:2]
    small = downsample(image, max_width_px)
    top = float(np.iinfo(image.dtype).max) if np.issubdtype(image.dtype, np.integer) else float(image.max() or 1)
    fig, ax = plt.subplots(figsize=(8.0, 8.0 * h / w + 0.6))
    ax.imshow(small, cmap="gray", vmin=0, vmax=top, extent=(-0.5, w - 0.5, h - 0.5, -0.5), interpolation="none")
    det = np.asarray(detected_uv_px, dtype=float).reshape(-1, 2)
    rej = np.asarray(rejected_uv_px, dtype=float).reshape(-1, 2)
    ax.plot(det[:, 0], det[:, 1], "o", mfc="none", mec="lime", ms=7, mew=1.0, label=f"detected ({len(det)})")
    size = 6 if len(det) <= 150 else 3.5  # ids stay legible where they do not overlap
    for (u, v), t in zip(det, np.asarray(detected_ids)):
        ax.annotate(str(int(t)), (u, v), xytext=(4, 4), textcoords="offset points", color="yellow", fontsize=size)
    ax.plot(rej[:, 0], rej[:, 1], "x", color="red", ms=8, mew=1.5, label=f"rejected ({len(rej)})")
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title(f"{title} ({w} × {h} px shown at {small.shape[1]} × {small.shape[0]})", fontsize=9)
    ax.legend(fontsize=8, loc="lower right", framealpha=0.8)
    return png_bytes(fig, dpi=100)
