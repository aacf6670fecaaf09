"""One realisation of a block (a strip or ring of photos) adjusted every way seed 002 does, each adjustment judged
(docs/adjustment.md, "The adjust stage"): the independent models (relative orientations, derived observations,
the simultaneous adjustment in each approach x weighting case, the seed's 4 sigma0_hat rejection) and the bundle
on the original film coordinates (Baarda's data snooping), every result's eq. 12A test at the a-priori sigma0 and
its check points against eq. 17. Pure numpy/scipy, no I/O.

Object axes for eq. 17 and Table 11: U = X and V = Z (across the viewing direction, the seed's plan) and W = Y (the
depth, its height), the close-range reading of docs/orientation.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..adjustment.bundle import Bundle, adjust_bundle
from ..adjustment.check_point_precision import check_point_ratios, eq17_standard_errors_mm
from ..adjustment.derived_observations import PhotoObservations, StereoModel, derived_film_mm, form_models
from ..adjustment.derived_weights import SEED_CASES
from ..adjustment.gross_errors import w_critical_value, w_statistics
from ..adjustment.independent_models import ControlPoints, ModelAdjustment, adjust_models
from ..adjustment.joint_covariance import bundle_points_joint_cov_m2, model_points_joint_cov_m2
from ..adjustment.observations import Control, film_observations
from ..adjustment.statistical_tests import (
    AdjustmentResiduals,
    chi2_two_sided_p,
    chi2_variance_test,
    normality_chi2_test,
)
from ..camera.frames import cam_from_object, rotation_deg_from
from ..camera.model import CameraModel
from ..config_adjustment import AdjustmentConfig
from ..errors import AdjustmentError

# U, V, W of eq. 17 as object axes (X, Y, Z) = (0, 1, 2): U = X, V = Z, W = Y
UVW_FROM_XYZ = (0, 2, 1)
# A coordinate left out of the bundle (data snooping) keeps its row with this variance factor: its residual then
# takes up its whole error and nothing else moves (to ~1e-12), which is removing it.
_DROPPED_VARIANCE_FACTOR = 1e12
BUNDLE = "bundle"


@dataclass(frozen=True)
class Measurements:
    """What every photo measured in one realisation, stacked: photo (M,) photo index, target (M,) target id,
    film_mm (M, 2) ideal film (x, z), cov_mm2 (M, 2, 2) their covariance; model (M,) the model a row was measured
    for when each model is measured on its own (`model_measurements: independent`), None when a photo's
    measurements serve every model it is in."""

    photo: np.ndarray
    target: np.ndarray
    film_mm: np.ndarray
    cov_mm2: np.ndarray
    model: np.ndarray | None = None

    def subset(self, at: np.ndarray) -> Measurements:
        model = None if self.model is None else self.model[at]
        return Measurements(self.photo[at], self.target[at], self.film_mm[at], self.cov_mm2[at], model)

    def of_photo(self, k: int, model: int | None = None) -> PhotoObservations:
        at = (self.photo == k) & (True if model is None else self.model == model)
        return PhotoObservations(
            self.target[at], self.film_mm[at], np.sqrt(np.einsum("mii->mi", self.cov_mm2[at])) * 1e3
        )

    def merged(self) -> Measurements:
        """One row per (photo, target): the weighted mean of the models' measurements, (sum C^-1)^-1 sum C^-1 y,
        with its covariance (sum C^-1)^-1 -- the same least-squares information as every measurement (the bundle
        takes each (photo, point) once)."""
        if self.model is None:
            return self
        key = self.photo * (int(self.target.max()) + 1) + self.target
        _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
        info = np.linalg.inv(self.cov_mm2)
        info_sum = np.zeros((len(first), 2, 2))
        np.add.at(info_sum, inverse, info)
        weighted = np.zeros((len(first), 2))
        np.add.at(weighted, inverse, (info @ self.film_mm[:, :, None])[:, :, 0])
        cov = np.linalg.inv(info_sum)
        film = (cov @ weighted[:, :, None])[:, :, 0]
        return Measurements(self.photo[first], self.target[first], film, cov)


@dataclass(frozen=True)
class Judged:
    """One adjustment's result, judged. approach: A, C, D, E, F or "bundle"; weighting: Table 2's case name or
    "observed" (the bundle: the measurements' own covariances). sigma0_sq_um2 with dof and its eq. 12A test at the
    a-priori sigma0_sq_um2_prior: the global test, on every observation before any rejection (under H0 a rejection
    removes only the tail and would bias sigma0_hat^2 low: ~4 % for one observation of w^2 ~ 11 at df 275);
    sigma0_sq_after_um2, dof_after: on the observations kept; n_rejected: by the 4 sigma0_hat rule (models) or
    data snooping (bundle), rejected the indices into the realisation's film coordinates (2 per measurement;
    bundle only); check_ids (n,), check_errors_mm (n, 3) adjusted - true in U, V, W, check_var_mm2 (n, 3) their
    a-priori variances and check_cov_mm2 their joint covariance (they share the photos' errors); points_m (n, 3)
    the adjusted check points (X, Y, Z); normality_p of Baarda's w (image mode)."""

    approach: str
    weighting: str
    sigma0_sq_um2: float
    sigma0_sq_um2_prior: float
    dof: int
    chi2_lo_um2: float
    chi2_hi_um2: float
    chi2_p: float
    n_observations: int  # every observation (before the rejection)
    n_rejected: int
    rejected: tuple[int, ...]
    iterations: int
    check_ids: np.ndarray
    check_errors_mm: np.ndarray
    check_var_mm2: np.ndarray
    points_m: np.ndarray
    normality_p: float
    quadratic_form: float
    check_cov_mm2: np.ndarray  # (3n, 3n) the check points' joint a-priori covariance, U, V, W point-major
    sigma0_sq_after_um2: float = float("nan")  # after the rejection, on the observations kept
    dof_after: int = 0
    # the global test with the derived observations' own count of values, dof - sum_j (N_j - 5): a model's 4 N_j
    # derived coordinates are its measured ones projected onto its coplanarity, 3 N_j + 5 values (the bundle: dof)
    dof_derived: int = 0
    chi2_derived_p: float = float("nan")
    error: str = ""  # why this adjustment could not be made (its other fields are then empty)

    @classmethod
    def failed(cls, approach: str, weighting: str, error: str) -> Judged:
        """An adjustment that could not be made (a singular system: C's shifts on a level strip, say)."""
        nan, empty = float("nan"), np.zeros((0, 3))
        return cls(approach, weighting, nan, nan, 0, nan, nan, nan, 0, 0, (), 0, np.zeros(0, dtype=int), empty, empty,
                   empty, nan, nan, np.zeros((0, 0)), error=error)  # fmt: skip

    @property
    def accepted(self) -> bool:
        return self.chi2_lo_um2 < self.sigma0_sq_um2_prior < self.chi2_hi_um2

    def accepted_derived(self, alpha: float) -> bool:
        return self.chi2_derived_p >= alpha

    def table11(self, level: float = 0.95) -> dict:
        """Table 11's RMSE / S per axis U, V, W and plan P at the check points (check_point_precision.py)."""
        return check_point_ratios(self.check_errors_mm, self.check_var_mm2, level, self.check_cov_mm2)

    def eq17(self):
        """Eq. 17's S_U, S_V, S_W, S_P over the check points (check_point_precision.py)."""
        return eq17_standard_errors_mm(self.check_var_mm2)


def shared_targets(meas: Measurements, a: int, b: int) -> np.ndarray:
    """(N,) sorted target ids measured on both photos a and b: the points of model (a, b)."""
    return np.intersect1d(meas.target[meas.photo == a], meas.target[meas.photo == b])


def block_points(meas: Measurements, pairs: Sequence[tuple[int, int]]) -> np.ndarray:
    """(P,) sorted target ids measured on both photos of at least one model: the points every adjustment has."""
    ids = [shared_targets(meas, a, b) for a, b in pairs]
    return np.unique(np.concatenate(ids)) if ids else np.zeros(0, dtype=int)


def turn_projectors(models: Sequence[StereoModel], sigma_rad: float, rng: np.random.Generator) -> list[StereoModel]:
    """Each model's two projector rotations A_R', A_R'' turned by their own N(0, sigma_rad) per axis before eq.
    1A / 1B (a stereoplotter's setting error; the models' relative orientations then differ from one another as in
    the seed's Table 4B). sigma_rad 0 returns the models as they are."""
    if sigma_rad == 0:
        return list(models)
    out = []
    for m in models:
        turns = [cam_from_object(np.degrees(rng.normal(0.0, sigma_rad, 3))) for _ in range(2)]
        poses = zip(turns, m.cam_from_model, m.centres_m, m.c_mm)
        film = [derived_film_mm(m.model_points_m, t @ r, centre, c) for t, r, centre, c in poses]
        out.append(replace(m, derived_film_mm=np.stack(film, axis=1)))
    return out


def _judge(approach, weighting, s0_sq, s0_sq_prior, dof, n_obs, rejected, iterations, ids, points_m, joint_m2,
           truth_m, z, quadratic_form, alpha) -> Judged:  # fmt: skip
    test = chi2_variance_test(s0_sq, dof, s0_sq_prior, alpha)
    uvw = list(UVW_FROM_XYZ)
    errors_mm = (points_m - truth_m[ids])[:, uvw] * 1e3
    order = (3 * np.arange(len(ids))[:, None] + np.array(uvw)).ravel()
    cov_mm2 = joint_m2[np.ix_(order, order)] * 1e6
    var_mm2 = np.diag(cov_mm2).reshape(-1, 3)
    normality_p = float("nan")  # not computed (comparator repetitions), or too few residuals for its bins
    z = z[np.isfinite(z)]
    if z.size >= 20:
        normality_p = normality_chi2_test(z).p
    return Judged(approach, weighting, float(s0_sq), float(s0_sq_prior), int(dof), test.lo_um2, test.hi_um2, test.p,
                  int(n_obs), len(rejected), tuple(int(i) for i in rejected), int(iterations), ids, errors_mm,
                  var_mm2, points_m, float(normality_p), float(quadratic_form), cov_mm2)  # fmt: skip


def reject_one_at_a_time(adjust, n: int, score, critical: float, max_share: float = 0.1):
    """Drop the observation with the largest score beyond `critical` and adjust again, until none is left, 10 % are
    gone or one more would leave no redundancy. An observation whose removal leaves the adjustment unsolvable (the
    last ray that fixed a point's depth: a point on two level photos without its second x, say) is kept, marked,
    and the next largest tried. adjust(keep (n,) bool) -> result; score(result) -> (kept,) with NaN for the
    untestable. Returns (first result, last result, keep, rejected indices in order)."""
    keep = np.ones(n, dtype=bool)
    res = first = adjust(keep)
    rejected: list[int] = []
    protected: set[int] = set()
    while len(rejected) < max_share * n and res.dof > 1:
        s = score(res)
        kept = np.flatnonzero(keep)
        for pos in np.argsort(-np.nan_to_num(s, nan=-np.inf)):
            if not s[pos] > critical:
                return first, res, keep, rejected
            if kept[pos] in protected:
                continue
            trial = keep.copy()
            trial[kept[pos]] = False
            try:
                res = adjust(trial)
            except AdjustmentError:
                protected.add(int(kept[pos]))
                continue
            keep = trial
            rejected.append(int(kept[pos]))
            break
        else:
            break
    return first, res, keep, rejected


def _standardized(res: ModelAdjustment) -> np.ndarray:
    """(m,) |v_i| / (sigma0_hat sigma_i / sigma0) of every row in keep order (derived coordinates, then weighted
    control): the seed's rule "larger than 4 sigma0_hat" in each residual's own a-priori sigma (the diagonal of
    Sigma_Y), so that it needs no residual cofactors (they cost a dense inverse per adjustment)."""
    v = np.abs(res.residuals_um.ravel()) / res.sigma_prior_um.ravel()
    ctrl = np.abs(res.control_residuals_m / res.control_sigma_m).ravel() if len(res.control_point) else np.zeros(0)
    z = np.concatenate([v * res.sigma0_um, ctrl * res.sigma0_um]) / np.sqrt(res.sigma0_sq_hat_um2)
    return z if res.keep is None else z[res.keep]


def adjust_models_judged(models, control: ControlPoints, approach: str, weighting: int, sigma0_um: float,
                         check_ids: np.ndarray, truth_m: np.ndarray, alpha: float, k: float = 4.0,
                         diagnostics: bool = False) -> tuple[Judged, ModelAdjustment]:  # fmt: skip
    """One approach x weighting on the models' derived observations after the seed's rejection (the largest
    residual beyond k sigma0_hat dropped and the adjustment repeated, until none is left or 10 % are gone).
    diagnostics: also Baarda's w of the final adjustment for the normality test (a dense inverse: image mode)."""
    n = 2 * sum(2 * len(m.ids) for m in models) + (0 if control.sigma_m is None else control.sigma_m.size)

    def adjust(keep: np.ndarray) -> ModelAdjustment:  # the residual cofactors only on every observation
        return adjust_models(models, control, approach, weighting, sigma0_um=sigma0_um, keep=keep.copy(),
                             diagnostics=diagnostics and bool(keep.all()))  # fmt: skip

    first, res, keep, _ = reject_one_at_a_time(adjust, n, _standardized, k)
    z = w_statistics(first.test_residuals(), sigma0_um) if diagnostics else np.full(1, np.nan)
    at = np.searchsorted(res.point_ids, check_ids)
    judged = _judge(approach, res.weighting.name, first.sigma0_sq_hat_um2, sigma0_um**2, first.dof, n, (),
                    res.iterations, check_ids, res.points_m[at], model_points_joint_cov_m2(res, at), truth_m, z,
                    first.quadratic_form, alpha)  # fmt: skip
    dof_derived = first.dof - sum(len(m.ids) - 5 for m in models)
    statistic = first.quadratic_form / sigma0_um**2  # chi2 at the a-priori sigma0 when the counting is right
    p_derived = float(chi2_two_sided_p(statistic, dof_derived)) if dof_derived >= 1 else float("nan")
    return replace(judged, n_rejected=int((~keep).sum()), sigma0_sq_after_um2=res.sigma0_sq_hat_um2,
                   dof_after=res.dof, dof_derived=int(dof_derived), chi2_derived_p=p_derived), res  # fmt: skip


def bundle_start(result: ModelAdjustment, n_photos: int, point_ids: np.ndarray):
    """(rotation_deg (K, 3), position_m (K, 3), points_m (P, 3)) for the bundle from an independent-model result:
    each photo's first rotation (its only one in A and C)."""
    first = [int(np.flatnonzero(result.rotation_photo == k)[0]) for k in range(n_photos)]
    rotation_deg = np.array([rotation_deg_from(result.cam_from_object[h]) for h in first])
    at = np.searchsorted(result.point_ids, point_ids)
    return rotation_deg, result.stations_m.copy(), result.points_m[at]


@dataclass(frozen=True)
class BundleProblem:
    """The bundle of one realisation: its cameras, start values (rotation_deg, position_m (K, 3), start_points_m
    (P, 3)), the measurements of the block's points point_ids (P,) and the control (indices into point_ids)."""

    cameras: tuple[CameraModel, ...]
    rotation_deg: np.ndarray
    position_m: np.ndarray
    start_points_m: np.ndarray
    point_ids: np.ndarray
    meas: Measurements
    control: Control

    def adjust(self, dropped: np.ndarray | None = None) -> Bundle:
        """The bundle with the film coordinates flagged in dropped (2M,) bool (and the weighted control's, 3
        per point after them) carried at a variance 1e12 times their own: left out."""
        point = np.searchsorted(self.point_ids, self.meas.target)
        cov = self.meas.cov_mm2.copy()
        sigma = self.control.sigma_m.copy()
        if dropped is not None and dropped.any():
            d = dropped[: 2 * len(cov)].reshape(-1, 2)
            scale = np.where(d, np.sqrt(_DROPPED_VARIANCE_FACTOR), 1.0)
            cov = cov * scale[:, :, None] * scale[:, None, :]
            weighted = np.isfinite(sigma) & (sigma > 0)
            dc = np.zeros_like(weighted)
            dc[weighted] = dropped[2 * len(cov) :]
            sigma = np.where(dc, sigma * np.sqrt(_DROPPED_VARIANCE_FACTOR), sigma)
        obs = film_observations(self.meas.photo, point, self.meas.film_mm, cov_mm2=cov)
        control = Control(self.control.point, self.control.coordinates_m, sigma)
        return adjust_bundle(list(self.cameras), self.rotation_deg, self.position_m, self.start_points_m, obs,
                             control)  # fmt: skip


def adjust_bundle_judged(problem: BundleProblem, sigma0_um: float, check_ids: np.ndarray, truth_m: np.ndarray,
                         alpha: float, w_alpha: float) -> tuple[Judged, Bundle]:  # fmt: skip
    """The bundle on the original film coordinates after Baarda's data snooping (a-priori sigma0 = 1 against the
    measurements' covariances, reported in um^2 as sigma0_um^2)."""
    last: dict[str, Bundle] = {}
    n_coords = 2 * len(problem.meas.target)

    def adjust(keep: np.ndarray) -> AdjustmentResiduals:
        b = problem.adjust(~keep)
        last["result"] = b
        v, q = b.whitened_residuals()
        dof = b.redundancy - int((~keep).sum())
        return AdjustmentResiduals(v_um=sigma0_um * v[keep], dof=dof, qvv_diag=q[keep])

    weighted = np.isfinite(problem.control.sigma_m) & (problem.control.sigma_m > 0)
    n = n_coords + int(weighted.sum())
    first, final, _, rejected = reject_one_at_a_time(
        adjust, n, lambda r: np.abs(w_statistics(r, sigma0_um)), w_critical_value(w_alpha)
    )
    b = last["result"]
    at = np.searchsorted(problem.point_ids, check_ids)
    s0_sq = first.sigma0_sq_hat_um2
    judged = _judge(BUNDLE, "observed", s0_sq, sigma0_um**2, first.dof, n, tuple(rejected), b.iterations, check_ids,
                    b.points_m[at], bundle_points_joint_cov_m2(b, at), truth_m, w_statistics(first, sigma0_um),
                    s0_sq * first.dof / sigma0_um**2, alpha)  # fmt: skip
    return replace(judged, sigma0_sq_after_um2=final.sigma0_sq_hat_um2, dof_after=final.dof, dof_derived=first.dof,
                   chi2_derived_p=judged.chi2_p), b  # fmt: skip


def adjust_realisation(meas: Measurements, cameras: Sequence[CameraModel], pairs, control_ids: np.ndarray,
                       control_m: np.ndarray, settings: AdjustmentConfig, sigma0_um: float, truth_m: np.ndarray,
                       rng: np.random.Generator,
                       diagnostics: bool = False) -> tuple[list[Judged], Bundle | None]:  # fmt: skip
    """Every adjustment of one realisation, judged: each approach x weighting of settings, then the bundle (started
    from the best-fitting one's result). meas: the measurements of the block's points only (block_points), so that
    the bundle's rejected indices are indices into meas's film coordinates; control_ids (C,) among those points,
    control_m (C, 3) their given coordinates; truth_m (T, 3) every target's true coordinates by id; rng draws the
    projector turns; diagnostics: the models' residual cofactors for the normality test (image mode). Returns the
    judged adjustments and the bundle (None without one)."""
    n_photos = len(cameras)
    points = np.unique(meas.target)
    check_ids = np.setdiff1d(points, control_ids)
    if meas.model is None:
        models = form_models([meas.of_photo(k) for k in range(n_photos)], list(cameras), pairs)
    else:  # each model from its own measurements
        models = [form_models([meas.of_photo(k, j) for k in range(n_photos)], list(cameras), [pair])[0]
                  for j, pair in enumerate(pairs)]  # fmt: skip
    models = turn_projectors(models, settings.projector_sigma_mrad * 1e-3, rng)
    sigma_m = settings.control_sigma_mm * 1e-3
    control = ControlPoints(control_ids, control_m, None if sigma_m == 0 else sigma_m)
    out, first, best = [], None, np.inf
    for w in settings.weightings:
        for a in settings.approaches:
            try:
                judged, res = adjust_models_judged(models, control, a, w, sigma0_um, check_ids, truth_m,
                                                   settings.alpha, diagnostics=diagnostics)  # fmt: skip
            except AdjustmentError as exc:  # this approach alone: the others and the bundle go on
                out.append(Judged.failed(a, SEED_CASES[w].name, str(exc)))
                continue
            out.append(judged)
            # the bundle starts from the adjustment that fits best: one that cannot absorb what the models carry
            # (A under projector turns) can be far off, and a start that far may end in another minimum
            if first is None or judged.sigma0_sq_um2 < best:
                first, best = res, judged.sigma0_sq_um2
    if settings.bundle and first is None:
        raise AdjustmentError(
            "expected at least one approach x weighting to adjust (the bundle starts from it), found every one "
            f"failing; the first: {out[0].error}"
        )
    if settings.bundle:
        rot, pos, pts = bundle_start(first, n_photos, points)
        ctrl = Control.of(np.searchsorted(points, control_ids), control_m, sigma_m)
        problem = BundleProblem(tuple(cameras), rot, pos, pts, points, meas.merged(), ctrl)
        judged, bundle = adjust_bundle_judged(problem, sigma0_um, check_ids, truth_m, settings.alpha,
                                              settings.w_test_alpha)  # fmt: skip
        return [*out, judged], bundle
    return out, None
