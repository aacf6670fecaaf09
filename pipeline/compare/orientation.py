"""Orientation from the photographs, judged at the check points: relative orientation of the pair from its
detections, absolute orientation on the (noisy) control, Hallert's separate plan and height adjustments with his
mean errors m, and the measured check-point errors against both predictions. Pure numpy, no I/O (stages/orient.py
reads and writes; docs/orientation.md).

Plan is object (X, Z), across the viewing direction, height the depth Y (accuracy/hallert.py). The measured plan
RMS pools X and Z per coordinate, as Hallert's m is the standard error of each plan coordinate.

Hallert's adjustments start where his paper starts, from the model after the absolute orientation: the
7-parameter similarity's object coordinates, corrected once more in plan (shift, rotation about Y, scale) and in
height (shift and two tilts) on the same control. Their residuals give his mu in plan and height; his i, the
new point's own pointing error, is the detector's film covariance carried through the point's intersection with
the orientation held fixed (in the object frame), so k = i^2 / mu^2 differs from point to point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..accuracy.hallert import (
    HEIGHT_AXIS,
    PLAN_AXES,
    fit_height,
    fit_plan,
    height_joint_weight_coefficients,
    plan_joint_weight_coefficients,
)
from ..adjustment.absolute import absolute_orientation
from ..adjustment.relative import relative_orientation
from ..camera.model import CameraModel
from ..config_orientation import OrientationConfig
from ..errors import AdjustmentError
from ..testfield.control import check_control_measured, control_ids, control_noise_m
from .statistics import judge, quadratic_form_correlation, quadratic_form_dof

BASE_LENGTH_MODEL = 1.0  # the model's scale: the base is its unit of length; the similarity brings the metres
QUANTITIES = ("plan", "height")
_PLANAR_RATIO = 1e-6  # smallest / largest singular value of the measured targets' spread below which they are a plane


@dataclass(frozen=True)
class CheckStatistic:
    """The RMS over the check points of one quantity against one prediction (mm).

    measured_mm; predicted_mm: RMS of the predicted standard errors; ratio: measured / predicted; lo, hi: its 95 %
    interval when the prediction is right; p: its two-sided p-value; nu: Satterthwaite degrees of freedom of the
    measured sum of squares, (tr C)^2 / tr(C^2) with C the prediction's joint covariance of the check points'
    errors (they share the orientation's error, so nu is well below the number of coordinates); nu_sigma: those
    of the prediction when estimated (Hallert's mu; the interval is then F(nu, nu_sigma)), None when known."""

    measured_mm: float
    predicted_mm: float
    ratio: float
    lo: float
    hi: float
    p: float
    nu: float
    nu_sigma: float | None = None

    @property
    def inside(self) -> bool:
        return self.lo <= self.ratio <= self.hi


@dataclass(frozen=True)
class OrientationSummary:
    """One case's orientation from the photos (scalars; orientation.json and comparison.csv).

    control_ids: the control targets; relative_sigma0 / relative_redundancy: the coplanarity adjustment's
    a-posteriori sigma0 against the detector's covariances (1 when they are right) and N - 5; scale_m: object
    metres per model unit (the base length found); similarity_sigma0 / similarity_redundancy: the weighted
    7-parameter fit's, 3n - 7; mu_plan_mm, mu_height_mm: Hallert's mu with redundancies 2n - 4 and n - 3;
    pointing_plan_mm, pointing_height_mm: RMS of his i over the check points; rigorous_*, hallert_*: the check
    points' measured RMS against the rigorous and Hallert's prediction; rigorous_p_joint, rigorous_verdict: the
    joint test of plan and height against the rigorous prediction."""

    control_ids: tuple[int, ...]
    n_control: int
    n_check: int
    relative_sigma0: float
    relative_redundancy: int
    scale_m: float
    similarity_sigma0: float
    similarity_redundancy: int
    mu_plan_mm: float
    mu_height_mm: float
    plan_redundancy: int
    height_redundancy: int
    pointing_plan_mm: float
    pointing_height_mm: float
    rigorous_plan: CheckStatistic
    rigorous_height: CheckStatistic
    hallert_plan: CheckStatistic
    hallert_height: CheckStatistic
    rigorous_p_joint: float
    rigorous_verdict: str

    @classmethod
    def from_dict(cls, data: dict) -> OrientationSummary:
        """The inverse of dataclasses.asdict (orientation.json back to a summary)."""
        stats = {k: CheckStatistic(**data[k]) for k in ("rigorous_plan", "rigorous_height", "hallert_plan",
                                                        "hallert_height")}  # fmt: skip
        return cls(**{**data, **stats, "control_ids": tuple(data["control_ids"])})


def _statistic(measured_m: float, cov_m2: np.ndarray, nu_sigma: float | None = None) -> CheckStatistic:
    """measured RMS against the prediction with joint covariance cov_m2 of the errors it pools."""
    measured_m = float(measured_m)
    predicted = float(np.sqrt(np.trace(cov_m2) / len(cov_m2)))
    nu = quadratic_form_dof(cov_m2)
    v = judge(np.array([measured_m]), np.array([predicted]), np.array([nu]), nu_sigma=nu_sigma)
    return CheckStatistic(measured_mm=measured_m * 1e3, predicted_mm=predicted * 1e3, ratio=float(v.ratio[0]),
                          lo=float(v.lo[0]), hi=float(v.hi[0]), p=float(v.p_value[0]), nu=nu,
                          nu_sigma=nu_sigma)  # fmt: skip


def _hallert_statistic(measured_m: float, weight_coefficients, mu_m: float, pointing_m, redundancy: int):
    """Against Hallert's joint model mu^2 Q + i^2 I: his mu estimated with `redundancy` dof carries the share
    mu^2 tr Q of the predicted mean square, so the prediction's dof are redundancy (total / that share)^2
    (Satterthwaite; i is computed, not estimated)."""
    cov = mu_m**2 * weight_coefficients + np.diag(np.asarray(pointing_m) ** 2)
    estimated = mu_m**2 * np.trace(weight_coefficients)
    nu_sigma = float(redundancy * (np.trace(cov) / estimated) ** 2) if estimated > 0 else None
    return _statistic(measured_m, cov, nu_sigma)


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.asarray(a) ** 2)))


def _verdict(ratio, lo, hi) -> str:
    worse = [q for q, r, h in zip(QUANTITIES, ratio, hi) if r > h]
    better = [q for q, r, low in zip(QUANTITIES, ratio, lo) if r < low]
    parts = [f"worse than predicted in {' and '.join(worse)}"] if worse else []
    parts += [f"better than predicted in {' and '.join(better)}"] if better else []
    return "; ".join(parts) or "consistent"


def _check_not_planar(points_m: np.ndarray, what: str) -> None:
    """The targets measured on both photos must not all lie on one plane: the coplanarity condition then has a
    second solution (the base along the plane's normal) that fits as well, and RANSAC may pick it."""
    if len(points_m) >= 3:
        sv = np.linalg.svd(points_m - points_m.mean(axis=0), compute_uv=False)
        if sv[2] <= _PLANAR_RATIO * sv[0]:
            raise AdjustmentError(
                f"{what}: expected the {len(points_m)} targets measured on both photos at several depths (not on one "
                "plane) for a relative orientation, found them on one plane; fix: a test object with targets on "
                "two or more planes seen by both photos (a front plane can hide the rear ones: spread the targets)"
            )


def evaluate_orientation(
    ids,
    film_mm,
    film_cov_mm2,
    camera1: CameraModel,
    camera2: CameraModel,
    true_points_m,
    n_targets: int,
    orientation: OrientationConfig,
    what: str = "orientation",
) -> tuple[list[dict[str, object]], OrientationSummary]:
    """Orient a pair from its photos and judge it at the check points.

    ids: (N,) targets measured on both photos; film_mm: (N, 2, 2) their ideal film (x, z) mm on photo 1 and 2;
    film_cov_mm2: (N, 2, 2, 2) the detector's covariances; camera1, camera2: interior orientations; true_points_m:
    (N, 3) the targets' true object coordinates (control is drawn from them with noise, errors measured against
    them); n_targets: targets of the test object (the noise is drawn per id); orientation: the case's block;
    what: the case, for messages. Returns the check_points.csv rows (one per measured target, control and check)
    and the summary.
    """
    ids = np.asarray(ids, dtype=int)
    truth = np.asarray(true_points_m, dtype=float)
    cov_film = np.asarray(film_cov_mm2, dtype=float)
    if not np.all(np.isfinite(cov_film)):
        raise AdjustmentError(
            f"{what}: expected the detector's film covariances (sigma_x_um, sigma_z_um, rho_xz in detections.csv) "
            "for the relative orientation's weights, found NaN; fix: detect the images again with this version"
        )
    _check_not_planar(truth, what)
    chosen = control_ids(orientation.control, ids, truth)
    ctrl = check_control_measured(chosen, ids, truth, what)
    chk = ~ctrl
    sigma_c = orientation.control_sigma_mm * 1e-3
    control_m = truth[ctrl] + control_noise_m(n_targets, sigma_c, orientation.control_noise_seed)[ids[ctrl]]

    film = np.asarray(film_mm, dtype=float)
    rel = relative_orientation(film[:, 0], film[:, 1], camera1, camera2, cov_mm2=cov_film,
                               base_length_m=BASE_LENGTH_MODEL)  # fmt: skip
    ab = absolute_orientation(rel, np.flatnonzero(ctrl), control_m, sigma_c)
    points = ab.points_m
    err = points - truth

    # Hallert's separate adjustments of the absolutely oriented model, on the same (noisy) control
    plan = fit_plan(control_m[:, PLAN_AXES], points[ctrl][:, PLAN_AXES])
    height = fit_height(control_m[:, PLAN_AXES], points[ctrl][:, HEIGHT_AXIS], control_m[:, HEIGHT_AXIS])
    xz = plan.apply(points[:, PLAN_AXES])
    hallert_points = np.column_stack([xz[:, 0], height.apply(xz, points[:, HEIGHT_AXIS]), xz[:, 1]])
    hallert_err = hallert_points - truth
    own = ab.own_cov_m2
    i_plan = np.sqrt((own[:, 0, 0] + own[:, 2, 2]) / 2)
    i_height = np.sqrt(own[:, 1, 1])
    m_plan = plan.mean_error_m(xz, i_plan)
    m_height = height.mean_error_m(xz, i_height)

    # the check points' errors: rigorous joint covariance, plan coordinates and heights
    k = np.flatnonzero(chk)
    plan_rows = (3 * k[:, None] + np.array(PLAN_AXES)).ravel()
    height_rows = 3 * k + HEIGHT_AXIS
    rows_all = np.concatenate([plan_rows, height_rows])
    c_check = ab.cov_m2[np.ix_(rows_all, rows_all)]
    n_plan = len(plan_rows)
    measured = np.array([_rms(err[chk][:, PLAN_AXES]), _rms(err[chk][:, HEIGHT_AXIS])])
    rig = [_statistic(measured[0], c_check[:n_plan, :n_plan]), _statistic(measured[1], c_check[n_plan:, n_plan:])]
    corr = quadratic_form_correlation(c_check, [np.arange(n_plan), np.arange(n_plan, len(rows_all))])
    joint = judge(measured, np.array([s.predicted_mm * 1e-3 for s in rig]), np.array([s.nu for s in rig]),
                  corr_ss=corr)  # fmt: skip
    mu_plan, mu_height = float(plan.mu_m), float(height.mu_m)
    hal = [
        _hallert_statistic(_rms(hallert_err[chk][:, PLAN_AXES]),
                           plan_joint_weight_coefficients(control_m[:, PLAN_AXES], xz[chk]), mu_plan,
                           np.repeat(i_plan[chk], 2), plan.redundancy),
        _hallert_statistic(_rms(hallert_err[chk][:, HEIGHT_AXIS]),
                           height_joint_weight_coefficients(control_m[:, PLAN_AXES], xz[chk]), mu_height,
                           i_height[chk], height.redundancy),
    ]  # fmt: skip
    summary = OrientationSummary(
        control_ids=tuple(int(t) for t in ids[ctrl]),
        n_control=int(ctrl.sum()),
        n_check=int(chk.sum()),
        relative_sigma0=rel.sigma0,
        relative_redundancy=rel.redundancy,
        scale_m=ab.object_from_model.scale,
        similarity_sigma0=ab.object_from_model.sigma0,
        similarity_redundancy=ab.object_from_model.redundancy,
        mu_plan_mm=mu_plan * 1e3,
        mu_height_mm=mu_height * 1e3,
        plan_redundancy=plan.redundancy,
        height_redundancy=height.redundancy,
        pointing_plan_mm=_rms(i_plan[chk]) * 1e3,
        pointing_height_mm=_rms(i_height[chk]) * 1e3,
        rigorous_plan=rig[0],
        rigorous_height=rig[1],
        hallert_plan=hal[0],
        hallert_height=hal[1],
        rigorous_p_joint=joint.p_joint,
        rigorous_verdict=_verdict(joint.ratio, joint.joint_lo, joint.joint_hi),
    )
    sigma = ab.sigma_m
    given = {int(t): g for t, g in zip(ids[ctrl], control_m)}
    rows = []
    for j, t in enumerate(ids):
        row: dict[str, object] = {"target_id": int(t), "role": "control" if ctrl[j] else "check"}
        row.update({f"{a}_m": float(truth[j, q]) for q, a in enumerate("XYZ")})
        row.update({f"error_{a}_mm": float(err[j, q] * 1e3) for q, a in enumerate("XYZ")})
        row["hallert_plan_mm"], row["hallert_height_mm"] = float(m_plan[j] * 1e3), float(m_height[j] * 1e3)
        row.update({f"sigma_{a}_mm": float(sigma[j, q] * 1e3) for q, a in enumerate("XYZ")})
        row.update({f"hallert_error_{a}_mm": float(hallert_err[j, q] * 1e3) for q, a in enumerate("XYZ")})
        row["pointing_plan_mm"], row["pointing_height_mm"] = float(i_plan[j] * 1e3), float(i_height[j] * 1e3)
        g = given.get(int(t))
        row.update({f"control_{a}_m": float("nan") if g is None else float(g[q]) for q, a in enumerate("XYZ")})
        rows.append(row)
    return rows, summary
