"""The disc fit: least squares of an edge-blurred, pixel-area-integrated ellipse model on the linear image,
over a band of pixels around the predicted edge (the ML estimator under Gaussian noise, which reaches the
Cramér–Rao bound), with a sandwich covariance of the centre."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from ..camera.model import CameraModel
from .settings import DetectSettings


def _edge_geometry(params: np.ndarray, u: np.ndarray, v: np.ndarray, jt: np.ndarray | None = None):
    """Signed distance d (N,) px to the ellipse {c + M n : |n| = 1} (negative inside), polar angle (N,) of
    the normalised coordinate, and the |components| (N,), (N,) of the unit edge normal. With y = M^-1 (x - c),
    s = |y|: d = (s - 1) / |grad_x s|, second order in d/rho and exact for a circle (d = r - rho).

    (u, v) are where the pixels lie in the coordinates of the ellipse; jt (2, 2) = J^T of J = d(those
    coordinates) / d(image pixel) (None: identity). A distorted camera's discs are fitted in ideal (pinhole)
    pixels, where a circle images to an exact ellipse, while each pixel is still a unit square of the sensor:
    the gradient in sensor pixels is J^T grad_x s, so distance and normal are taken with it (J constant over a
    disc: its change across 20 px is ~1e-4 of itself for a lens that moves the corners by 20 px)."""
    cu, cv, m11, m12, m22 = params[:5]
    det = m11 * m22 - m12 * m12
    n11, n12, n22 = m22 / det, -m12 / det, m11 / det
    du, dv = u - cu, v - cv
    y1, y2 = n11 * du + n12 * dv, n12 * du + n22 * dv
    s = np.sqrt(y1 * y1 + y2 * y2) + 1e-12
    g1, g2 = (n11 * y1 + n12 * y2) / s, (n12 * y1 + n22 * y2) / s
    if jt is not None:
        g1, g2 = jt[0, 0] * g1 + jt[0, 1] * g2, jt[1, 0] * g1 + jt[1, 1] * g2
    g = np.sqrt(g1 * g1 + g2 * g2)
    return (s - 1.0) / g, np.arctan2(y2, y1), np.abs(g1) / g, np.abs(g2) / g


def edge_distance_px(
    params: np.ndarray, u: np.ndarray, v: np.ndarray, jt: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance (N,) in px of pixels to the ellipse (negative inside) and the polar angle (N,).
    params = (cu, cv, m11, m12, m22, ...); jt as in `_edge_geometry`."""
    d, ang, _, _ = _edge_geometry(params, u, v, jt)
    return d, ang


def _g_terms(x: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(g2, dg2/dx, dg2/dsigma) at x: g2 = ((x^2 + sigma^2) Phi(-z) - sigma x phi(z)) / 2 is the second
    antiderivative in x of Phi(-x / sigma), dg2/dx = x Phi(-z) - sigma phi(z) the first, dg2/dsigma =
    sigma Phi(-z); z = x / sigma, one Phi and one phi shared."""
    z = x / sigma
    cdf = ndtr(-z)
    sphi = sigma * np.exp(-0.5 * z * z) / math.sqrt(2 * math.pi)
    return 0.5 * ((x * x + sigma * sigma) * cdf - x * sphi), x * cdf - sphi, sigma * cdf


def _profile_terms(d: np.ndarray, nx: np.ndarray, ny: np.ndarray, sigma: float, derivatives: bool):
    """pixel_edge_profile P (N,) and, with `derivatives`, (dP/dd, dP/dnx, dP/dny, dP/dsigma), each (N,)."""
    a = np.maximum(nx, 1e-4)
    b = np.maximum(ny, 1e-4)
    ha, hb = 0.5 * a, 0.5 * b
    # the four corners of the divided difference in one (4, N) pass: at a few hundred pixels per disc, numpy's
    # per-call overhead and not the arithmetic is the cost
    x = d + np.stack([ha + hb, ha - hb, hb - ha, -ha - hb])
    g, dg, sg = _g_terms(x, sigma)
    ab = a * b
    prof = (g[0] - g[1] - g[2] + g[3]) / ab
    if not derivatives:
        return prof, None
    p_d = (dg[0] - dg[1] - dg[2] + dg[3]) / ab
    # the clamp at 1e-4 (an edge along a pixel axis) makes P flat in that component there
    p_a = np.where(nx > 1e-4, 0.5 * (dg[0] - dg[1] + dg[2] - dg[3]) / ab - prof / a, 0.0)
    p_b = np.where(ny > 1e-4, 0.5 * (dg[0] + dg[1] - dg[2] - dg[3]) / ab - prof / b, 0.0)
    p_s = (sg[0] - sg[1] - sg[2] + sg[3]) / ab
    return prof, (p_d, p_a, p_b, p_s)


def pixel_edge_profile(d: np.ndarray, nx: np.ndarray, ny: np.ndarray, sigma: float) -> np.ndarray:
    """Fraction (N,) of a unit pixel, blurred by a Gaussian of `sigma` px, that lies inside a straight edge at
    signed distance d from the pixel centre with unit normal (nx, ny): exact pixel-area integral of the
    blurred step. The square's projection on the normal is the sum of two uniforms of widths |nx| and |ny|,
    so the result is a second divided difference of g2 (`_g_terms`). Why exact and not Phi(-d / w): the Gaussian
    stand-in for box ⊗ blur depends on the edge's angle to the pixel grid and left a 0.002 px centre error."""
    return _profile_terms(d, nx, ny, sigma, derivatives=False)[0]


def disc_model(params: np.ndarray, u: np.ndarray, v: np.ndarray, jt: np.ndarray | None = None,
               subpixels: int = 1) -> np.ndarray:  # fmt: skip
    """Pixel values (N,) of a disc of contrast `a` on background `b` whose edge is blurred by a Gaussian of
    sigma `w` px and integrated over each pixel's area. params (8,) = (cu, cv, m11, m12, m22, b, a, w).
    subpixels k > 1: the pixels the edge crosses are integrated as k x k sub-pixels (`_edge_pixels`)."""
    d, _, nx, ny = _edge_geometry(params, u, v, jt)
    sigma = math.sqrt(params[7] * params[7] + 1e-6)
    prof = pixel_edge_profile(d, nx, ny, sigma)
    edge, su, sv = _edge_pixels(d, sigma, u, v, jt, subpixels)
    if len(edge):
        ds, _, nxs, nys = _edge_geometry(params, su, sv, jt)
        k = subpixels
        prof[edge] = pixel_edge_profile(ds * k, nxs, nys, sigma * k).reshape(len(edge), -1).mean(axis=1)
    return params[5] + params[6] * prof


# The straight-edge profile misses the rim's curvature inside a pixel: the sliver between chord and arc, ~1 / (8 rho)
# px deep. Over the rim it cancels in the centre only on average; per disc (its sub-pixel phase) it left up to
# 5e-5 px, 0.1-0.15 of a 24 MP frame's centre sigma, once the noise weights hand the barely covered, near-black
# pixels most of the weight (exact-coverage discs of 39 px radius; docs/detect.md). A pixel split into k x k
# squares, each with its own distance to the ellipse, leaves ~1 / k^2 of that error (k = 3: 3e-6 px at 39 px,
# 8e-6 px at 15 px, from 5e-5 and 2e-4). A disc's final fit uses it (DetectSettings.edge_subpixels; 9 x the model's
# cost on the edge pixels); the fits that find the band and the edge width do not need it.


def _edge_pixels(d: np.ndarray, sigma: float, u: np.ndarray, v: np.ndarray, jt: np.ndarray | None, k: int):
    """The pixels whose value the curvature can change (the blurred edge passes within them: |d| < 0.75 +
    3 sigma; beyond, the profile's curvature term is below 1e-3 of its peak) and the centres (E * k^2,) of their
    k x k sub-pixels in the fit's coordinates (a sensor sub-pixel offset o moves them by J o, jt = J^T)."""
    if k <= 1:
        return np.zeros(0, dtype=int), u[:0], v[:0]
    edge = np.flatnonzero(np.abs(d) < 0.75 + 3.0 * sigma)
    if not len(edge):
        return edge[:0], u[:0], v[:0]
    t = (np.arange(k) + 0.5) / k - 0.5
    off = np.stack(np.meshgrid(t, t, indexing="xy"), axis=-1).reshape(-1, 2)  # (k^2, 2) sensor pixels
    if jt is not None:
        off = off @ jt
    return edge, (u[edge, None] + off[None, :, 0]).ravel(), (v[edge, None] + off[None, :, 1]).ravel()


_UNIT_M = np.array([[[1.0, 0.0], [0.0, 0.0]], [[0.0, 1.0], [1.0, 0.0]], [[0.0, 0.0], [0.0, 1.0]]])


def _edge_geometry_jacobian(params: np.ndarray, u: np.ndarray, v: np.ndarray, jt: np.ndarray | None = None):
    """d, nx, ny (N,) of `_edge_geometry` and their derivatives (5, N) in (cu, cv, m11, m12, m22).

    With N = M^-1, e = x - c, y = N e, s = |y|, q = N y: d = s (s - 1) / |q|, (nx, ny) = |q| / |q|; each
    parameter moves y by dy = dN e + N de (de = -dc, dN = -N dM N) and q by dN y + N dy. Both are affine in e
    (dq = (dN N + N dN) e + N N de), so every derivative is one (10, 3) @ (3, N) product: at ~1000 pixels per
    disc the cost is numpy's per-call overhead, not the arithmetic."""
    cu, cv, m11, m12, m22 = params[:5]
    det = m11 * m22 - m12 * m12
    nm = np.array([[m22, -m12], [-m12, m11]]) / det
    e1, e2 = u - cu, v - cv
    y1, y2 = nm[0, 0] * e1 + nm[0, 1] * e2, nm[1, 0] * e1 + nm[1, 1] * e2
    s = np.sqrt(y1 * y1 + y2 * y2) + 1e-12
    q1, q2 = nm[0, 0] * y1 + nm[0, 1] * y2, nm[1, 0] * y1 + nm[1, 1] * y2
    if jt is not None:  # the gradient in sensor pixels (see _edge_geometry)
        q1, q2 = jt[0, 0] * q1 + jt[0, 1] * q2, jt[1, 0] * q1 + jt[1, 1] * q2
    qn = np.sqrt(q1 * q1 + q2 * q2)
    inv_qn = 1.0 / qn
    d = s * (s - 1.0) * inv_qn
    nx, ny = np.abs(q1) * inv_qn, np.abs(q2) * inv_qn
    # rows (dy1 of the 5 parameters, dy2 of them), columns the coefficients of (e1, e2, 1)
    a_y = np.zeros((10, 3))
    a_q = np.zeros((10, 3))
    for i in range(2):  # cu, cv: de = -unit, dN = 0
        a_y[[i, 5 + i], 2] = -nm[:, i]
        a_q[[i, 5 + i], 2] = -(nm @ nm)[:, i]
    for i in range(3):  # m11, m12, m22: de = 0
        dn = -nm @ _UNIT_M[i] @ nm
        a_y[[2 + i, 7 + i], :2] = dn
        a_q[[2 + i, 7 + i], :2] = dn @ nm + nm @ dn
    if jt is not None:
        a_q = np.concatenate([jt[0, 0] * a_q[:5] + jt[0, 1] * a_q[5:], jt[1, 0] * a_q[:5] + jt[1, 1] * a_q[5:]])
    basis = np.stack([e1, e2, np.ones_like(e1)])
    dy = a_y @ basis
    dq = a_q @ basis
    dy1, dy2, dq1, dq2 = dy[:5], dy[5:], dq[:5], dq[5:]
    dqn = (q1 * dq1 + q2 * dq2) * inv_qn
    jd = ((2.0 * s - 1.0) / s * (y1 * dy1 + y2 * dy2) - d * dqn) * inv_qn
    jx = (np.sign(q1) * dq1 - nx * dqn) * inv_qn
    jy = (np.sign(q2) * dq2 - ny * dqn) * inv_qn
    return d, nx, ny, jd, jx, jy


def disc_model_jacobian(
    params: np.ndarray, u: np.ndarray, v: np.ndarray, jt: np.ndarray | None = None, subpixels: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """disc_model (N,) and its exact Jacobian (N, 8) in params. Analytic rather than finite differences: the
    fit's cost was 8 model evaluations per Jacobian, 90 % of the detection time."""
    d, nx, ny, jd, jx, jy = _edge_geometry_jacobian(params, u, v, jt)
    w = params[7]
    sigma = math.sqrt(w * w + 1e-6)
    prof, (p_d, p_a, p_b, p_s) = _profile_terms(d, nx, ny, sigma, derivatives=True)
    geo = p_d * jd + p_a * jx + p_b * jy  # (5, N) d prof / d (cu, cv, m11, m12, m22)
    edge, su, sv = _edge_pixels(d, sigma, u, v, jt, subpixels)
    if len(edge):
        # a sub-pixel of side 1/k is a unit pixel at k times the distance and the blur: P_k(d) = P(k d, k sigma)
        k = subpixels
        ds, nxs, nys, jds, jxs, jys = _edge_geometry_jacobian(params, su, sv, jt)
        sub, (q_d, q_a, q_b, q_s) = _profile_terms(ds * k, nxs, nys, sigma * k, derivatives=True)
        n_edge = len(edge)
        prof[edge] = sub.reshape(n_edge, -1).mean(axis=1)
        geo[:, edge] = (k * q_d * jds + q_a * jxs + q_b * jys).reshape(5, n_edge, -1).mean(axis=2)
        p_s[edge] = (k * q_s).reshape(n_edge, -1).mean(axis=1)
    jac = np.empty((8, len(u)))
    contrast = params[6]
    jac[:5] = contrast * geo
    jac[5] = 1.0
    jac[6] = prof
    jac[7] = contrast * p_s * (w / sigma)
    return params[5] + contrast * prof, jac.T


@dataclass(frozen=True)
class Band:
    """The pixels a disc is fitted on: (u, v) where they lie in the fit's coordinates (ideal pixels for a
    distorted camera, else the pixel centres), their values, and jt (2, 2) = J^T of d(fit coords)/d(pixel),
    None for the identity."""

    u: np.ndarray
    v: np.ndarray
    val: np.ndarray
    jt: np.ndarray | None


@dataclass(frozen=True)
class DiscFit:
    """One fitted disc. centre_px: (2,) fitted ellipse centre; cov_px2: (2, 2) its covariance; m_px: (2, 2)
    shape; residual_rms: RMS of the fit residual (image units); sector_rms: (S,) the same per angular sector."""

    params: np.ndarray
    centre_px: np.ndarray
    cov_px2: np.ndarray
    cov_params: np.ndarray  # (8, 8)
    residual_rms: float
    sector_rms: np.ndarray
    n_pixels: int
    converged: bool
    band: Band | None = None  # the pixels it was fitted on (refit_weighted fits them again)

    @property
    def m_px(self) -> np.ndarray:
        p = self.params
        return np.array([[p[2], p[3]], [p[3], p[4]]])


def _annulus(image: np.ndarray, centre: np.ndarray, m: np.ndarray, inner_px: float, outer_px: float,
             camera: CameraModel | None = None) -> Band | None:  # fmt: skip
    """The pixels with signed predicted edge distance in [-inner_px, outer_px] of the ellipse (centre (2,),
    M (2, 2)) in the fit's coordinates; None when the window leaves the image. With a distorted `camera` the
    ellipse is in ideal pixels and each pixel centre is mapped there (camera.ideal_pixel_from_pixel)."""
    h_px, w_px = image.shape
    half = np.abs(m).sum(axis=1) + outer_px + 1.0  # bounding half-extents of the ellipse plus band
    lo, hi = centre - half, centre + half
    jt = None
    if camera is not None:
        # the ideal box's outline in sensor pixels (its sides bow by < 1 px for mild distortion: 1 px margin)
        t = np.linspace(0.0, 1.0, 9)
        along_u = [np.column_stack([lo[0] + (hi[0] - lo[0]) * t, np.full(9, y)]) for y in (lo[1], hi[1])]
        along_v = [np.column_stack([np.full(9, x), lo[1] + (hi[1] - lo[1]) * t]) for x in (lo[0], hi[0])]
        outline = np.concatenate(along_u + along_v)
        raw = camera.pixel_from_ideal_pixel(outline)
        lo, hi = raw.min(axis=0) - 1.0, raw.max(axis=0) + 1.0
        jt = camera.ideal_pixel_jacobian(camera.pixel_from_ideal_pixel(centre[None]))[0].T
    u0, v0 = np.floor(lo).astype(int)
    u1, v1 = np.ceil(hi).astype(int)
    if u0 < 0 or v0 < 0 or u1 >= w_px or v1 >= h_px:
        return None
    vv, uu = np.mgrid[v0 : v1 + 1, u0 : u1 + 1]
    u, v = uu.ravel().astype(np.float64), vv.ravel().astype(np.float64)
    if camera is not None:
        u, v = camera.ideal_pixel_from_pixel(np.column_stack([u, v])).T
    p = np.array([centre[0], centre[1], m[0, 0], m[0, 1], m[1, 1]])
    d, _ = edge_distance_px(p, u, v, jt)
    keep = (d >= -inner_px) & (d <= outer_px)
    return Band(u[keep], v[keep], image[v0 : v1 + 1, u0 : u1 + 1].ravel()[keep].astype(np.float64), jt)


class _CachedModel:
    """(Weighted) residual and Jacobian of disc_model for least_squares, computed together: LM asks for the
    Jacobian at the point whose residual it has just accepted, and most trial points are accepted."""

    def __init__(self, band: Band, weight: np.ndarray | None = None, edge_width_px: float | None = None,
                 subpixels: int = 1):  # fmt: skip
        self.u, self.v, self.val, self.jt = band.u, band.v, band.val, band.jt
        self.subpixels = subpixels
        val = band.val
        self.weight = np.ones_like(val) if weight is None else weight
        # a known edge width: the parameters are the first seven, the eighth held at it
        self.edge_width_px = edge_width_px
        self._at: np.ndarray | None = None
        self._jac: np.ndarray | None = None

    def full(self, params: np.ndarray) -> np.ndarray:
        """(8,) disc_model parameters from the fitted ones."""
        return params if self.edge_width_px is None else np.append(params, self.edge_width_px)

    def residual(self, params: np.ndarray) -> np.ndarray:
        f, jac = disc_model_jacobian(self.full(params), self.u, self.v, self.jt, self.subpixels)
        if self.edge_width_px is not None:
            jac = jac[:, :7]
        self._jac = jac * self.weight[:, None]
        self._at = params.copy()
        return (f - self.val) * self.weight

    def jacobian(self, params: np.ndarray) -> np.ndarray:
        if self._at is None or not np.array_equal(params, self._at):
            self.residual(params)
        return self._jac


def _lm(model: _CachedModel, params: np.ndarray):
    from scipy.optimize import least_squares

    # a fit that runs away (a bad candidate, rejected afterwards) overflows in the edge width: not worth a warning
    with np.errstate(over="ignore", invalid="ignore"):
        return least_squares(model.residual, params, jac=model.jacobian, method="lm", x_scale="jac",
                             xtol=1e-10, ftol=1e-10)  # fmt: skip


# Smallest variance allowed, as a fraction of the largest: photon noise on white against read noise on black
# is a ratio of ~200 for the default sensor (the fit must follow it: RMS / CRLB 1.30 unweighted, 1.08 weighted on
# 22-px analytic discs), and a floor keeps a poorly estimated level from handing a few pixels all the weight.
_NOISE_FLOOR = 1e-3
# the significance (in the fit's sigma) an ellipticity needs before its tilt is corrected (detect_image)
ANISOTROPY_SIGMAS = 6.0


def _noise_sd(params: np.ndarray, model: np.ndarray, val: np.ndarray) -> np.ndarray:
    """(N,) noise standard deviation of each pixel, from the fit's own residuals model - val (N,): the variance
    as a straight line in the pixel's level between background and disc, var = v0 + (v1 - v0) t (photon noise
    is linear in the signal, read noise constant), fitted to resid^2. No sensor model is assumed, so it holds
    for any camera."""
    resid = model - val
    t = np.clip((model - params[5]) / params[6], 0.0, 1.0)
    design = np.column_stack([1.0 - t, t])
    (v0, v1), *_ = np.linalg.lstsq(design, resid * resid, rcond=None)
    top = max(v0, v1, 1e-30)
    v0, v1 = max(v0, _NOISE_FLOOR * top), max(v1, _NOISE_FLOOR * top)
    return np.sqrt(v0 + (v1 - v0) * t)


def fit_disc(
    image: np.ndarray,
    centre0: np.ndarray,
    m0: np.ndarray,
    settings: DetectSettings,
    outer_limit_px: float,
    background0: float,
    contrast0: float,
    camera: CameraModel | None = None,
    refit: bool = True,
) -> DiscFit | None:
    """Least-squares fit of `disc_model` to the linear image around a predicted ellipse (centre0 (2,),
    m0 (2, 2)). outer_limit_px: how far outside the edge pixels may be taken before other plate features start.
    With settings.weighted and `refit`, refitted with noise weights (refit_weighted, edge width free); detect_image
    passes refit=False and refits once it knows the image's edge width.
    camera: a distorted camera, whose discs are fitted in ideal pixels (centre0, m0 and the result are ideal
    pixels then); None: in the image's pixels. Returns None when the pixel window leaves the image."""
    params = np.array([centre0[0], centre0[1], m0[0, 0], m0[0, 1], m0[1, 1], background0, contrast0, 0.5])
    placed = params.copy()  # the ellipse the pixel band is placed on
    band = settings.annulus_px
    widened = False
    for _attempt in range(5):
        outer = min(band, outer_limit_px)
        pix = _annulus(image, placed[:2], placed[2:5].take([0, 1, 1, 2]).reshape(2, 2), band, outer, camera)
        if pix is None:
            return None
        u, v, val, jt = pix.u, pix.v, pix.val, pix.jt
        if len(u) < 12:
            return None
        res = _lm(_CachedModel(pix), params)
        params = res.x
        params[7] = abs(params[7])
        # a wider edge than the band assumed: widen the band to 3.5 edge widths and refit, once (a fit that
        # runs away in the edge width — a bad target — would otherwise grow the band, and the cost, each time)
        widen = not widened and 3.5 * params[7] + 1.0 > band
        # the band was placed on a prediction far from the fitted edge (a partly hidden marker gives a poor
        # homography: 5.5 px off in the paper renders), so one side of the edge was barely in it and the fit
        # was biased by 0.2 px: place the band on the fitted edge and refit
        # (once re-placed, until the band sits on its own fit to 0.05 px, so that no trace of the poor
        # prediction is left in the choice of pixels)
        moved = np.max(np.abs(edge_distance_px(params, u, v, jt)[0] - edge_distance_px(placed, u, v, jt)[0]))
        if not widen and moved <= (settings.reselect_px if _attempt == 0 else 0.05):
            break
        # a fit far from the predicted size is rejected below whatever its band: do not chase it
        size = math.sqrt(abs(params[2] * params[4] - params[3] ** 2) / abs(m0[0, 0] * m0[1, 1] - m0[0, 1] ** 2))
        if not 0.5 <= size <= 2.0:
            break
        if widen:
            band, widened = 3.5 * params[7] + 1.0, True
        placed = params.copy()
        # restart the edge width where the first fit started: near zero (unblurred renders) the model's
        # derivative in it vanishes and LM can stall in a shallow minimum (measured: 0.012 vs 0.007 px)
        params[7] = max(params[7], 0.5)
    if settings.weighted:
        fit = _finish(params, pix, np.ones_like(val), bool(res.success), settings)
        return refit_weighted(fit, settings) if refit else fit
    # unweighted, this is the disc's final fit: polished with the rim's curvature inside the edge pixels
    polish = _lm(_CachedModel(pix, subpixels=settings.edge_subpixels), params)
    params = polish.x
    params[7] = abs(params[7])
    return _finish(params, pix, np.ones_like(val), bool(res.success and polish.success), settings,
                   subpixels=settings.edge_subpixels)  # fmt: skip


def refit_weighted(fit: DiscFit, settings: DetectSettings, edge_width_px: float | None = None) -> DiscFit:
    """The fit again on its pixels, each weighted by 1 / its noise variance as estimated from the fit's residuals
    (`_noise_sd`); with `edge_width_px`, that edge width is held instead of fitted (detect_image pools it over
    the image's discs: a free edge width cost 11 % in RMS at no blur, docs/detect.md). Unchanged when the refit
    fails."""
    band, params = fit.band, fit.params
    weight = 1.0 / _noise_sd(params, disc_model(params, band.u, band.v, band.jt), band.val)
    model = _CachedModel(band, weight, edge_width_px, settings.edge_subpixels)
    res = _lm(model, params if edge_width_px is None else params[:7])
    if not res.success:
        return fit
    params = model.full(res.x)
    params[7] = abs(params[7])
    return _finish(params, band, weight, True, settings, fixed_edge=edge_width_px is not None,
                   subpixels=settings.edge_subpixels)  # fmt: skip


def _finish(params: np.ndarray, band: Band, weight: np.ndarray, converged: bool, settings: DetectSettings,
            fixed_edge: bool = False, subpixels: int = 1) -> DiscFit:  # fmt: skip
    """DiscFit of the parameters fitted on `band` with `weight` (the model at `subpixels`): residuals, the
    sandwich covariance (the edge width's row and column zero when it was held) and the per-sector residuals."""
    u, v, val, jt = band.u, band.v, band.val, band.jt
    model, jac = disc_model_jacobian(params, u, v, jt, subpixels)
    n_free = 7 if fixed_edge else 8
    jac = jac[:, :n_free]
    resid = model - val
    dof = max(len(u) - n_free, 1)
    sigma2 = float(resid @ resid) / dof
    jac = jac * weight[:, None]
    wresid = resid * weight
    cov = np.zeros((8, 8))
    try:
        bread = np.linalg.inv(jac.T @ jac)
        # heteroscedasticity-consistent (sandwich, HC0 with the n / (n - p) correction) rather than
        # sigma^2 (J^T J)^-1: in renders the noise sits on the edge pixels (Monte Carlo sampling of the edge,
        # shot noise), where the information is, and the pooled sigma^2 of flat and edge pixels understated the
        # centre error by 2x on the 4-spp paper renders; for white noise the two agree. Valid whether or not
        # the weights are right: they set the efficiency, the sandwich the honesty of the covariance.
        meat = (jac * (wresid * wresid)[:, None]).T @ jac
        cov[:n_free, :n_free] = bread @ meat @ bread * (len(u) / dof)
    except np.linalg.LinAlgError:
        cov = np.full((8, 8), np.nan)
    _, ang = edge_distance_px(params, u, v, jt)
    sector = np.floor((ang + np.pi) / (2 * np.pi) * settings.sectors).astype(int) % settings.sectors
    counts = np.bincount(sector, minlength=settings.sectors)
    sums = np.bincount(sector, weights=resid * resid, minlength=settings.sectors)
    sector_rms = np.sqrt(np.where(counts >= 4, sums / np.maximum(counts, 1), 0.0))
    return DiscFit(
        params=params,
        centre_px=params[:2].copy(),
        cov_px2=cov[:2, :2],
        cov_params=cov,
        residual_rms=math.sqrt(sigma2),
        sector_rms=sector_rms,
        n_pixels=len(u),
        converged=converged,
        band=band,
    )
