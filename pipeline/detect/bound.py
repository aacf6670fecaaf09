"""Cramér–Rao bounds of a disc centre for the sensor model in use (docs/detect.md, "precision")."""

from __future__ import annotations

import math

import numpy as np
from scipy.special import ndtr

from ..imaging import synthetic
from ..imaging.sensor import noise_model as of_sensor
from ..testfield.plates import PlateLayout, scene_description


def crlb_closed_form_px(radius_px: float, contrast: float, noise_sigma: float, blur_sigma_px: float) -> float:
    """DESIGN.md's Cramér–Rao bound per axis for a disc centre under white Gaussian noise:
    sigma >= (sigma_n / dI) / sqrt(pi rho J), J = 1 / (2 sqrt(pi) sqrt(sigma_b^2 + 1/12)) (the integral of the
    squared line-spread function of the pixel box convolved with the Gaussian blur, taken as a Gaussian)."""
    j = 1.0 / (2.0 * math.sqrt(math.pi) * math.sqrt(blur_sigma_px**2 + 1.0 / 12.0))
    return (noise_sigma / contrast) / math.sqrt(math.pi * radius_px * j)


def crlb_disc_px(radius_px: float, background: float, contrast: float, blur_sigma_px: float, variance) -> float:
    """The same bound for signal-dependent noise: sigma^2 >= 1 / (pi rho dI^2 J_eff) with
    J_eff = ∫ g(s)^2 / Var(b + dI G(s)) ds over the edge profile (g the line-spread function, G its integral).
    `variance(mu)` gives the pixel variance at mean mu. Equals crlb_closed_form_px for constant variance."""
    w = math.sqrt(blur_sigma_px**2 + 1.0 / 12.0)
    s = np.linspace(-8 * w, 8 * w, 4001)
    g = np.exp(-0.5 * (s / w) ** 2) / (math.sqrt(2 * math.pi) * w)
    mu = background + contrast * ndtr(-s / w)
    var = np.asarray(variance(mu), dtype=float)
    if np.any(var <= 0):
        return 0.0
    j_eff = float(np.trapezoid(g * g / var, s))
    return 1.0 / math.sqrt(math.pi * radius_px * contrast**2 * j_eff)


def crlb_numeric_px(
    layout: PlateLayout, radius_px: float, blur_sigma_px: float, variance, step_px: float = 0.01
) -> float:
    """Cramér–Rao bound on u from the rendering model itself: a fronto-parallel plate drawn by
    `synthetic` (pixel-area integral, Gaussian blur) shifted by ±step_px, I = Σ (∂μ/∂u)² / Var(μ) over pixels.
    Position only (the other parameters are nearly orthogonal to it for a symmetric disc)."""
    px_per_m = radius_px / layout.disc_radius_m
    size = int(2 * radius_px + 12 * max(blur_sigma_px, 1.0) + 16)
    shape = (size, size)
    c = (size / 2 + 0.123, size / 2 + 0.377)

    def render(du: float) -> np.ndarray:
        plate = synthetic.PlateInstance(0, synthetic.fronto_parallel((c[0] + du, c[1]), px_per_m))
        # only the disc matters: crop the window around it (the marker lies outside)
        return synthetic.synthetic_image(shape, layout, [plate], blur_sigma_px=blur_sigma_px).astype(np.float64)

    mu = render(0.0)
    dmu = (render(step_px) - render(-step_px)) / (2 * step_px)
    var = np.asarray(variance(mu), dtype=float)
    info = float(np.sum(dmu * dmu / np.maximum(var, 1e-300)))
    return 1.0 / math.sqrt(info) if info > 0 else float("inf")


def noise_model(config):
    """(blur_sigma_px, variance(mu)) of the config's render sensor (sensor.noise_model); (0, None) for a
    config without a render section."""
    return of_sensor(getattr(getattr(config, "render", None), "sensor", None))


def crlb_of(config):
    """crlb_fn(radius_px) -> per-axis bound for a disc in this config's images (render sensor, scene radiance), or
    None when the config's sensor has no noise to bound."""
    radiance = scene_description().get("radiance", {"white": 1.0, "black": 0.0})
    black = float(radiance["black"])
    contrast = float(radiance["white"]) - black
    blur, variance = noise_model(config)
    if variance is None:
        return None
    return lambda r: crlb_disc_px(r, black, contrast, blur, variance)
