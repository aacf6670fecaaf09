"""The correlation between the two photos' image errors, measured against truth, and the rigorous prediction that
allows for it. A target has nearly the same size, row and shape on both photos of a pair, so part of the detector's
deterministic error is common to them. The intersection residual (the y-parallax) is the difference of the two
photos' errors and cannot see that part, while the object coordinates that average the photos (Z in the normal
case) take it in full: with a correlation r, σ̂ from the residuals scales with √(1 − r), the Z error with
√(1 + r). Pure numpy / scipy."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

from ..accuracy.covariance import rms_sigma_m
from ..adjustment.intersection import sandwich_covariance_m2
from ..camera.exposure import Exposure
from .precision import FLAG_P

AXES = ("x", "z")


@dataclass(frozen=True)
class PhotoCorrelation:
    """r: (2,) correlation of the two photos' standardised errors (detected - true, over the detector's own sigma)
    per film axis (x, z), about zero, pooled over points and repetitions; lo, hi: (2,) its 95 % interval (Fisher
    z with n_eff pairs, the repetitions counted by their effective number); p: (2,) two-sided p-value under "no
    correlation"; predicted_mm: (3,) the rigorous prediction at the detector's covariances with these
    correlations between the photos (G C Gᵀ through the weighted intersection); flags: the findings in words."""

    r: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    p: np.ndarray
    n_eff: float
    predicted_mm: np.ndarray
    flags: tuple[str, ...]


def photo_correlation(
    film_errors_mm: list[np.ndarray],
    exposures: list[Exposure],
    points_m: list[np.ndarray],
    film_cov_mm2: list[np.ndarray],
    share: float,
) -> PhotoCorrelation:
    """The between-photo correlation of one case's image errors and the prediction that includes it.

    Per repetition: film_errors_mm (N_k, 2, 2) detected - true (photo, axis); points_m (N_k, 3) the true points;
    film_cov_mm2 (N_k, 2, 2, 2) the detector's covariances (photo, 2 x 2). share: K_eff / K, the worth of the
    repetitions for second moments (they share the render's residue)."""
    std = [e / np.sqrt(np.diagonal(c, axis1=-2, axis2=-1)) for e, c in zip(film_errors_mm, film_cov_mm2)]
    u = np.concatenate(std)  # (M, 2 photos, 2 axes)
    r = np.sum(u[:, 0] * u[:, 1], axis=0) / np.sqrt(np.sum(u[:, 0] ** 2, axis=0) * np.sum(u[:, 1] ** 2, axis=0))
    n_eff = max(len(u) * share, 4.0)
    half = stats.norm.ppf(0.975) / math.sqrt(n_eff - 3)
    z = np.arctanh(np.clip(r, -0.999999, 0.999999))
    lo, hi = np.tanh(z - half), np.tanh(z + half)
    p = 2 * stats.norm.sf(np.abs(z) * math.sqrt(n_eff - 3))
    covs = []
    for pts, cov in zip(points_m, film_cov_mm2):
        full = np.zeros((len(pts), 4, 4))
        full[:, :2, :2], full[:, 2:, 2:] = cov[:, 0], cov[:, 1]
        for a in range(2):
            cross = r[a] * np.sqrt(cov[:, 0, a, a] * cov[:, 1, a, a])
            full[:, a, 2 + a] = full[:, 2 + a, a] = cross
        covs.append(sandwich_covariance_m2(exposures, pts, cov, full))
    flags = tuple(
        f"errors correlate between the photos in {AXES[a]}: r = {r[a]:+.3f} (95 %: {lo[a]:+.3f} to {hi[a]:+.3f}, "
        f"p = {p[a]:.1g}); the residuals cannot see the shared part, so σ̂ runs low and the coordinates that average "
        "the photos carry more error than predicted"
        for a in range(2)
        if p[a] < FLAG_P
    )
    return PhotoCorrelation(r=r, lo=lo, hi=hi, p=p, n_eff=n_eff, predicted_mm=rms_sigma_m(np.concatenate(covs)) * 1e3,
                            flags=flags)  # fmt: skip
