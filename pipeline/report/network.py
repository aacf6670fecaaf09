"""The network of a case seen from above (object X–Y plane): the stations, their viewing directions and covered
width, the targets on their planes and the rays to the measured ones, with the numbers a photogrammetrist
judges a stereo network by: base B, distance D, B/D and the intersection angles. Pure."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .figures import plt, png_bytes


@dataclass(frozen=True)
class CaseNetwork:
    """One case's geometry. stations_m: (k, 3) projection centres; axes: (k, 3) unit viewing directions (the
    optical axes); edges: (k, 2, 3) unit directions of the covered film's left and right edge (z = 0);
    targets_m: (T, 3) every target; measured: (T,) bool, the targets triangulated (detected on both photos)."""

    name: str
    stations_m: np.ndarray
    axes: np.ndarray
    edges: np.ndarray
    targets_m: np.ndarray
    measured: np.ndarray


def case_network(name: str, exposures, targets_m: np.ndarray, measured: np.ndarray) -> CaseNetwork:
    """The CaseNetwork of camera.exposure.Exposure objects (a camera looks along −y_c; film x = −c x_c / y_c, so
    the covered film's edge x = ±w/2 is the camera-frame direction (±w / 2c, −1, 0))."""
    axes, edges = [], []
    for e in exposures:
        r = e.cam_from_object  # object direction of a camera-frame direction d_c: r.T @ d_c
        axes.append(r.T @ np.array([0.0, -1.0, 0.0]))
        half = e.coverage_mm[0] / (2 * e.c_mm)
        ends = np.array([[-half, -1.0, 0.0], [half, -1.0, 0.0]]) @ r
        edges.append(ends / np.linalg.norm(ends, axis=1, keepdims=True))
    return CaseNetwork(name=name, stations_m=np.array([e.position_m for e in exposures], dtype=float),
                       axes=np.array(axes), edges=np.array(edges), targets_m=np.asarray(targets_m, dtype=float),
                       measured=np.asarray(measured, dtype=bool))  # fmt: skip


@dataclass(frozen=True)
class NetworkNumbers:
    """base_m: distance of the first two stations; distance_m: mean depth of the measured targets from the base's
    midpoint along the mean viewing direction; b_over_d; angle_deg: the rays' intersection angle at the measured
    targets' centroid, angle_range_deg: (2,) its least and largest over the measured targets."""

    base_m: float
    distance_m: float
    b_over_d: float
    angle_deg: float
    angle_range_deg: tuple[float, float]


def _angles_deg(c1: np.ndarray, c2: np.ndarray, points_m: np.ndarray) -> np.ndarray:
    a, b = c1 - points_m, c2 - points_m
    cos = np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def network_numbers(net: CaseNetwork) -> NetworkNumbers:
    """B, D, B/D and intersection angles of the first two stations over the measured targets (every target
    when none is measured)."""
    c1, c2 = net.stations_m[0], net.stations_m[1]
    pts = net.targets_m[net.measured] if net.measured.any() else net.targets_m
    axis = net.axes[:2].mean(axis=0)
    axis /= np.linalg.norm(axis)
    base = float(np.linalg.norm(c2 - c1))
    distance = float(np.mean((pts - (c1 + c2) / 2) @ axis))
    per_point = _angles_deg(c1, c2, pts)
    centre = float(_angles_deg(c1, c2, pts.mean(axis=0)[None])[0])
    return NetworkNumbers(base_m=base, distance_m=distance, b_over_d=base / distance, angle_deg=centre,
                          angle_range_deg=(float(per_point.min()), float(per_point.max())))  # fmt: skip


_STATION_COLOURS = ("tab:red", "tab:purple", "tab:brown", "tab:pink")


def _panel(ax, net: CaseNetwork) -> None:
    t = net.targets_m
    ax.plot(t[~net.measured, 0], t[~net.measured, 1], ".", color="0.75", ms=3, label="target, not measured")
    ax.plot(t[net.measured, 0], t[net.measured, 1], ".", color="tab:blue", ms=4, label="target, measured")
    nums = network_numbers(net)
    pts = t[net.measured] if net.measured.any() else t
    centroid = pts.mean(axis=0)
    y_far = float(t[:, 1].min())
    for k, (c, axis, edges) in enumerate(zip(net.stations_m, net.axes, net.edges)):
        col = _STATION_COLOURS[k % len(_STATION_COLOURS)]
        ax.plot(c[0], c[1], "v", color=col, ms=9, zorder=4, label=f"station {k + 1}")
        ax.annotate("", xy=(c[0] + axis[0] * 0.25 * nums.distance_m, c[1] + axis[1] * 0.25 * nums.distance_m),
                    xytext=(c[0], c[1]), arrowprops={"arrowstyle": "->", "color": col, "lw": 1.5})  # fmt: skip
        for d in edges:  # the covered width, drawn to the farthest plane
            if d[1] < 0:
                s = (y_far - c[1]) / d[1]
                ax.plot([c[0], c[0] + s * d[0]], [c[1], c[1] + s * d[1]], color=col, lw=0.6, alpha=0.6)
        ax.plot([c[0], centroid[0]], [c[1], centroid[1]], "--", color=col, lw=0.8)
    ax.set_title(f"case {net.name}: B = {nums.base_m:.3g} m, D = {nums.distance_m:.3g} m, B/D = {nums.b_over_d:.2f}\n"
                 f"intersection angle {nums.angle_deg:.1f}° at the centroid "
                 f"({nums.angle_range_deg[0]:.1f}–{nums.angle_range_deg[1]:.1f}°)", fontsize=8)  # fmt: skip
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m), depth")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)


MAX_PANELS = 20  # a plan view per case up to this many; a config with more shows its first MAX_PANELS


def plan_view(networks: list[CaseNetwork]) -> bytes:
    """The plan view of every case (up to MAX_PANELS), one panel each: targets, stations with their viewing
    directions (arrows), the covered width (thin lines) and the rays to the measured targets' centroid
    (dashed); B, D, B/D and the intersection angles in each title."""
    shown = networks[:MAX_PANELS]
    cols = min(len(shown), 4)
    rows = -(-len(shown) // cols)
    fig, axs = plt.subplots(rows, cols, figsize=(4.3 * cols, 4.2 * rows), squeeze=False)
    for ax, net in zip(axs.ravel(), shown):
        _panel(ax, net)
    for ax in axs.ravel()[len(shown) :]:
        ax.set_visible(False)
    handles, labels = axs[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False,
               bbox_to_anchor=(0.5, -0.02))  # fmt: skip
    more = f" (the first {MAX_PANELS} of {len(networks)} cases)" if len(networks) > MAX_PANELS else ""
    fig.suptitle(f"The network seen from above (object X–Y){more}: stations, viewing directions, covered width")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return png_bytes(fig)
