"""Cramér–Rao bounds of a disc centre for the sensor model in use (docs/detect.md, "precision").

The bound is the exact pixel-area Fisher information of the disc: every pixel's mean is the disc's radiance
integrated over the pixel's area after the optics' Gaussian blur (disc_fit.disc_model, which is that integral
for a straight edge at each pixel), its variance the sensor's at that mean, and the information
Σ_pixels ∇μ ∇μᵀ / Var(μ) over all eight parameters of the disc (centre, shape, background, contrast, edge
width), so an ellipse of any tilt and the nuisance parameters are in it. Why not the closed form
σ² = 1 / (π ρ ΔI² J) with a Gaussian line-spread function of variance σb² + 1/12: the box ⊗ Gaussian is not a
Gaussian, and the stand-in was 7 % too high without blur (0.00253 against 0.00236 px at ρ = 22 px, white noise
0.02), so RMS / CRLB read 7 % better than it was."""

from __future__ import annotations

import math

import numpy as np
from scipy.special import ndtr

from ..imaging.sensor import noise_model as of_sensor
from ..testfield.plates import scene_description
from .disc_fit import disc_model_jacobian

# the edge width below which it is taken as known (zero): there the model's derivative in it vanishes, and an
# unblurred render has no edge width to estimate
_SHARP_PX = 0.05


def disc_fisher(params: np.ndarray, variance, jt: np.ndarray | None = None) -> np.ndarray:
    """(8, 8) Fisher information of the disc parameters (cu, cv, m11, m12, m22, b, a, w) of disc_model, summed
    over every pixel (centres at integers) the edge reaches: the disc's box plus 6 edge widths and 3 px.
    variance(mu) (N,) -> (N,) is the pixel variance at mean mu. jt as in disc_fit (None: fit coordinates are
    pixels)."""
    centre = params[:2]
    m = np.array([[params[2], params[3]], [params[3], params[4]]])
    half = np.abs(m).sum(axis=1) + 6.0 * max(params[7], 0.5) + 3.0
    if jt is not None:  # the window in fit coordinates covers at least the pixel window
        half = half * max(1.0, float(np.abs(jt).sum(axis=0).max()))
    lo, hi = np.floor(centre - half).astype(int), np.ceil(centre + half).astype(int)
    vv, uu = np.mgrid[lo[1] : hi[1] + 1, lo[0] : hi[0] + 1]
    u, v = uu.ravel().astype(float), vv.ravel().astype(float)
    # pixels deep inside the disc carry no information on its edge (and the one at its centre has no edge normal)
    reach = 6.0 * max(params[7], 0.5) + 3.0
    y = np.linalg.solve(m, np.vstack([u - centre[0], v - centre[1]]))
    keep = np.hypot(*y) >= 1.0 - reach / float(np.linalg.eigvalsh(m)[0])
    u, v = u[keep], v[keep]
    mu, jac = disc_model_jacobian(params, u, v, jt)
    var = np.asarray(variance(mu), dtype=float)
    w = 1.0 / np.maximum(var, 1e-300)
    return (jac * w[:, None]).T @ jac


def crlb_disc_cov_px2(
    centre_px: np.ndarray, m_px: np.ndarray, background: float, contrast: float, blur_sigma_px: float, variance
) -> np.ndarray:
    """(2, 2) Cramér–Rao bound on the centre of an elliptical disc {centre + M n : |n| = 1} (centre (2,), M
    (2, 2) symmetric, pixels) under the sensor's variance(mu), with every other disc parameter unknown (the
    edge width only when the blur is not ~0)."""
    params = np.array([centre_px[0], centre_px[1], m_px[0, 0], m_px[0, 1], m_px[1, 1], background, contrast,
                       blur_sigma_px])  # fmt: skip
    info = disc_fisher(params, variance)
    keep = 8 if blur_sigma_px > _SHARP_PX else 7
    try:
        return np.linalg.inv(info[:keep, :keep])[:2, :2]
    except np.linalg.LinAlgError:
        return np.full((2, 2), np.inf)


# sub-pixel phases the per-radius bound averages over: the bound of one disc depends on where its edge
# falls on the grid by ~0.1 % for rho >= 10 px
_PHASES = ((0.0, 0.0), (0.25, 0.5), (0.5, 0.25), (0.75, 0.75))


def crlb_disc_px(radius_px: float, background: float, contrast: float, blur_sigma_px: float, variance) -> float:
    """Per-axis Cramér–Rao bound (px) on the centre of a circular disc of `radius_px`: sqrt of the mean of the
    two axes' bounds (crlb_disc_cov_px2), averaged over sub-pixel phases."""
    m = radius_px * np.eye(2)
    tr = [np.trace(crlb_disc_cov_px2(np.array(p), m, background, contrast, blur_sigma_px, variance))
          for p in _PHASES]  # fmt: skip
    return math.sqrt(0.5 * float(np.mean(tr)))


def crlb_edge_integral_cov_px2(
    centre_px: np.ndarray,
    semi_axes_px: tuple[float, float],
    angle_rad: float,
    blur_sigma_px: float,
    sigma_n: float,
    samples: int = 20000,
) -> np.ndarray:
    """(2, 2) bound on the centre of an ellipse (semi-axes, major axis at angle_rad from +u) of unit contrast
    under white noise sigma_n, from an independent exact integral: a pixel's mean moves with the centre by
    -∮ n K(x - p) dl along the rim, K the pixel box ⊗ Gaussian blur (a product of two 1-D kernels). Position
    only (the other parameters are orthogonal to it for a point-symmetric disc). The check on
    crlb_disc_cov_px2, which takes the pixel integral from disc_model's straight-edge profile."""
    a, b = semi_axes_px
    t = (np.arange(samples) + 0.5) / samples * 2 * np.pi
    rot = np.array([[math.cos(angle_rad), -math.sin(angle_rad)], [math.sin(angle_rad), math.cos(angle_rad)]])
    x, y = rot @ np.vstack([a * np.cos(t), b * np.sin(t)]) + np.asarray(centre_px, dtype=float)[:, None]
    tx, ty = rot @ np.vstack([-a * np.sin(t), b * np.cos(t)])
    speed = np.hypot(tx, ty)
    dl = speed * 2 * np.pi / samples
    nx, ny = ty / speed, -tx / speed
    reach = int(math.ceil(4 * blur_sigma_px + 2))

    def kernel(d: np.ndarray) -> np.ndarray:
        if blur_sigma_px == 0:
            return ((d > -0.5) & (d <= 0.5)).astype(float)
        return ndtr((d + 0.5) / blur_sigma_px) - ndtr((d - 0.5) / blur_sigma_px)

    cols = np.arange(int(math.floor(x.min())) - reach, int(math.ceil(x.max())) + reach + 1)
    rows = np.arange(int(math.floor(y.min())) - reach, int(math.ceil(y.max())) + reach + 1)
    ku, kv = kernel(x[None, :] - cols[:, None]), kernel(y[None, :] - rows[:, None])
    gu, gv = (kv * (nx * dl)) @ ku.T, (kv * (ny * dl)) @ ku.T  # (rows, cols) dmu/du, dmu/dv
    info = np.array([[np.sum(gu * gu), np.sum(gu * gv)], [np.sum(gu * gv), np.sum(gv * gv)]]) / sigma_n**2
    return np.linalg.inv(info)


def noise_model(config):
    """(blur_sigma_px, variance(mu)) of the config's render sensor (sensor.noise_model); (0, None) for a
    config without a render section."""
    return of_sensor(getattr(getattr(config, "render", None), "sensor", None))


def crlb_of(config):
    """crlb_fn(centre_px (2,), m_px (2, 2)) -> (2, 2) bound on the centre of a disc of that image ellipse in
    this config's images (render sensor, scene radiance), or None when the config's sensor has no noise to
    bound."""
    radiance = scene_description().get("radiance", {"white": 1.0, "black": 0.0})
    black = float(radiance["black"])
    contrast = float(radiance["white"]) - black
    blur, variance = noise_model(config)
    if variance is None:
        return None
    return lambda centre, m: crlb_disc_cov_px2(centre, m, black, contrast, blur, variance)
