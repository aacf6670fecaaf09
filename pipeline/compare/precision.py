"""The image precision three ways, and what their differences say: σ̂ from the intersection residuals (no truth),
the detector's own estimate (the fits' covariances), and the error against truth where it exists. Each ratio comes
with its 95 % interval, so "the detector is noisier than it says" and "a photo carries a systematic error" are
reported as what they are (a prediction at σ̂ would hide both: σ̂ follows the noise, and a 0.1 px shift on one
photo inflates it). Pure numpy / scipy."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

# A finding is flagged at this two-sided significance: a 20-case run then raises one by chance with probability 2 %
FLAG_P = 0.001


@dataclass(frozen=True)
class PrecisionCheck:
    """sigma_hat_um: from the residuals (dof nu_hat); sigma_claimed_um: RMS of the detector's own per-coordinate
    sigmas (NaN when the detections carry none); sigma_truth_um: against truth (NaN without truth, dof nu_truth);
    hat_over_claimed, truth_over_claimed: the ratios with their 95 % intervals (lo, hi) under "the detector is as
    precise as it says"; mean_residual_um, mean_residual_t, mean_residual_p: the mean of the residuals along their
    main direction (the y-parallax in the normal case), its t statistic and two-sided p under "no systematic
    error"; flags: the findings in words."""

    sigma_hat_um: float
    nu_hat: float
    sigma_claimed_um: float
    sigma_truth_um: float
    nu_truth: float
    hat_over_claimed: tuple[float, float, float]
    truth_over_claimed: tuple[float, float, float]
    mean_residual_um: float
    mean_residual_t: float
    mean_residual_p: float
    flags: tuple[str, ...]


def _ratio_with_interval(sigma: float, sigma_ref: float, nu: float, level: float = 0.95) -> tuple[float, float, float]:
    """sigma / sigma_ref and the central `level` interval of that ratio when sigma estimates sigma_ref with nu
    degrees of freedom (sqrt(chi2_nu / nu))."""
    if not (math.isfinite(sigma) and math.isfinite(sigma_ref) and sigma_ref > 0 and nu > 0):
        return (float("nan"),) * 3
    a = (1 - level) / 2
    lo, hi = math.sqrt(stats.chi2.ppf(a, nu) / nu), math.sqrt(stats.chi2.ppf(1 - a, nu) / nu)
    return sigma / sigma_ref, lo, hi


def main_direction_scores(residuals_mm: list[np.ndarray]) -> np.ndarray:
    """(sum N_k,) the residuals (N_k, 2k) of every repetition along their common main direction: in the normal
    case each point's residual is one number, the y-parallax, spread over its coordinates."""
    stacked = np.concatenate(residuals_mm)
    _, _, vt = np.linalg.svd(stacked, full_matrices=False)
    return stacked @ vt[0]


def precision_check(residuals_mm: list[np.ndarray], sigma_hat_mm: float, nu_hat: float,
                    claimed_sigma_mm: np.ndarray | None, film_errors_mm: np.ndarray | None, nu_truth: float,
                    k_eff: float, k: int) -> PrecisionCheck:  # fmt: skip
    """The three estimates and their comparisons for one case's image mode.

    residuals_mm: per repetition (N_k, 2k); sigma_hat_mm, nu_hat: σ̂ and its dof; claimed_sigma_mm: (M,) the
    detector's sigma of every film coordinate used (None: not known); film_errors_mm: (M,) detected - true film
    coordinates (None: no truth) with nu_truth dof; k_eff of k repetitions (the mean residual's t test counts
    each point once per effective repetition)."""
    flags = []
    claimed = float(np.sqrt(np.mean(claimed_sigma_mm**2))) if claimed_sigma_mm is not None else float("nan")
    truth = float(np.sqrt(np.mean(film_errors_mm**2))) if film_errors_mm is not None else float("nan")
    hat_ratio = _ratio_with_interval(sigma_hat_mm, claimed, nu_hat)
    truth_ratio = _ratio_with_interval(truth, claimed, nu_truth)
    checks = (("σ̂ from the residuals", hat_ratio, nu_hat), ("the error against truth", truth_ratio, nu_truth))
    for name, (r, lo, hi), nu in checks:
        _, flag_lo, flag_hi = _ratio_with_interval(1.0, 1.0, nu, 1 - FLAG_P)
        if math.isfinite(r) and not flag_lo <= r <= flag_hi:
            word = "noisier" if r > flag_hi else "more precise"
            flags.append(f"detector {word} than it claims: {name} is {r:.2f} x the detector's own σ (95 % if it "
                         f"were right: {lo:.2f}-{hi:.2f})")  # fmt: skip
    s = main_direction_scores(residuals_mm)
    n_eff = max(len(s) * k_eff / k, 2.0)
    t = float(s.mean() / (s.std(ddof=1) / math.sqrt(n_eff))) if len(s) > 1 and s.std() > 0 else 0.0
    p = float(2 * stats.t.sf(abs(t), n_eff - 1))
    if p < FLAG_P:
        flags.append(f"systematic residual: the residuals' mean along their main direction (the y-parallax in the "
                     f"normal case) is {s.mean() * 1e3:.4f} µm, t = {t:.1f} (p = {p:.1g}); a shift between the photos "
                     "inflates σ̂ and every image-mode prediction with it")  # fmt: skip
    return PrecisionCheck(sigma_hat_um=sigma_hat_mm * 1e3, nu_hat=nu_hat, sigma_claimed_um=claimed * 1e3,
                          sigma_truth_um=truth * 1e3, nu_truth=nu_truth, hat_over_claimed=hat_ratio,
                          truth_over_claimed=truth_ratio, mean_residual_um=float(s.mean() * 1e3),
                          mean_residual_t=t, mean_residual_p=p, flags=tuple(flags))  # fmt: skip
