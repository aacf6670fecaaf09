"""One noise mode of the closed loop: triangulate every repetition, measure against truth and judge the
predictions (image mode: the detections; comparator mode: N(0, sigma) added to them)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..accuracy.covariance import rms_sigma_m
from ..accuracy.prediction import case_seed, predict_case
from ..adjustment.intersection import intersect_lsq, normal_case
from ..camera.exposure import case_exposures, is_normal_case
from .correlation import PhotoCorrelation, photo_correlation
from .precision import PrecisionCheck, precision_check
from .statistics import (
    Verdict,
    effective_dof,
    effective_repetitions,
    judge,
    repetition_correlation,
    sigma_from_residuals_mm,
    sigma_from_truth_mm,
    sum_of_squares_correlation,
)


@dataclass(frozen=True)
class ModeResult:
    """Measured against predicted accuracy for one case in one noise mode (sigmas in mm unless named).

    measured_mm: (3,) RMS of LSQ-triangulated - true over points and repetitions; measured_eq456_mm: (3,) the
    same through the paper's equations 4-6 (NaN outside the normal case); sigma_image_um: the image sigma the
    predictions use; sigma_image_truth_um: the image error against truth; predicted_mm: method -> (3,);
    verdict: against the rigorous covariance over the measured points; errors_mm: (N, 3) and ids: (N,) of the
    first repetition, for figures.
    """

    mode: str
    repetitions: int
    n_points: int
    measured_mm: np.ndarray
    measured_eq456_mm: np.ndarray
    sigma_image_um: float
    sigma_image_truth_um: float
    predicted_mm: dict[str, np.ndarray]
    verdict: Verdict
    errors_mm: np.ndarray
    ids: np.ndarray
    film_errors_um: np.ndarray  # (4N,) detected - true film coordinates of the first repetition
    repetition_correlation: float = 0.0  # image mode: share of the error variance common to the repetitions
    precision: PrecisionCheck | None = None  # image mode: σ̂ against the detector's own σ and truth
    weighted: bool = False  # intersection weighted by the detector's covariances, prediction at them
    correlation: PhotoCorrelation | None = None  # image mode with covariances: the photos' shared error


# ids (N,), film (N, 2, 2): (x, z) in mm on photo 1 and photo 2, and optionally the detector's sigma of each (N, 2, 2)
Observation = tuple[np.ndarray, ...]


def _covariances(observations: list[Observation]) -> list[np.ndarray] | None:
    """Each repetition's film covariances (N, 2, 2, 2) when every observation carries finite ones, else None."""
    covs = [o[2] for o in observations if len(o) > 2]
    if len(covs) != len(observations) or not all(np.all(np.isfinite(c)) for c in covs):
        return None
    return covs


def evaluate(
    config,
    case_index: int,
    obj,
    observations: list[Observation],
    mode: str,
    sigma_predict_mm: float | None,
    workers: int | None = None,
) -> ModeResult:
    """Triangulate every repetition, measure against truth and judge against every prediction for the points
    measured in the first repetition.

    sigma_predict_mm a number: the image sigma is known (comparator mode): unweighted intersection, predictions
    at it, chi-square intervals. None (image mode): nothing is known but the photographs. When the detections
    carry their own 2 x 2 covariances, they weight the intersection and every prediction is made at them (the
    scalar models at their RMS), with a chi-square interval: the residuals' sigma0 is set beside them as a check
    (compare/precision.py), not used, because a y-parallax is blind to the part of the error the photos share
    (compare/correlation.py measures it against truth). Without covariances sigma is estimated from the
    unweighted residuals and the interval is F with the residuals' degrees of freedom.
    """
    case = config.cases[case_index]
    e1, e2 = case_exposures(config, case)
    normal = is_normal_case(e1, e2)
    covs = _covariances(observations) if sigma_predict_mm is None else None
    err, err456, film_err, residuals, raw_residuals, per_rep_var, per_rep_cov = [], [], [], [], [], [], []
    weighted_sq, redundancy = 0.0, 0
    for r, (ids, film, *_) in enumerate(observations):
        truth = obj.points_m[ids]
        lsq = intersect_lsq([e1, e2], film, cov_mm2=None if covs is None else covs[r])
        err.append(lsq.points_m - truth)
        residuals.append(lsq.residuals_mm if covs is None else lsq.weighted_residuals)
        raw_residuals.append(lsq.residuals_mm)
        weighted_sq += float(np.sum(lsq.weighted_residuals**2))
        redundancy += len(ids) * lsq.redundancy
        if normal:
            err456.append(normal_case(e1, e2, film[:, 0], film[:, 1]) - truth)
        true_film = np.stack([e1.project_film_mm(truth)[0], e2.project_film_mm(truth)[0]], axis=1)
        film_err.append((film - true_film).ravel())
        per_rep_var.append(np.einsum("nii->ni", lsq.cov_m2))  # relative weights: the dof do not depend on scale
        per_rep_cov.append(lsq.cov_m2)
    nu_sigma = None
    k = len(observations)
    k_eff = float(k)
    rho = 0.0
    precision = None
    correlation = None
    if sigma_predict_mm is None:
        # shared noise makes the repetitions worth fewer: scale every degree of freedom by K_eff / K, the
        # effective number for sums of squares (both the measured RMS and sigma-hat are)
        rho = repetition_correlation(residuals, [o[0] for o in observations])
        k_eff = effective_repetitions(k, rho)
        claimed = None
        if covs is None:
            sigma_predict_mm = sigma_from_residuals_mm(np.concatenate(residuals), redundancy=1)
            sigma_hat_mm = sigma_predict_mm
            nu_sigma = float(redundancy) * k_eff / k
        else:
            # the prediction's sigma comes from the fits, not from the residuals: a y-parallax cannot see an error
            # that both photos share, and the detector's errors do share part of theirs (docs/compare.md)
            claimed = np.concatenate([np.sqrt(np.diagonal(c, axis1=-2, axis2=-1)).ravel() for c in covs])
            sigma_predict_mm = float(np.sqrt(np.mean(claimed**2)))
            sigma_hat_mm = math.sqrt(weighted_sq / redundancy) * sigma_predict_mm
        film_err_all = np.concatenate(film_err)
        precision = precision_check(raw_residuals, sigma_hat_mm, float(redundancy) * k_eff / k, claimed, film_err_all,
                                    len(film_err_all) * k_eff / k, k_eff, k)  # fmt: skip
        if covs is not None:
            correlation = photo_correlation([f.reshape(-1, 2, 2) for f in film_err], [e1, e2],
                                            [obj.points_m[o[0]] for o in observations], covs, k_eff / k)  # fmt: skip
    all_err = np.concatenate(err)
    measured = np.sqrt(np.mean(all_err**2, axis=0)) * 1e3
    measured456 = np.sqrt(np.mean(np.concatenate(err456) ** 2, axis=0)) * 1e3 if normal else np.full(3, np.nan)
    ids0 = observations[0][0]
    mask = np.zeros(len(obj.points_m), dtype=bool)
    mask[ids0] = True
    pred = predict_case(config, case, obj, case_seed(config, case_index), workers, sigma_mm=sigma_predict_mm,
                        measured=mask)  # fmt: skip
    predicted = dict(pred.sigma_mm)
    if covs is not None:  # the rigorous prediction at the detector's own covariances, over every repetition
        predicted["covariance"] = rms_sigma_m(np.concatenate(per_rep_cov)) * 1e3
    nu = np.sum([effective_dof(v) for v in per_rep_var], axis=0) * k_eff / k
    corr_ss = sum_of_squares_correlation(np.concatenate(per_rep_cov))
    verdict = judge(measured, predicted["covariance"], nu, nu_sigma=nu_sigma, corr_ss=corr_ss)
    return ModeResult(
        mode=mode,
        repetitions=len(observations),
        n_points=len(ids0),
        measured_mm=measured,
        measured_eq456_mm=measured456,
        sigma_image_um=sigma_predict_mm * 1e3,
        sigma_image_truth_um=sigma_from_truth_mm(np.concatenate(film_err), 0.0) * 1e3,
        predicted_mm=predicted,
        verdict=verdict,
        errors_mm=err[0] * 1e3,
        ids=ids0,
        film_errors_um=film_err[0] * 1e3,
        repetition_correlation=rho,
        precision=precision,
        weighted=covs is not None,
        correlation=correlation,
    )


def comparator_observations(
    base: Observation, sigma_mm: float, repetitions: int, seed: np.random.SeedSequence
) -> list[Observation]:
    """The paper's simulation through real images: N(0, sigma) added to the detected film coordinates."""
    ids, film, *_ = base
    out = []
    for child in seed.spawn(repetitions):
        rng = np.random.default_rng(child)
        out.append((ids, film + sigma_mm * rng.standard_normal(film.shape)))
    return out
