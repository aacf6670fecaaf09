"""Bundle adjustment on the original image coordinates: photos and points in one least-squares adjustment of the
collinearity equations (the fully analytical reference of seed 002). Pure numpy/scipy, no I/O.

Unknowns: per photo the six exterior elements (omega, phi, kappa, X0, Y0, Z0), in this package's rotation
convention (cam_from_object = R_y(kappa) R_z(phi) R_x(omega)), linearised as a small rotation about the object
axes so that phi = +-90 deg is no gimbal lock (collinearity.py); per point (X, Y, Z) in m.
Interior orientation is known and fixed (one CameraModel per photo); observations are ideal film coordinates, so
distortion is taken out at the boundary (`pixel_observations`) with the covariance carried through its Jacobian.
Self-calibration would widen the photo block of schur.py from 6 to 6 + its interior elements.

Datum: control points, each coordinate fixed (sigma 0), weighted (a-priori sigma) or free (inf), and/or photo
elements held fixed. Without control, hold one photo fixed and one coordinate of a second photo's projection
centre (the scale): seven conditions. Fewer than seven conditions are refused before solving, a degenerate
datum (collinear control, ...) when the reduced system is factored. A free network (inner constraints) is not
implemented.

Solver: Levenberg-Marquardt that starts as plain Gauss-Newton (damping only after a step that raises the cost)
on the normal equations with the point block eliminated (schur.py); it stops when every unknown's step is below
`tol` times its conditional standard deviation 1 / sqrt(N_jj). docs/adjustment.md gives the measurements behind
the choice against scipy.optimize.least_squares.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..camera.frames import rotation_deg_from
from ..camera.model import CameraModel
from ..errors import AdjustmentError
from .collinearity import N_EXTERIOR, angles_from_delta, project_with_jacobians, rotation_increment, rotation_matrices
from .observations import (
    Control,
    Observations,
    cameras_per_photo,
    film_observations,
    finite_array,
    index_array,
    pixel_observations,
)
from .schur import NormalBlocks, Structure, cofactors, normal_blocks, solve_steps

# Damping schedule: factor on a rejected / accepted step; below _LAMBDA_MIN the damping is dropped (pure
# Gauss-Newton, whose steps converge quadratically on a bundle this close to its solution).
_LAMBDA_UP, _LAMBDA_DOWN, _LAMBDA_FIRST, _LAMBDA_MIN, _LAMBDA_MAX = 10.0, 10.0, 1e-4, 1e-9, 1e8
# Damping below which a step that small means convergence (it shrinks the step by less than 1 / (1 + lambda)).
_LAMBDA_CONVERGED = 1.0
MIN_DATUM_CONDITIONS = 7


@dataclass(frozen=True)
class Bundle:
    """The adjusted bundle.

    rotation_deg: (P, 3) (omega, phi, kappa); position_m: (P, 3); points_m: (N, 3); residuals_mm: (M, 2)
    observed - adjusted film coordinates, in the caller's order; control_residuals_m: (K, 3) given - adjusted (0
    for fixed or free coordinates); sigma0_sq: a-posteriori variance factor v^T P v / redundancy against the
    given covariances (1 when they are right); redundancy: observations (2M + weighted control coordinates) -
    free unknowns; iterations: accepted steps; photo_cov_prior: (6P, 6P) cofactor of the photo elements (rad,
    m; sigma0 = 1, zero for fixed elements); point_cov_prior_m2: (N, 3, 3) each point's cofactor block;
    residual_cofactor_mm2: (M, 2, 2) Q_vv per observation (its 2 x 2 block; Baarda's q_vv,ii on its diagonal);
    control_residual_cofactor_m2: (K, 3, 3); observations, control_sigma_m (K, 3): the input, for the
    redundancy numbers; timings_s: seconds spent iterating and on the cofactors. The cofactors are None when not
    asked for. photo_cov_prior's rotation rows are NaN for a photo at the gimbal lock phi = +-90 deg.
    """

    rotation_deg: np.ndarray
    position_m: np.ndarray
    points_m: np.ndarray
    residuals_mm: np.ndarray
    control_residuals_m: np.ndarray
    sigma0_sq: float
    redundancy: int
    iterations: int
    observations: Observations
    photo_cov_prior: np.ndarray | None = None
    point_cov_prior_m2: np.ndarray | None = None
    residual_cofactor_mm2: np.ndarray | None = None
    control_residual_cofactor_m2: np.ndarray | None = None
    control_sigma_m: np.ndarray | None = None
    timings_s: dict = field(default_factory=dict)
    point_gain: tuple | None = None  # (Y^T (M, 3, 6), point (M,), photo (M,)) by point: joint_covariance.py
    photo_cofactor_delta: np.ndarray | None = None  # (6P, 6P) photo_cov_prior in the rotation increments

    @property
    def cam_from_object(self) -> np.ndarray:
        """(P, 3, 3) rotations."""
        return rotation_matrices(np.radians(self.rotation_deg))

    @property
    def point_cov_m2(self) -> np.ndarray:
        """(N, 3, 3) a-posteriori covariance sigma0_sq * point_cov_prior_m2."""
        return self.sigma0_sq * self.point_cov_prior_m2

    @property
    def observation_redundancy(self) -> np.ndarray:
        """(M,) redundancy number of each observation, trace(Q_vv P) of its 2 x 2 block (0..2)."""
        return np.einsum("mij,mji->m", self.residual_cofactor_mm2, np.linalg.inv(self.observations.cov_mm2))

    def whitened_residuals(self) -> tuple[np.ndarray, np.ndarray]:
        """(v', q') for Baarda's w-test, w_i = v'_i / sqrt(q'_i) in units of the a-priori sigma0 = 1: the
        corrections v = adjusted - observed (the seed's V of eq. 3, the sign statistical_tests.AdjustmentResiduals
        takes; residuals_mm has the other) of every observation whitened by its covariance, v' = R v and
        q' = diag(R Q_vv R^T) with R C R^T = I (x, z of observation 0, then 1, ...), then the weighted control
        coordinates v / sigma, q_vv / sigma^2. sum v'^2 = v^T P v and sum q' = redundancy."""
        r = np.linalg.inv(np.linalg.cholesky(self.observations.cov_mm2))
        v = -(r @ self.residuals_mm[:, :, None])[:, :, 0].ravel()
        q = np.einsum("mii->mi", r @ self.residual_cofactor_mm2 @ r.transpose(0, 2, 1)).ravel()
        weighted = np.isfinite(self.control_sigma_m) & (self.control_sigma_m > 0)
        sig = self.control_sigma_m[weighted]
        q_ctrl = np.einsum("kii->ki", self.control_residual_cofactor_m2)[weighted]
        v_ctrl = -self.control_residuals_m[weighted] / sig
        return np.concatenate([v, v_ctrl]), np.concatenate([q, q_ctrl / sig**2])

    @property
    def control_redundancy(self) -> np.ndarray:
        """(K,) redundancy of each control point's weighted coordinates (0..3)."""
        w = np.where(np.isfinite(self.control_sigma_m) & (self.control_sigma_m > 0), self.control_sigma_m, np.inf)
        return np.einsum("kii,ki->k", self.control_residual_cofactor_m2, 1.0 / w**2)


def _photo_mask(fixed, n_photos: int) -> np.ndarray:
    """(P, 6) 1.0 for a free photo element, 0.0 for a fixed one."""
    if fixed is None:
        return np.ones((n_photos, N_EXTERIOR))
    arr = np.asarray(fixed)
    if arr.dtype == bool and arr.shape == (n_photos, N_EXTERIOR):
        partial = np.flatnonzero(arr[:, :3].any(1) & ~arr[:, :3].all(1))
        if len(partial):
            # the iterations turn a photo by a small rotation about all three axes (collinearity.py): one angle
            # alone has no column of its own to hold
            raise AdjustmentError(
                f"bundle: expected a photo's rotation held fixed as a whole, found photos "
                f"{partial[:10].tolist()} with one or two of omega, phi, kappa fixed; fix: fix "
                "all three or none (position coordinates may be fixed one by one)"
            )
        return (~arr).astype(float)
    idx = index_array(arr, "fixed_photo_elements (photo indices, or a (P, 6) bool mask)")
    if np.any((idx < 0) | (idx >= n_photos)):
        raise AdjustmentError(
            f"bundle: expected fixed photos in 0..{n_photos - 1}, found {idx.tolist()}; fix: index the photos from 0"
        )
    mask = np.ones((n_photos, N_EXTERIOR))
    mask[idx] = 0.0
    return mask


def _check_counts(obs: Observations, n_photos: int, n_points: int, photo_free, controlled) -> None:
    for name, idx, n in (("photo", obs.photo, n_photos), ("point", obs.point, n_points)):
        if len(idx) and (idx.min() < 0 or idx.max() >= n):
            raise AdjustmentError(
                f"bundle: expected observation {name} indices in 0..{n - 1}, found "
                f"{idx.min()}..{idx.max()}; fix: index the {name}s from 0"
            )
    pair = obs.photo * n_points + obs.point
    if len(np.unique(pair)) != len(pair):
        raise AdjustmentError(
            "bundle: expected each point at most once per photo, found duplicate (photo, point) "
            "observations; fix: merge or drop the duplicates"
        )
    per_point = np.bincount(obs.point, minlength=n_points)
    need = np.where(controlled.sum(1) == 3, 1, 2)
    short = np.flatnonzero(per_point < need)
    if len(short):
        raise AdjustmentError(
            f"bundle: expected every point on >= 2 photos (>= 1 when all 3 coordinates are controlled), found "
            f"{len(short)} short (points {short[:10].tolist()}, on {per_point[short[:10]].tolist()} photos); fix: "
            "drop them, measure them on more photos, or give them control"
        )
    per_photo = np.bincount(obs.photo, minlength=n_photos)
    weak = np.flatnonzero((per_photo < 3) & (photo_free.sum(1) > 0))
    if len(weak):
        raise AdjustmentError(
            f"bundle: expected every free photo to observe >= 3 points, found photos "
            f"{weak[:10].tolist()} with {per_photo[weak[:10]].tolist()}; fix: measure more points "
            "on them or hold them fixed"
        )


def _datum(photo_free: np.ndarray, controlled: np.ndarray) -> None:
    conditions = int((photo_free == 0).sum() + controlled.sum())
    if conditions < MIN_DATUM_CONDITIONS:
        raise AdjustmentError(
            f"bundle: expected a datum of >= {MIN_DATUM_CONDITIONS} conditions (position, rotation, scale), found "
            f"{int(controlled.sum())} controlled point coordinates and {int((photo_free == 0).sum())} fixed photo "
            "elements; fix: give control (>= 3 points not on a line, fixed or weighted), or hold one photo fixed "
            "and one coordinate of a second photo's projection centre (fixed_photo_elements)"
        )


def _angles_cofactor(q_delta: np.ndarray, angles_rad: np.ndarray) -> np.ndarray:
    """(6P, 6P) cofactor of (delta, C) per photo -> of (omega, phi, kappa, C): T Q T^T with T block diagonal,
    d angles / d delta on each photo's rotation block (NaN rows at a gimbal lock)."""
    n = len(angles_rad)
    t = np.zeros((n, N_EXTERIOR, N_EXTERIOR))
    t[:, :3, :3] = angles_from_delta(angles_rad)
    t[:, 3:, 3:] = np.eye(3)
    q4 = q_delta.reshape(n, N_EXTERIOR, n, N_EXTERIOR)
    return np.einsum("jab,jblc,ldc->jald", t, q4, t).reshape(q_delta.shape)


def _cofactor_outputs(cof, state, o_photo, o_point, o_cov, photo_free, point_free, ctrl_w, k_pts) -> dict:
    """Bundle's cofactor fields from the reduced system's, fixed elements zeroed (schur.py's 1 on their diagonal),
    residual cofactors Q_vv = Q_ll - A Q_xx A^T per observation from its photo's, point's and their cross
    blocks, and the weighted control's Q_vv = diag(sigma^2) - Q_point (observations in st's order)."""
    n_photos = len(photo_free)
    mask_c = photo_free.ravel()
    q_photo = cof.photo * mask_c[:, None] * mask_c[None, :]
    q_point = cof.point * point_free[:, :, None] * point_free[:, None, :]
    a = state.jac_ext * photo_free[o_photo][:, None, :]
    b = state.jac_pt * point_free[o_point][:, None, :]
    q_jj = q_photo.reshape(n_photos, N_EXTERIOR, n_photos, N_EXTERIOR)[o_photo, :, o_photo, :]  # (M, 6, 6)
    cross = b @ cof.point_photo @ a.transpose(0, 2, 1)
    q_hat = a @ q_jj @ a.transpose(0, 2, 1) + b @ q_point[o_point] @ b.transpose(0, 2, 1) + cross
    q_hat += cross.transpose(0, 2, 1)
    weighted = ctrl_w > 0
    ctrl_var = np.zeros((len(k_pts), 3, 3))
    ctrl_var[:, [0, 1, 2], [0, 1, 2]] = 1.0 / np.where(weighted, ctrl_w, np.inf)
    both = weighted[:, :, None] & weighted[:, None, :]
    return {
        "photo_cov_prior": q_photo,
        "point_cov_prior_m2": q_point,
        "residual_cofactor_mm2": o_cov - q_hat,
        "control_residual_cofactor_m2": np.where(both, ctrl_var - q_point[k_pts], 0.0),
    }


@dataclass
class _State:
    rot: np.ndarray  # (P, 3, 3) cam_from_object
    pos: np.ndarray  # (P, 3)
    points: np.ndarray  # (N, 3)
    film: np.ndarray = None
    cost: float = np.inf
    jac_ext: np.ndarray = None
    jac_pt: np.ndarray = None
    r_w: np.ndarray = None  # (M, 2) whitened residuals, observed - computed


def adjust_bundle(
    cameras: CameraModel | Sequence[CameraModel],
    rotation_deg,
    position_m,
    points_m,
    observations: Observations,
    control: Control | None = None,
    fixed_photo_elements=None,
    *,
    max_iterations: int = 50,
    tol: float = 1e-4,
    covariance: bool = True,
) -> Bundle:
    """Adjust photos and points to the observations (least squares on the collinearity equations).

    cameras: a CameraModel or one per photo; rotation_deg (P, 3), position_m (P, 3), points_m (N, 3): start
    values (a fixed element keeps its value; a fixed control coordinate is set to the control's);
    fixed_photo_elements: photo indices held fixed, or a (P, 6) bool mask over (omega, phi, kappa, X0, Y0, Z0).
    covariance: compute the cofactors (points, photos, residuals) from the reduced system.
    """
    t0 = time.perf_counter()
    rot = finite_array(
        rotation_deg, (len(np.asarray(rotation_deg)), 3), "rotation_deg", "(omega, phi, kappa) per photo"
    )
    n_photos = len(rot)
    pos = finite_array(position_m, (n_photos, 3), "position_m", "one projection centre per photo, in m")
    pts = finite_array(points_m, (len(np.asarray(points_m)), 3), "points_m", "start values (X, Y, Z) per point, in m")
    n_points = len(pts)
    cams = cameras_per_photo(cameras, n_photos)
    if not isinstance(observations, Observations):
        raise AdjustmentError(
            "bundle: expected Observations, found "
            f"{type(observations).__name__}; fix: build them with film_observations or "
            "pixel_observations"
        )
    m = len(observations.photo)
    shapes = (observations.point.shape, observations.film_mm.shape, observations.cov_mm2.shape)
    if shapes != ((m,), (m, 2), (m, 2, 2)):
        raise AdjustmentError(
            f"bundle: expected Observations with point (M,), film_mm (M, 2), cov_mm2 (M, 2, 2) for M = {m}, found "
            f"{shapes}; fix: build them with film_observations or pixel_observations"
        )
    photo_free = _photo_mask(fixed_photo_elements, n_photos)
    ctrl_w = np.zeros((n_points, 3))  # 1 / sigma^2 of weighted coordinates
    ctrl_xyz = np.zeros((n_points, 3))
    fixed_pt = np.zeros((n_points, 3), dtype=bool)
    if control is not None:
        if len(control.point) and (control.point.min() < 0 or control.point.max() >= n_points):
            raise AdjustmentError(
                f"bundle: expected control points in 0..{n_points - 1}, found "
                f"{control.point.min()}..{control.point.max()}; fix: index the points from 0"
            )
        if len(np.unique(control.point)) != len(control.point):
            raise AdjustmentError("bundle: expected each control point once, found duplicates; fix: merge them")
        s = control.sigma_m
        fixed_pt[control.point] = s == 0
        ctrl_w[control.point] = np.where(np.isfinite(s) & (s > 0), 1.0 / np.where(s > 0, s, 1.0) ** 2, 0.0)
        ctrl_xyz[control.point] = control.coordinates_m
    controlled = fixed_pt | (ctrl_w > 0)
    _check_counts(observations, n_photos, n_points, photo_free, controlled)
    _datum(photo_free, controlled)
    pts = np.where(fixed_pt, ctrl_xyz, pts)
    point_free = (~fixed_pt).astype(float)
    n_unknowns = int(photo_free.sum() + point_free.sum())
    redundancy = 2 * len(observations.photo) + int((ctrl_w > 0).sum()) - n_unknowns
    if redundancy < 1:
        raise AdjustmentError(
            f"bundle: expected more observations than unknowns, found {2 * len(observations.photo)}"
            f" film coordinates and {int((ctrl_w > 0).sum())} weighted control coordinates for "
            f"{n_unknowns} unknowns; fix: measure more points or photos"
        )

    order = np.lexsort((observations.photo, observations.point))  # by point: pairs and point blocks contiguous
    o_photo, o_point = observations.photo[order], observations.point[order]
    o_film, o_cov = observations.film_mm[order], observations.cov_mm2[order]
    whiten = np.linalg.inv(np.linalg.cholesky(o_cov))  # W C W^T = I
    # uncorrelated x, z (the usual sigma per coordinate): whitening is a row scaling, 4x cheaper than W @ J
    diagonal = not np.any(whiten[:, 1, 0])
    w_diag = np.einsum("mii->mi", whiten)[:, :, None]

    def whitened(x: np.ndarray) -> np.ndarray:
        """(M, 2, ...) -> the same with each observation's rows whitened."""
        if x.ndim == 2:
            return w_diag[:, :, 0] * x if diagonal else (whiten @ x[:, :, None])[:, :, 0]
        return w_diag * x if diagonal else whiten @ x

    mask_ext = None if photo_free.all() else photo_free[o_photo][:, None, :]
    mask_pt = None if point_free.all() else point_free[o_point][:, None, :]
    structure = Structure.of(o_photo, o_point, n_photos, n_points)
    fixed_diag = np.zeros((n_points, 3, 3))
    fixed_diag[:, [0, 1, 2], [0, 1, 2]] = 1.0 - point_free  # a fixed coordinate's 1 on the diagonal (schur.py)
    point_weight = fixed_diag.copy()
    point_weight[:, [0, 1, 2], [0, 1, 2]] += ctrl_w

    def evaluate(state: _State, jacobians: bool) -> bool:
        film, depth, je, jp = project_with_jacobians(
            cams, state.rot, state.pos, state.points, o_photo, o_point, jacobians
        )
        if not np.all(depth > 0):
            return False
        state.film, state.jac_ext, state.jac_pt = film, je, jp
        state.r_w = whitened(o_film - film)
        state.cost = float(np.sum(state.r_w**2) + np.sum(ctrl_w * (ctrl_xyz - state.points) ** 2))
        return True

    def blocks_of(state: _State) -> NormalBlocks:
        a_w = whitened(state.jac_ext if mask_ext is None else state.jac_ext * mask_ext)
        b_w = whitened(state.jac_pt if mask_pt is None else state.jac_pt * mask_pt)
        nb = normal_blocks(structure, a_w, b_w, state.r_w, point_weight, ctrl_w * (ctrl_xyz - state.points))
        nb.u[:, np.arange(N_EXTERIOR), np.arange(N_EXTERIOR)] += 1.0 - photo_free
        return nb

    state = _State(rot=rotation_matrices(np.radians(rot)), pos=pos, points=pts)
    if not evaluate(state, True):
        raise AdjustmentError(
            "bundle: expected every observed point in front of its photo at the start values, "
            "found some behind; fix: check the start rotations (omega, phi, kappa) and positions"
        )
    lam, iterations, converged = 0.0, 0, False
    while not converged and iterations < max_iterations:
        nb = blocks_of(state)
        scale_c = np.sqrt(np.einsum("pii->pi", nb.u))  # 1 / conditional sigma of each unknown
        scale_p = np.sqrt(np.einsum("nii->ni", nb.v))
        while True:
            dc, dp = solve_steps(structure, nb, lam)
            step = max(np.abs(dc * scale_c).max(), np.abs(dp * scale_p).max())
            dc = dc * photo_free
            trial = _State(
                rot=state.rot @ rotation_increment(dc[:, :3]),
                pos=state.pos + dc[:, 3:],
                points=state.points + dp * point_free,
            )
            # At the solution the cost changes only by its rounding (~1e-14 relative): a step below tol is taken
            # whichever way rounding tips the cost.
            if evaluate(trial, True) and (trial.cost <= state.cost or step < tol):
                converged = step < tol and lam < _LAMBDA_CONVERGED  # a heavily damped step says nothing
                lam = 0.0 if lam / _LAMBDA_DOWN < _LAMBDA_MIN else lam / _LAMBDA_DOWN
                break
            lam = _LAMBDA_FIRST if lam == 0.0 else lam * _LAMBDA_UP
            if lam > _LAMBDA_MAX:
                raise AdjustmentError(
                    f"bundle: expected a step that lowers the cost, found none after damping to "
                    f"{lam:.0e} at iteration {iterations + 1}; fix: check the observations for "
                    "gross errors and the start values"
                )
        state, iterations = trial, iterations + 1
    if not converged:
        raise AdjustmentError(
            f"bundle: expected convergence within {max_iterations} iterations (steps below "
            f"{tol:g} of each unknown's conditional sigma), found the last step larger; fix: "
            "raise max_iterations, improve the start values or look for gross errors"
        )
    t_iter = time.perf_counter()

    rotation_deg = np.array([rotation_deg_from(r) for r in state.rot])
    inverse = np.argsort(order)
    res_mm = (o_film - state.film)[inverse]
    ctrl_res = np.where(ctrl_w > 0, ctrl_xyz - state.points, 0.0)
    out = {}
    if covariance:
        cof = cofactors(structure, blocks_of(state))
        k_pts = control.point if control is not None else np.zeros(0, dtype=np.int64)
        out = _cofactor_outputs(cof, state, o_photo, o_point, o_cov, photo_free, point_free, ctrl_w[k_pts], k_pts)
        out["photo_cofactor_delta"] = out["photo_cov_prior"]
        out["point_gain"] = (cof.point_gain * photo_free[o_photo][:, None, :], o_point, o_photo)
        out["photo_cov_prior"] = _angles_cofactor(out["photo_cov_prior"], np.radians(rotation_deg))
        out["residual_cofactor_mm2"] = out["residual_cofactor_mm2"][inverse]
    return Bundle(
        rotation_deg=rotation_deg,
        position_m=state.pos,
        points_m=state.points,
        residuals_mm=res_mm,
        control_residuals_m=ctrl_res[control.point] if control is not None else np.zeros((0, 3)),
        sigma0_sq=state.cost / redundancy,
        redundancy=redundancy,
        iterations=iterations,
        observations=observations,
        control_sigma_m=control.sigma_m if control is not None else np.zeros((0, 3)),
        timings_s={"iterations": t_iter - t0, "covariance": time.perf_counter() - t_iter},
        **out,
    )


__all__ = ["Bundle", "Control", "Observations", "adjust_bundle", "film_observations", "pixel_observations"]
