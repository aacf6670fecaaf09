"""Rejection tests of a fitted disc, each with the reason recorded: thresholds relative to the image's own
noise and the marker's contrast, so they hold for any exposure level (docs/detect.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .disc_fit import DiscFit
from .settings import DetectSettings

# the tests that compare the fit with the ellipse predicted from the marker (the others judge the fit alone)
PREDICTION_TESTS = ("radius", "centre")


@dataclass(frozen=True)
class Reason:
    """A failed test: its name (fit, contrast, radius, centre, residual, sector) and the sentence for the user."""

    test: str
    text: str


def rejection_reason(fit: DiscFit, centre0_px: np.ndarray, m0_px: np.ndarray, marker_contrast: float,
                     noise: float, settings: DetectSettings) -> Reason | None:  # fmt: skip
    """Why the fit cannot be accepted, or None. centre0_px (2,), m0_px (2, 2): the marker's predicted ellipse;
    noise: the image's median fit residual."""
    p = fit.params
    rho0 = math.sqrt(abs(np.linalg.det(m0_px)))
    rho = math.sqrt(abs(np.linalg.det(fit.m_px)))
    floor = settings.residual_floor * abs(p[6])
    limit = max(settings.max_residual_ratio * noise, floor)
    sector_limit = max(settings.max_sector_ratio * noise, 1.5 * floor)
    shift = float(np.hypot(*(fit.centre_px - centre0_px)))
    if not fit.converged or not np.all(np.isfinite(fit.cov_px2)) or np.linalg.eigvalsh(fit.m_px).min() <= 0:
        return Reason("fit", "fit did not converge")
    if not settings.contrast_range[0] <= p[6] / marker_contrast <= settings.contrast_range[1]:
        return Reason("contrast", f"disc contrast {p[6]:.3g} unlike the marker's {marker_contrast:.3g}")
    if abs(rho / rho0 - 1) > settings.max_radius_error:
        return Reason("radius", f"radius {rho:.2f} px, predicted {rho0:.2f} px")
    if shift > settings.max_centre_shift * rho0 + 1.5:
        return Reason("centre", f"centre {shift:.2f} px from the marker's prediction")
    if fit.residual_rms > limit:
        return Reason("residual", f"fit residual {fit.residual_rms:.3g} above {limit:.3g} (noise {noise:.3g})")
    if fit.sector_rms.max() > sector_limit:
        return Reason(
            "sector", f"sector residual {fit.sector_rms.max():.3g} above {sector_limit:.3g}: occluded or partial"
        )
    return None
