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
    comparator: ComparatorCheck | None = None

    @classmethod
    def from_dict(cls, data: dict) -> OrientationSummary:
        """The inverse of dataclasses.asdict (orientation.json back to a summary)."""
        stats = {k: CheckStatistic(**data[k]) for k in _STATISTICS}
        comparator = data.get("comparator")
        if comparator is not None:
            comparator = ComparatorCheck(**{**comparator, **{k: CheckStatistic(**comparator[k]) for k in _STATISTICS}})
        return cls(**{**data, **stats, "control_ids": tuple(data["control_ids"]), "comparator": comparator})


_STATISTICS = ("rigorous_plan", "rigorous_height", "hallert_plan", "hallert_height")


@dataclass(frozen=True)
class ComparatorCheck:
    """The check points in comparator mode: the pair oriented again from each of `repetitions` draws of the
    detected film coordinates plus N(0, sigma_um) (the draws the known-orientation comparator uses), each with
    its own draw of the control's survey noise, so that the draws are independent repetitions of the whole
    experiment; the statistics pool their sums of squares (ratio, interval and p as in OrientationSummary, nu
    summed over the draws)."""

    repetitions: int
    sigma_um: float
    rigorous_plan: CheckStatistic
    rigorous_height: CheckStatistic
    hallert_plan: CheckStatistic
    hallert_height: CheckStatistic
    rigorous_p_joint: float
    rigorous_verdict: str


def _statistic(
    errors_m: list[np.ndarray], covs_m2: list[np.ndarray], estimated: list[tuple[float, int]] | None = None
) -> CheckStatistic:
    """The RMS of the errors of one or more independent draws (errors_m: (n_k,) per draw) against predictions
    with joint covariances covs_m2 (n_k, n_k). Their sum of squares has mean sum tr C_k and Satterthwaite dof
    (sum tr C_k)^2 / sum tr(C_k^2). estimated: per draw, (the share of tr C_k that rests on an estimated variance,
    its redundancy) -- Hallert's mu^2 tr Q with 2n - 4 or n - 3 -- whose dof are (sum tr C_k)^2 / sum(share^2 /
    redundancy) (Satterthwaite; the interval is then F); None: a known prediction."""
    e = np.concatenate(errors_m)
    measured, total = _rms(e), sum(float(np.trace(c)) for c in covs_m2)
    predicted = float(np.sqrt(total / len(e)))
    nu = quadratic_form_dof(list(covs_m2))
    nu_sigma = None
    if estimated is not None:
        shares = sum(share**2 / red for share, red in estimated)
        nu_sigma = float(total**2 / shares) if shares > 0 else None
    v = judge(np.array([measured]), np.array([predicted]), np.array([nu]), nu_sigma=nu_sigma)
    return CheckStatistic(measured_mm=measured * 1e3, predicted_mm=predicted * 1e3, ratio=float(v.ratio[0]),
                          lo=float(v.lo[0]), hi=float(v.hi[0]), p=float(v.p_value[0]), nu=float(nu),
                          nu_sigma=nu_sigma)  # fmt: skip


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


@dataclass(frozen=True)
class _Draw:
    """One orientation of the pair and its check points' errors with their predictions.

    err_m, hallert_err_m: (N, 3) errors of the oriented coordinates (7-parameter similarity; after Hallert's plan
    and height adjustments); sigma_m: (N, 3) rigorous standard errors; m_plan_m, m_height_m,
    i_plan_m, i_height_m: (N,) Hallert's m and pointing errors; rigorous: per quantity (plan, height), the check
    points' errors (n,) and their joint covariance (n, n); c_check: the joint covariance of both (plan rows
    first); hallert: per quantity, errors, Hallert's joint model mu^2 Q + i^2 I, and (mu^2 tr Q, redundancy)."""

    rel_sigma0: float
    rel_redundancy: int
    scale_m: float
    sim_sigma0: float
    sim_redundancy: int
    err_m: np.ndarray
    hallert_err_m: np.ndarray
    sigma_m: np.ndarray
    m_plan_m: np.ndarray
    m_height_m: np.ndarray
    i_plan_m: np.ndarray
    i_height_m: np.ndarray
    mu_plan_m: float
    mu_height_m: float
    plan_redundancy: int
    height_redundancy: int
    rigorous: tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
    c_check: np.ndarray
    hallert: tuple[tuple[np.ndarray, np.ndarray, tuple[float, int]], tuple[np.ndarray, np.ndarray, tuple[float, int]]]


def _orient(film, cov_film, camera1, camera2, truth, ctrl, control_m, sigma_c) -> _Draw:
    """Relative, absolute and Hallert's orientation of one set of film coordinates film (N, 2, 2) with
    covariances cov_film (N, 2, 2, 2), judged against truth (N, 3) at the targets not in ctrl (N,) bool, on
    control_m (n, 3) given with noise sigma_c (m)."""
    chk = ~ctrl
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

    # the check points' errors: rigorous joint covariance, plan coordinates and heights
    k = np.flatnonzero(chk)
    plan_rows = (3 * k[:, None] + np.array(PLAN_AXES)).ravel()
    height_rows = 3 * k + HEIGHT_AXIS
    rows_all = np.concatenate([plan_rows, height_rows])
    c_check = ab.cov_m2[np.ix_(rows_all, rows_all)]
    n_plan = len(plan_rows)
    mu_plan, mu_height = float(plan.mu_m), float(height.mu_m)
    q_plan = plan_joint_weight_coefficients(control_m[:, PLAN_AXES], xz[chk])
    q_height = height_joint_weight_coefficients(control_m[:, PLAN_AXES], xz[chk])
    hal_plan = mu_plan**2 * q_plan + np.diag(np.repeat(i_plan[chk], 2) ** 2)
    hal_height = mu_height**2 * q_height + np.diag(i_height[chk] ** 2)
    return _Draw(
        rel_sigma0=rel.sigma0, rel_redundancy=rel.redundancy, scale_m=ab.object_from_model.scale,
        sim_sigma0=ab.object_from_model.sigma0, sim_redundancy=ab.object_from_model.redundancy,
        err_m=err, hallert_err_m=hallert_err, sigma_m=ab.sigma_m,
        m_plan_m=plan.mean_error_m(xz, i_plan), m_height_m=height.mean_error_m(xz, i_height),
        i_plan_m=i_plan, i_height_m=i_height, mu_plan_m=mu_plan, mu_height_m=mu_height,
        plan_redundancy=plan.redundancy, height_redundancy=height.redundancy,
        rigorous=((err[chk][:, PLAN_AXES].ravel(), c_check[:n_plan, :n_plan]),
                  (err[chk][:, HEIGHT_AXIS], c_check[n_plan:, n_plan:])),
        c_check=c_check,
        hallert=((hallert_err[chk][:, PLAN_AXES].ravel(), hal_plan,
                  (mu_plan**2 * float(np.trace(q_plan)), plan.redundancy)),
                 (hallert_err[chk][:, HEIGHT_AXIS], hal_height,
                  (mu_height**2 * float(np.trace(q_height)), height.redundancy))),
    )  # fmt: skip


def _judged(draws: list[_Draw]) -> dict[str, object]:
    """The check-point statistics pooled over independent draws, keyed by the field names OrientationSummary and
    ComparatorCheck share: rigorous_plan, rigorous_height, hallert_plan, hallert_height, rigorous_p_joint,
    rigorous_verdict."""
    rig = [_statistic([d.rigorous[q][0] for d in draws], [d.rigorous[q][1] for d in draws]) for q in range(2)]
    hal = [_statistic([d.hallert[q][0] for d in draws], [d.hallert[q][1] for d in draws],
                      [d.hallert[q][2] for d in draws]) for q in range(2)]  # fmt: skip
    # the plan and height sums of squares share the orientation's error: their correlation over all draws
    groups = [[np.arange(len(d.rigorous[0][0])), np.arange(len(d.rigorous[0][0]), len(d.c_check))] for d in draws]
    corr = quadratic_form_correlation([d.c_check for d in draws], groups)
    measured = np.array([s.measured_mm for s in rig]) * 1e-3
    joint = judge(measured, np.array([s.predicted_mm * 1e-3 for s in rig]), np.array([s.nu for s in rig]),
                  corr_ss=corr)  # fmt: skip
    return {"rigorous_plan": rig[0], "rigorous_height": rig[1], "hallert_plan": hal[0], "hallert_height": hal[1],
            "rigorous_p_joint": joint.p_joint,
            "rigorous_verdict": _verdict(joint.ratio, joint.joint_lo, joint.joint_hi)}  # fmt: skip


def _control(orientation: OrientationConfig, ids, truth, n_targets: int, what: str, seed: int):
    """(ctrl (N,) bool, control_m (n, 3)): the control among the measured targets, given with noise of `seed`."""
    chosen = control_ids(orientation.control, ids, truth)
    ctrl = check_control_measured(chosen, ids, truth, what)
    sigma_c = orientation.control_sigma_mm * 1e-3
    return ctrl, truth[ctrl] + control_noise_m(n_targets, sigma_c, seed)[ids[ctrl]]


def _checked_inputs(ids, true_points_m, film_cov_mm2, what: str):
    ids = np.asarray(ids, dtype=int)
    truth = np.asarray(true_points_m, dtype=float)
    cov_film = np.asarray(film_cov_mm2, dtype=float)
    if not np.all(np.isfinite(cov_film)):
        raise AdjustmentError(
            f"{what}: expected the detector's film covariances (sigma_x_um, sigma_z_um, rho_xz in detections.csv) "
            "for the relative orientation's weights, found NaN; fix: detect the images again with this version"
        )
    _check_not_planar(truth, what)
    return ids, truth, cov_film


def draw_control_seed(seed: int, draw: int) -> int:
    """The control-noise seed of comparator draw `draw`: the configured seed for draw 0 (the image mode's
    control), a child of it for the others."""
    if draw == 0:
        return int(seed)
    return int(np.random.SeedSequence(int(seed), spawn_key=(draw,)).generate_state(1)[0])


def comparator_orientation(
    ids,
    film_draws_mm,
    film_cov_draws_mm2,
    camera1: CameraModel,
    camera2: CameraModel,
    true_points_m,
    n_targets: int,
    orientation: OrientationConfig,
    sigma_um: float,
    what: str = "orientation",
) -> ComparatorCheck:
    """The pair oriented from each comparator draw and judged at the check points, pooled (ComparatorCheck).

    film_draws_mm: K arrays (N, 2, 2) of film coordinates (the detected ones plus the comparator's noise);
    film_cov_draws_mm2: K arrays (N, 2, 2, 2), their covariances (the detector's plus sigma^2 I); the rest as in
    evaluate_orientation. Draw k's control carries the noise of draw_control_seed(control_noise_seed, k)."""
    ids, truth, _ = _checked_inputs(ids, true_points_m, film_cov_draws_mm2[0], what)
    sigma_c = orientation.control_sigma_mm * 1e-3
    draws = []
    for k, (film, cov) in enumerate(zip(film_draws_mm, film_cov_draws_mm2)):
        ctrl, control_m = _control(orientation, ids, truth, n_targets, what,
                                   draw_control_seed(orientation.control_noise_seed, k))  # fmt: skip
        draws.append(_orient(np.asarray(film, dtype=float), np.asarray(cov, dtype=float), camera1, camera2, truth,
                             ctrl, control_m, sigma_c))  # fmt: skip
    return ComparatorCheck(repetitions=len(draws), sigma_um=float(sigma_um), **_judged(draws))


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
    ids, truth, cov_film = _checked_inputs(ids, true_points_m, film_cov_mm2, what)
    ctrl, control_m = _control(orientation, ids, truth, n_targets, what, orientation.control_noise_seed)
    chk = ~ctrl
    d = _orient(np.asarray(film_mm, dtype=float), cov_film, camera1, camera2, truth, ctrl, control_m,
                orientation.control_sigma_mm * 1e-3)  # fmt: skip
    summary = OrientationSummary(
        control_ids=tuple(int(t) for t in ids[ctrl]),
        n_control=int(ctrl.sum()),
        n_check=int(chk.sum()),
        relative_sigma0=d.rel_sigma0,
        relative_redundancy=d.rel_redundancy,
        scale_m=d.scale_m,
        similarity_sigma0=d.sim_sigma0,
        similarity_redundancy=d.sim_redundancy,
        mu_plan_mm=d.mu_plan_m * 1e3,
        mu_height_mm=d.mu_height_m * 1e3,
        plan_redundancy=d.plan_redundancy,
        height_redundancy=d.height_redundancy,
        pointing_plan_mm=_rms(d.i_plan_m[chk]) * 1e3,
        pointing_height_mm=_rms(d.i_height_m[chk]) * 1e3,
        **_judged([d]),
    )
    err, hallert_err, sigma = d.err_m, d.hallert_err_m, d.sigma_m
    m_plan, m_height, i_plan, i_height = d.m_plan_m, d.m_height_m, d.i_plan_m, d.i_height_m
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
