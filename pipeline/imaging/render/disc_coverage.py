"""Exact pixel coverage of the projected discs: the area of each pixel that a disc's image covers, computed by
Green's theorem along the exact image of the disc's rim (perspective and lens distortion included), to ~1e-12 of
a pixel. Pure numpy.

Why: a traced rim pixel is a sampled estimate of that area. At 4096 samples per pixel its error is ~1/4096 of a
pixel's area, and on 24 MP frames that sampling noise was 4 % of the detector's error variance, new in every
realisation and invisible to the detector's own covariance (docs/render.md, "Exact disc rims"). Where a pixel
holds only a white emitting disc edge and the black backing behind it, as every rim pixel of the emissive scene
does, its box-filtered radiance is black + (white - black) * covered area, and the area has a closed path: the
rim's image is the smooth closed curve gamma(t) = project(X0 + r (cos t, 0, sin t)), and for a pixel
[col, col + 1) x [row, row + 1) (Mitsuba pixel coordinates U = u + 0.5, V = v + 0.5)

    covered area = sum over the rim's arcs left of the pixel in its row of dV
                   + the integral of (col + 1 - U) dV over the arcs inside it,

the winding-number form of Green's theorem that scan-line font rasterisers accumulate. The rim is split at every
crossing of a pixel grid line, so that each arc lies in one pixel, and each arc's integral of U dV is taken by
Gauss-Legendre quadrature of the smooth U(t) V'(t).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...camera.exposure import Exposure
from ...testfield.grid import TestObject
from ...testfield.plates import PlateLayout, disc_rim_m, plate_points_m
from ...testfield.visibility import occlusion
from .truth import disc_rim_pixels, plate_outline_pixels

# Rim samples per pixel of its image's length, to find the grid-line crossings: with <= 1/4 px between samples
# and the rim split at the extrema of U and V, each sample interval crosses at most one line of each family.
SAMPLES_PER_PX = 4
# Arcs are also split at these many equal steps of t, so that a disc smaller than a pixel is still integrated
# in pieces short enough for the quadrature.
MIN_ARCS = 16
_GL_X, _GL_W = np.polynomial.legendre.leggauss(6)
_NEWTON_STEPS = 8
_BISECTION_STEPS = 50


class _Rims:
    """The image curves of a set of discs: gamma_k(t), t in [0, 2 pi), in Mitsuba pixel coordinates (U, V)."""

    def __init__(self, exposure: Exposure, centres_m: np.ndarray, radius_m: float):
        self.exposure = exposure
        self.centres_m = centres_m  # (K, 3)
        self.radius_m = radius_m

    def at(self, k: np.ndarray, t: np.ndarray, derivative: bool = False):
        """(M, 2) (U, V) of disc k (M,) at t (M,), and with derivative=True also (M, 2) d(U, V)/dt."""
        cos, sin = np.cos(t), np.sin(t)
        points = self.centres_m[k].copy()
        points[:, 0] += self.radius_m * cos
        points[:, 2] += self.radius_m * sin
        cam = self.exposure.camera
        film_mm, _ = self.exposure.project_film_mm(points)
        uv = cam.pixel_from_ideal(film_mm) + 0.5  # OpenCV u = Mitsuba U - 0.5
        if not derivative:
            return uv
        tangent_m = np.zeros_like(points)
        tangent_m[:, 0] = -self.radius_m * sin
        tangent_m[:, 2] = self.radius_m * cos
        d_ideal = (self.exposure.film_jacobian_mm_per_m(points) @ tangent_m[:, :, None])[:, :, 0]
        if cam.has_distortion:
            d_ideal = (cam.distortion_jacobian(film_mm) @ d_ideal[:, :, None])[:, :, 0]
        # u = cx + x / pitch, v = cy - z / pitch
        return uv, d_ideal * np.array([1.0, -1.0]) / cam.pixel_pitch_mm


def _cyclic_next(t: np.ndarray, first: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For nodes t (M,) grouped per rim in increasing t (first (K,) index of each rim's first node, n (K,) their
    counts): the index (M,) of each node's successor on its rim, the last wrapping to the first, and the
    successor's t (M,), unwrapped past 2 pi for the last node."""
    nxt = np.arange(len(t)) + 1
    last = first + n - 1
    nxt[last] = first
    t_next = t[nxt].copy()
    t_next[last] += 2 * math.pi
    return nxt, t_next


def _extrema(rims: _Rims, k: np.ndarray, t: np.ndarray, values: np.ndarray, axis: int, n: np.ndarray, first):
    """(k, t) of the turning points of coordinate `axis` of each rim, from samples `values` (M,) at (k, t) (M,),
    grouped per disc in order (first (K,) index of each disc's first sample, n (K,) their counts): the root of
    the coordinate's derivative inside each bracket of three samples where the sampled differences change sign,
    by bisection."""
    nxt, _ = _cyclic_next(t, first, n)
    step = values[nxt] - values
    prev = np.empty_like(nxt)
    prev[nxt] = np.arange(len(t))
    turn = np.flatnonzero(np.sign(step[prev]) != np.sign(step))
    dt = 2 * math.pi / n[k[turn]]
    lo, hi = t[turn] - dt, t[turn] + dt
    kk = k[turn]
    _, d_lo = rims.at(kk, lo, derivative=True)
    d_lo = d_lo[:, axis]
    for _ in range(_BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        _, d_mid = rims.at(kk, mid, derivative=True)
        d_mid = d_mid[:, axis]
        same = np.sign(d_mid) == np.sign(d_lo)
        lo = np.where(same, mid, lo)
        d_lo = np.where(same, d_mid, d_lo)
        hi = np.where(same, hi, mid)
    return kk, np.mod(0.5 * (lo + hi), 2 * math.pi)


def _crossings(rims: _Rims, k: np.ndarray, t: np.ndarray, uv: np.ndarray, first: np.ndarray, n: np.ndarray):
    """(k, t, axis, line) of every crossing of a pixel grid line by the rims, from nodes (k, t) (M,) with images
    uv (M, 2), per disc in increasing t, between which each coordinate is monotone and moves < 1 px: the
    crossing of line `line` of coordinate `axis` inside each node interval whose ends lie on either side of it,
    by safeguarded Newton iteration."""
    nxt, t_end = _cyclic_next(t, first, n)
    out = []
    for axis in (0, 1):
        cell = np.floor(uv[:, axis])
        hit = np.flatnonzero(cell != cell[nxt])
        line = np.maximum(cell[hit], cell[nxt][hit])
        kk, lo, hi = k[hit], t[hit], t_end[hit]
        a, b = uv[hit, axis] - line, uv[nxt][hit, axis] - line
        x = lo + (hi - lo) * a / (a - b)  # the chord's crossing, then Newton on the curve
        for _ in range(_NEWTON_STEPS):
            p, d = rims.at(kk, x, derivative=True)
            f = p[:, axis] - line
            below = np.sign(f) == np.sign(a)
            lo, hi = np.where(below, x, lo), np.where(below, hi, x)
            with np.errstate(divide="ignore", invalid="ignore"):
                x_new = x - f / d[:, axis]
            # the bracket's ends are valid roots too (a node on a grid line): bounds inclusive
            x = np.where(f == 0, x, np.where((x_new >= lo) & (x_new <= hi), x_new, 0.5 * (lo + hi)))
        out.append((kk, np.mod(x, 2 * math.pi), np.full(len(kk), axis), line))
    return tuple(np.concatenate(parts) for parts in zip(*out, strict=True))


def _grouped(k: np.ndarray, t: np.ndarray, n_discs: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Order (M,) sorting nodes by disc then t, with each disc's first index (K,) and count (K,) in that order."""
    order = np.lexsort((t, k))
    count = np.bincount(k, minlength=n_discs)
    first = np.concatenate([[0], np.cumsum(count)[:-1]])
    return order, first, count


def rim_coverage(rims: _Rims, radius_px: np.ndarray, whole: bool = False) -> list[tuple[np.ndarray, ...]]:
    """Per disc k, (rows (m,), cols (m,), area (m,)): every pixel its rim crosses and their 8-neighbours, with
    the exact area of each that the disc covers (0 or 1 for a neighbour the rim does not cross); whole=True:
    every pixel the disc covers in part or whole instead. radius_px (K,): each disc's approximate image radius,
    for the sampling density. Pixels may lie outside the frame."""
    n_discs = len(radius_px)
    n = np.clip(np.ceil(2 * math.pi * radius_px * SAMPLES_PER_PX), 64, 1 << 18).astype(np.int64)
    n = (n + MIN_ARCS - 1) // MIN_ARCS * MIN_ARCS
    k = np.repeat(np.arange(n_discs), n)
    first = np.concatenate([[0], np.cumsum(n)[:-1]])
    t = 2 * math.pi * (np.arange(len(k)) - first[k]) / n[k]
    uv = rims.at(k, t)
    # nodes between which U and V are monotone: the samples and the turning points of U and of V
    ku, tu = _extrema(rims, k, t, uv[:, 0], 0, n, first)
    kv, tv = _extrema(rims, k, t, uv[:, 1], 1, n, first)
    k_nodes, t_nodes = np.concatenate([k, ku, kv]), np.concatenate([t, tu, tv])
    order, first_nodes, count_nodes = _grouped(k_nodes, t_nodes, n_discs)
    k_nodes, t_nodes = k_nodes[order], t_nodes[order]
    kc, tc, axis, line = _crossings(rims, k_nodes, t_nodes, rims.at(k_nodes, t_nodes), first_nodes, count_nodes)
    # arcs: between consecutive breakpoints (crossings and MIN_ARCS equal steps) of each rim
    anchors = np.repeat(np.arange(n_discs), MIN_ARCS)
    t_anchor = np.tile(2 * math.pi * np.arange(MIN_ARCS) / MIN_ARCS, n_discs)
    kb, tb = np.concatenate([kc, anchors]), np.concatenate([tc, t_anchor])
    order, first_b, count_b = _grouped(kb, tb, n_discs)
    kb, t0 = kb[order], tb[order]
    pb = rims.at(kb, t0)
    # a crossing lies on its grid line exactly: snap it, so that the arcs' dV sum to 0 per row
    is_crossing = np.concatenate([np.ones(len(kc), bool), np.zeros(len(anchors), bool)])[order]
    snap_axis = np.concatenate([axis, np.zeros(len(anchors), np.int64)])[order]
    snap_line = np.concatenate([line, np.zeros(len(anchors))])[order]
    pb[is_crossing, snap_axis[is_crossing]] = snap_line[is_crossing]
    nxt, t1 = _cyclic_next(t0, first_b, count_b)
    half = 0.5 * (t1 - t0)
    mid = 0.5 * (t1 + t0)
    gk = np.repeat(kb, len(_GL_X))
    gt = (mid[:, None] + half[:, None] * _GL_X[None]).reshape(-1)
    g_uv, g_d = rims.at(gk, gt, derivative=True)
    p_mid = rims.at(kb, mid)
    col = np.floor(p_mid[:, 0])
    row = np.floor(p_mid[:, 1])
    xi = g_uv[:, 0].reshape(-1, len(_GL_X)) - col[:, None]
    integral = half * ((xi * g_d[:, 1].reshape(-1, len(_GL_X))) @ _GL_W)  # of (U - col) dV over the arc
    dv = pb[nxt, 1] - pb[:, 1]
    out = []
    for d in range(n_discs):
        s = slice(first_b[d], first_b[d] + count_b[d])
        r, c = row[s].astype(np.int64), col[s].astype(np.int64)
        r0, c0 = r.min() - 1, c.min() - 1
        h, w = r.max() - r0 + 2, c.max() - c0 + 3
        acc = np.zeros((h, w))
        np.add.at(acc, (r - r0, c - c0), dv[s] - integral[s])
        np.add.at(acc, (r - r0, c - c0 + 1), integral[s])
        area = np.cumsum(acc, axis=1)
        if area.sum() < 0:  # the rim ran clockwise in (U, V)
            area = -area
        crossed = np.zeros((h, w), dtype=bool)
        crossed[r - r0, c - c0] = True
        near = crossed.copy()
        near[1:] |= crossed[:-1]
        near[:-1] |= crossed[1:]
        near[:, 1:] |= near[:, :-1].copy()
        near[:, :-1] |= near[:, 1:].copy()
        rr, cc = np.nonzero(near | (whole & (area > 0.5)))
        a = area[rr, cc]
        # outside the crossed pixels the area is 0 or 1 up to rounding: make it exact
        a = np.where(crossed[rr, cc], np.clip(a, 0.0, 1.0), np.round(a))
        out.append((rr + r0, cc + c0, a))
    return out


def analytic_discs(obj: TestObject, exposure: Exposure, layout: PlateLayout) -> np.ndarray:
    """(N,) bool: the discs whose rim pixels hold nothing but the disc and its black backing, so that their
    coverage is their radiance: wholly in front of the camera, seen from the side they emit to (+Y), and not
    hidden in part by a nearer plate (testfield.visibility.occlusion). Pixels near any plate outline are
    excluded per pixel by the caller."""
    rim = plate_points_m(obj.points_m, disc_rim_m(layout, 8))
    _, depth = exposure.project_px(rim.reshape(-1, 3))
    in_front = (depth.reshape(len(obj.points_m), -1) > 0).all(axis=1)
    facing = exposure.position_m[1] > obj.points_m[:, 1]
    disc_occluded, _ = occlusion(exposure.position_m, obj.points_m, obj.plane, obj.planes_y_m, layout)
    return in_front & facing & ~disc_occluded


def disc_coverage(obj: TestObject, exposure: Exposure, layout: PlateLayout, discs: np.ndarray):
    """Exact covered area of the pixels on and beside the rims of discs `discs` (N,) bool, inside the frame.

    Returns (pixel_index (m,) uint32 sorted, Mitsuba flat index row * width + col; area (m,) float64, the sum
    over the discs, each pixel's covered fraction)."""
    cam = exposure.camera
    index = np.flatnonzero(discs)
    if not len(index):
        return np.zeros(0, dtype=np.uint32), np.zeros(0)
    coarse, _ = exposure.project_px(plate_points_m(obj.points_m[index], disc_rim_m(layout, 8)).reshape(-1, 3))
    coarse = coarse.reshape(len(index), 8, 2)
    lo, hi = coarse.min(axis=1), coarse.max(axis=1)
    radius_px = 0.5 * (hi - lo).max(axis=1)
    # skip discs wholly outside the frame (with a 2-px margin for the neighbours)
    keep = (hi[:, 0] > -2 - radius_px * 0.1) & (hi[:, 1] > -2 - radius_px * 0.1)
    keep &= (lo[:, 0] < cam.width_px + 2 + radius_px * 0.1) & (lo[:, 1] < cam.height_px + 2 + radius_px * 0.1)
    index, radius_px = index[keep], radius_px[keep]
    if not len(index):
        return np.zeros(0, dtype=np.uint32), np.zeros(0)
    rims = _Rims(exposure, obj.points_m[index], layout.disc_radius_m)
    flat, area = [], []
    for rows, cols, a in rim_coverage(rims, radius_px):
        inside = (rows >= 0) & (rows < cam.height_px) & (cols >= 0) & (cols < cam.width_px)
        flat.append(rows[inside] * cam.width_px + cols[inside])
        area.append(a[inside])
    flat_all, area_all = np.concatenate(flat), np.concatenate(area)
    pixel, where = np.unique(flat_all, return_inverse=True)
    return pixel.astype(np.uint32), np.bincount(where, weights=area_all, minlength=len(pixel))


@dataclass(frozen=True)
class RimPlan:
    """How an exposure's disc-rim pixels get their values. exact_index (m,) uint32 sorted flat pixel indices,
    exact_value (m,) float32 their radiance from the exact covered area; traced_index (n,) uint32 sorted: the rim
    pixels to trace at edge_spp (all of them with rim: traced); retrace_index (p,) uint32 sorted, a subset: those
    an image-mode realisation traces again, the rims of the discs a photograph can measure (with rim: exact the
    rims of discs hidden in part keep the render's samples: testfield.visibility counts those discs as not
    measurable, and tracing them again was 40 % of the detect stage's time on configs/modern_camera.yaml)."""

    exact_index: np.ndarray
    exact_value: np.ndarray
    traced_index: np.ndarray
    retrace_index: np.ndarray

    def restricted(self, pixels: np.ndarray | None) -> RimPlan:
        """The plan for the pixels `pixels` (sorted flat indices; None: the whole frame) only."""
        if pixels is None:
            return self
        keep = np.isin(self.exact_index, pixels, assume_unique=True)

        def inside(index: np.ndarray) -> np.ndarray:
            return index[np.isin(index, pixels, assume_unique=True)]

        return RimPlan(self.exact_index[keep], self.exact_value[keep], inside(self.traced_index),
                       inside(self.retrace_index))  # fmt: skip


def rim_plan(obj: TestObject, exposure: Exposure, layout: PlateLayout, mode: str, radiance: dict,
             outline: np.ndarray | None = None, exact: bool = True) -> RimPlan:  # fmt: skip
    """The RimPlan of an exposure. mode "traced": every rim pixel is traced. mode "exact": the rims of the
    `analytic_discs` and their neighbours get black + (white - black) * covered area (radiance: the scene's
    "white" and "black"), except where another feature may share the pixel: within a pixel of a plate outline
    (outline: plate_outline_pixels (H, W) bool, computed when None) or on the rim of a disc that is not
    analytic; those rim pixels are traced. exact=False: the traced pixels only (the exact ones left empty)."""
    empty = np.zeros(0, dtype=np.uint32)
    if mode == "traced":
        rims = disc_rim_pixels(obj, exposure, layout)
        return RimPlan(empty, np.zeros(0, dtype=np.float32), rims, rims)
    if outline is None:
        outline = plate_outline_pixels(obj, exposure, layout)
    outline = outline.reshape(-1)
    analytic = analytic_discs(obj, exposure, layout)
    others = disc_rim_pixels(obj, exposure, layout, discs=~analytic)
    own = disc_rim_pixels(obj, exposure, layout, discs=analytic)
    retrace = own[outline[own]].astype(np.uint32)
    traced = np.union1d(others, retrace).astype(np.uint32)
    if not exact:
        return RimPlan(empty, np.zeros(0, dtype=np.float32), traced, retrace)
    index, area = disc_coverage(obj, exposure, layout, analytic)
    keep = ~outline[index] & ~np.isin(index, others, assume_unique=True)
    white, black = float(radiance["white"]), float(radiance["black"])
    value = (black + (white - black) * area[keep]).astype(np.float32)
    return RimPlan(index[keep], value, traced, retrace)
