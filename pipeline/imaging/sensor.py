"""Sensor model: what a camera's electronics make of the rendered radiance (docs/render.md, "Sensor").

The render stage traces a noise-free linear image (radiance 1.0 = the white target); everything after the light
reaches the pixel lives here, so that a change of sensor reuses the traced image (render.py keeps one hash for
the linear image and one for the sensor). Order: Gaussian blur (optics), photon shot noise, read noise,
saturation at the full well, quantisation. Pure functions, no I/O.

Electron scale: `white_e` electrons for radiance 1.0; the ADC's full scale is the full well, so with the defaults
(20,000 of 30,000 e-) the white target sits at two thirds of the range and is never clipped. The black level is
a pedestal: read noise below zero is kept, as in raw data after black-level subtraction, so black pixels are
not censored either (clipping at white and at black had made both levels' noise non-Gaussian and biased their
means by up to 0.3 % of the contrast).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..config import SensorConfig


def full_scale(sensor: SensorConfig) -> float:
    """The ADC's full scale in radiance units (1.0 = white): full well / white_e, or 1.0 without an electron
    scale."""
    if sensor.white_e is None or sensor.full_well_e is None:
        return 1.0
    return sensor.full_well_e / sensor.white_e


def apply_sensor(image: np.ndarray, sensor: SensorConfig, rng: np.random.Generator) -> np.ndarray:
    """(H, W) float32 image in radiance units (1.0 = white) from a linear one (H, W): blur, Poisson shot noise
    on white_e electrons per unit radiance, Gaussian read noise (electrons), saturation at full_well_e, and
    quantisation to `bits` over [0, full scale] (the pedestal keeps values below zero)."""
    out = np.asarray(image, dtype=np.float64)
    if sensor.blur_sigma_px > 0:
        from scipy.ndimage import gaussian_filter

        out = gaussian_filter(out, sensor.blur_sigma_px, mode="nearest", truncate=4.0)
    if sensor.white_e is not None:
        electrons = rng.poisson(np.clip(out, 0, None) * sensor.white_e).astype(np.float64)
        if sensor.read_noise_e > 0:
            electrons += rng.normal(0.0, sensor.read_noise_e, size=out.shape)
        if sensor.full_well_e is not None:
            electrons = np.minimum(electrons, sensor.full_well_e)
        out = electrons / sensor.white_e
    if sensor.bits is not None:
        top = full_scale(sensor)
        step = top / float(2**sensor.bits - 1)
        out = np.round(np.minimum(out, top) / step) * step
    return out.astype(np.float32)


def sensor_image(linear: np.ndarray, sensor: SensorConfig, rng: np.random.Generator, windows=None) -> np.ndarray:
    """The sensor model on a rendered image (H, W): the whole frame, or in ROI mode each rendered window
    (x0, y0, w, h, target_id) alone (only rendered pixels carry signal and noise; the rest stays 0)."""
    if not windows:
        return apply_sensor(linear, sensor, rng)
    image = linear.copy()
    for x0, y0, w, h, _ in windows:
        image[y0 : y0 + h, x0 : x0 + w] = apply_sensor(linear[y0 : y0 + h, x0 : x0 + w], sensor, rng)
    return image


def sensor_variance(mu: np.ndarray, sensor: SensorConfig) -> np.ndarray:
    """(N,) pixel variance (radiance units^2) of the model at mean value mu (N,): shot noise, read noise and the
    quantisation step's uniform error (saturation is not modelled: the white target is below it)."""
    mu = np.clip(np.asarray(mu, dtype=float), 0.0, None)
    var = np.zeros_like(mu)
    if sensor.white_e is not None:
        var = var + mu / sensor.white_e + (sensor.read_noise_e / sensor.white_e) ** 2
    if sensor.bits is not None:
        var = var + (full_scale(sensor) / (2**sensor.bits - 1)) ** 2 / 12.0
    return var


def noise_model(sensor: SensorConfig | None) -> tuple[float, Callable[[np.ndarray], np.ndarray] | None]:
    """(blur_sigma_px, variance(mu)) of a sensor; variance is None for one without noise (or no sensor)."""
    if sensor is None:
        return 0.0, None
    if sensor.white_e is None and sensor.bits is None:
        return float(sensor.blur_sigma_px), None
    return float(sensor.blur_sigma_px), lambda mu: sensor_variance(mu, sensor)
