"""Independent-model triangulation on the collinearity equations, seed 002 step 3: the derived observations of every
model (derived_observations.py) in one simultaneous least-squares adjustment V = A1 X1 + A2 X2 + W (eq. 2, 3) with
the pass points (X1) and the exposure stations (X2) as unknowns. Pure numpy/scipy, no I/O.

Approaches (Table 4A), the unknowns X2:
  A  6 per photo: station (U_E, V_E, W_E) and rotation cam_from_object;
  C  8 per photo: A's and a shift (x0, z0) of the principal point, the same for both halves of the photo;
  D  3 per photo (the station) and 3 per half-photo (a rotation for each model the photo belongs to);
  E  D with the condition between parameters "both halves of a photo have one rotation": identical with A;
  F  D with the condition between observations "the two rays of a pass point in the triple overlap, one from each
     half, meet at zero space angle" (Fig. 1); implied by D's collinearity equations, so identical with D.
Observation equation of a derived film point y_o (2,) of point X on photo k, half h (eq. 1):

    V_o = f(X, C_k, R_h[, s_k]) - y_o = A1 dX + A2 dX2 + W,   f = (-c p_x / p_y, -c p_z / p_y) [+ s_k],
    p = R_h (X - C_k),   R_h <- exp([delta]x) R_h (a rotation increment delta, rad, on the camera side)

with W = f(x^o) - y (the seed's sign: V + Y = f). Control points are fixed (not unknowns) or weighted
(pseudo-observations X = X_given +- sigma). Gauss-Newton: the 3 x 3 point blocks are eliminated (Schur complement)
and the reduced system of the X2 (and of the weighting's nuisance parameters, derived_weights.py) is solved,
bordered by the approach's conditions (E). sigma0_hat^2 = sigma0^2 V^T Q_Y^-1 V / df, df = n - u + conditions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..camera.frames import cross_matrix, rotation_deg_from
from ..errors import AdjustmentError
from .derived_observations import StereoModel, film_per_camera
from .derived_weights import SEED_CASES, Weighting, derived_covariance
from .model_conditions import convergence_conditions, rotation_conditions
from .model_diagnostics import residual_cofactors
from .model_normals import check_points, reduced, solve_reduced
from .statistical_tests import AdjustmentResiduals
from .strip_formation import StartValues, mean_rotation, strip_formation

APPROACHES = ("A", "C", "D", "E", "F")
_HALF_PHOTO = {"A": False, "C": False, "D": True, "E": True, "F": True}
# Q_vv per model needs the dense covariance of all unknowns: only for problems this small (seconds, < 100 MB).
_DIAGNOSTICS_MAX_UNKNOWNS = 4000


@dataclass(frozen=True)
class ControlPoints:
    """ids (C,) point ids, coords_m (C, 3) object coordinates; sigma_m None (fixed) or a positive scalar, (C,) or
    (C, 3) standard deviations in m (weighted: pseudo-observations)."""

    ids: np.ndarray
    coords_m: np.ndarray
    sigma_m: np.ndarray | float | None = None

    def __post_init__(self):
        ids = np.asarray(self.ids)
        xyz = np.asarray(self.coords_m, dtype=float)
        ok = ids.ndim == 1 and np.issubdtype(ids.dtype, np.integer) and len(np.unique(ids)) == len(ids)
        if not ok or xyz.shape != (len(ids), 3) or not np.all(np.isfinite(xyz)):
            raise AdjustmentError(
                f"ControlPoints: expected unique integer ids (C,) and finite coords_m (C, 3), found ids {ids.shape} "
                f"{ids.dtype} and coords {xyz.shape}; fix: one row of object coordinates (m) per control id"
            )
        sig = None
        if self.sigma_m is not None:
            s = np.asarray(self.sigma_m, dtype=float)
            s = s[:, None] if s.shape == (len(ids),) else s
            try:
                sig = np.array(np.broadcast_to(s, (len(ids), 3)))
            except ValueError:
                sig = np.full((len(ids), 3), np.nan)
            if not np.all(np.isfinite(sig)) or np.any(sig <= 0):
                raise AdjustmentError(
                    f"ControlPoints: expected sigma_m None (fixed) or positive of shape (), ({len(ids)},) or "
                    f"({len(ids)}, 3), found shape {np.shape(self.sigma_m)}; fix: standard deviations in m"
                )
        object.__setattr__(self, "ids", ids.astype(np.int64))
        object.__setattr__(self, "coords_m", xyz)
        object.__setattr__(self, "sigma_m", sig)


@dataclass(frozen=True)
class ModelAdjustment:
    """One approach x weighting case. Variances in um^2, film residuals in um, object coordinates in m.

    sigma0_um: the a-priori sigma0 (eq. 7A: Q_Y = Sigma_Y / sigma0^2); sigma0_sq_hat_um2: V^T Q_Y^-1 V / dof;
    n_observations: the rows that took part: derived film coordinates (2 per point and half-photo), then 3 per
    weighted control point;
    n_unknowns; n_conditions and n_independent_conditions (E's rotation equalities, F's space angles: 2 per ray pair);
    condition_max_rad: F's largest space angle at the solution; iterations: Gauss-Newton steps.
    stations_m (K, 3); rotation_photo, rotation_model (H,): photo and model of each rotation (model -1: the whole
    photo); cam_from_object (H, 3, 3); principal_point_shift_mm (K, 2) (zero but for C).
    point_ids (P,), points_m (P, 3), point_fixed (P,), point_cov_prior_m2 (P, 3, 3) at the a-priori sigma0 (zero
    for fixed control). obs_model, obs_photo, obs_point (n,) (obs_point indexes point_ids), derived_film_mm (n, 2),
    residuals_um (n, 2) = V, sigma_prior_um (n, 2) = sqrt of diag Sigma_Y. control_point (Cw,) indices of the
    weighted control in point_ids, control_residuals_m (Cw, 3) adjusted - given, control_sigma_m (Cw, 3).
    Small problems also: qvv_diag (n, 2), diag Q_vv in the scale of Q_Y; whitened_residuals_um (m,) and
    whitened_qvv (m,) per derived coordinate then per weighted control coordinate, whitened by each model's
    Sigma_Y (R^T R = Q_Y^-1): w_i = v'_i / (sigma0 sqrt(q'_i)) is Baarda's w for any weighting, q'_i sums to dof;
    NaN for rows left out. keep (m,): the rows that took part.
    """

    approach: str
    weighting: Weighting
    sigma0_um: float
    sigma0_sq_hat_um2: float
    dof: int
    n_observations: int
    n_unknowns: int
    n_conditions: int
    n_independent_conditions: int
    condition_max_rad: float
    iterations: int
    stations_m: np.ndarray
    rotation_photo: np.ndarray
    rotation_model: np.ndarray
    cam_from_object: np.ndarray
    principal_point_shift_mm: np.ndarray
    point_ids: np.ndarray
    points_m: np.ndarray
    point_fixed: np.ndarray
    point_cov_prior_m2: np.ndarray
    obs_model: np.ndarray
    obs_photo: np.ndarray
    obs_point: np.ndarray
    derived_film_mm: np.ndarray
    residuals_um: np.ndarray
    sigma_prior_um: np.ndarray
    control_point: np.ndarray
    control_residuals_m: np.ndarray
    control_sigma_m: np.ndarray
    keep: np.ndarray | None = None
    camera_cofactor: np.ndarray | None = None  # (c, c) Q of the camera block (joint_covariance.py)
    point_gain: np.ndarray | None = None  # (c, P_free, 3) Y = N_cp N_pp^-1 of the free points
    qvv_diag: np.ndarray | None = None
    whitened_residuals_um: np.ndarray | None = None
    whitened_qvv: np.ndarray | None = None

    @property
    def quadratic_form(self) -> float:
        """V^T Q_Y^-1 V (+ the weighted control's), in um^2 at unit weight: sigma0_sq_hat_um2 * dof."""
        return self.sigma0_sq_hat_um2 * self.dof

    @property
    def point_cov_m2(self) -> np.ndarray:
        """(P, 3, 3) a-posteriori: sigma0_hat^2 / sigma0^2 times the a-priori covariance (the seed's E_X1)."""
        return self.point_cov_prior_m2 * self.sigma0_sq_hat_um2 / self.sigma0_um**2

    def rotation_deg(self) -> np.ndarray:
        """(H, 3) (omega, phi, kappa) of every rotation, degrees (camera/frames.py)."""
        return np.array([rotation_deg_from(r) for r in self.cam_from_object])

    def test_residuals(self) -> AdjustmentResiduals:
        """The statistics' input (statistical_tests.py): the raw residuals with their weights when Q_Y is diagonal
        (cases 4-7), else the whitened ones; the weighted control whitened in both."""
        if self.whitened_qvv is None:
            raise AdjustmentError(
                f"test_residuals: expected the residual cofactors Q_vv, found none ({self.n_unknowns} unknowns; they "
                f"are computed by default up to {_DIAGNOSTICS_MAX_UNKNOWNS}); fix: adjust_models(..., diagnostics=True)"
            )
        n, k = self.residuals_um.size, self.keep
        if self.weighting.kind != "propagated" or self.weighting.diagonal:
            v = np.concatenate([self.residuals_um.ravel(), self.whitened_residuals_um[n:]])
            p = np.concatenate([(self.sigma0_um / self.sigma_prior_um.ravel()) ** 2, np.ones(v.size - n)])
            q = np.concatenate([self.qvv_diag.ravel(), self.whitened_qvv[n:]])
            return AdjustmentResiduals(v_um=v[k], dof=self.dof, weights=p[k], qvv_diag=q[k])
        return AdjustmentResiduals(v_um=self.whitened_residuals_um[k], dof=self.dof, qvv_diag=self.whitened_qvv[k])


class _Problem:
    """The observations, unknowns and column layout of one approach x weighting (module docstring)."""

    def __init__(self, models, control, approach, weighting, sigma0_um, start, keep):
        k_photos = 1 + max(max(m.photos) for m in models)
        if start is None:
            start = strip_formation(models, k_photos, control.ids, control.coords_m, control.sigma_m)
        self.approach, self.k = approach, k_photos
        self.point_ids = start.point_ids
        covs = [derived_covariance(m, weighting, sigma0_um) for m in models]
        self.q = covs[0].n_nuisance
        side = np.concatenate([np.tile([0, 1], len(m.ids)) for m in models])
        self.obs_model = np.concatenate([np.full(2 * len(m.ids), j) for j, m in enumerate(models)])
        self.obs_photo = np.array([models[j].photos[s] for j, s in zip(self.obs_model, side)], dtype=int)
        self.obs_point = np.concatenate([np.repeat(np.searchsorted(self.point_ids, m.ids), 2) for m in models])
        self.y = np.concatenate([m.derived_film_mm.reshape(-1, 2) for m in models])
        self.cov = np.concatenate([c.own_mm2.reshape(-1, 2, 2) for c in covs])
        empty = np.zeros((0, 2, 0))
        self.u = np.concatenate(
            [empty if c.nuisance_mm is None else c.nuisance_mm.reshape(-1, 2, self.q) for c in covs]
        )
        if self.q == 0:
            self.u = np.zeros((len(self.y), 2, 0))
        c_photo = np.zeros(k_photos)
        for m in models:
            c_photo[list(m.photos)] = m.c_mm
        self.c = c_photo[self.obs_photo]
        if _HALF_PHOTO[approach]:
            self.unit_photo, self.unit_model = start.half_photo, start.half_model
            self.obs_unit = 2 * self.obs_model + side
            rot = start.half_cam_from_object
        else:
            self.unit_photo, self.unit_model = np.arange(k_photos), np.full(k_photos, -1)
            self.obs_unit = self.obs_photo
            rot = np.stack([mean_rotation(start.half_cam_from_object[start.half_photo == k]) for k in range(k_photos)])
        # control: fixed ones are no unknowns; weighted ones get pseudo-observations
        at = np.searchsorted(self.point_ids, control.ids).clip(max=len(self.point_ids) - 1)
        seen = self.point_ids[at] == control.ids
        points = start.points_m.copy()
        self.fixed = np.zeros(len(self.point_ids), bool)
        if control.sigma_m is None:
            self.fixed[at[seen]] = True
            points[at[seen]] = control.coords_m[seen]
            self.ctrl_point, self.ctrl_xyz, self.ctrl_sigma = np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3))
        else:
            self.ctrl_point, self.ctrl_xyz, self.ctrl_sigma = at[seen], control.coords_m[seen], control.sigma_m[seen]
        self._weights(keep)
        self.free = np.cumsum(~self.fixed) - 1
        self.free[self.fixed] = -1
        self.n_free = int((~self.fixed).sum())
        self.ctrl_free = self.free[self.ctrl_point]
        # camera-block columns: stations | rotations | shifts (C) | nuisances
        n_units = len(self.unit_photo)
        self.off_rot, self.off_shift = 3 * k_photos, 3 * k_photos + 3 * n_units
        self.n_shift = 2 * k_photos if approach == "C" else 0
        self.off_nuis = self.off_shift + self.n_shift
        self.n_real_cam = self.off_nuis
        self.nc = self.off_nuis + self.q * len(models)
        cols = [3 * self.obs_photo[:, None] + np.arange(3), self.off_rot + 3 * self.obs_unit[:, None] + np.arange(3)]
        if self.n_shift:
            cols.append(self.off_shift + 2 * self.obs_photo[:, None] + np.arange(2))
        cols.append(self.off_nuis + self.q * self.obs_model[:, None] + np.arange(self.q))
        self.cols = np.concatenate(cols, axis=1)
        # the unknowns: stations (K, 3), rotations (H, 3, 3), shifts (K, 2), nuisances (q * models,), points (P, 3)
        self.state = [start.stations_m.copy(), rot.copy(), np.zeros((k_photos, 2)), np.zeros(self.q * len(models))]
        self.state.append(points)
        self.scale_m = float(np.ptp(points, axis=0).max())

    def _weights(self, keep):
        """The weights of the kept observations: a derived coordinate left out keeps its partner at the partner's
        own variance (the 2 x 2 block's marginal); a weighted control coordinate left out loses its prior."""
        n_coord, n_ctrl = 2 * len(self.y), 3 * len(self.ctrl_point)
        keep = np.ones(n_coord + n_ctrl, bool) if keep is None else np.asarray(keep, dtype=bool)
        keep = np.concatenate([keep, np.ones(n_ctrl, bool)]) if keep.shape == (n_coord,) else keep
        if keep.shape != (n_coord + n_ctrl,):
            raise AdjustmentError(
                f"adjust_models: expected keep a boolean mask of shape ({n_coord},) (the derived coordinates) or "
                f"({n_coord + n_ctrl},) (and the weighted control's), found {keep.shape}; fix: one entry per row"
            )
        self.keep = keep
        self.keep_obs, self.keep_ctrl = keep[:n_coord].reshape(-1, 2), keep[n_coord:].reshape(-1, 3)
        w = np.linalg.inv(self.cov)
        one = self.keep_obs.sum(axis=1) == 1
        w[one] = (self.keep_obs[one] / np.diagonal(self.cov[one], axis1=1, axis2=2))[:, :, None] * np.eye(2)
        w[~self.keep_obs.any(axis=1)] = 0.0
        self.w = w
        self.ctrl_inv_var = self.keep_ctrl / self.ctrl_sigma**2

    def project(self, state):
        """(film (n, 2) of the collinearity [+ shift], camera-frame points (n, 3))."""
        stations, rot, shift, _, points = state
        r = rot[self.obs_unit]
        p = np.einsum("nij,nj->ni", r, points[self.obs_point] - stations[self.obs_photo])
        film = -self.c[:, None] * p[:, [0, 2]] / p[:, 1:2]
        return (film + shift[self.obs_photo] if self.n_shift else film), p

    def linearise(self, state):
        """(r0 (n, 2) = f + U z - y, camera Jacobian (n, 2, m) over self.cols, point Jacobian (n, 2, 3))."""
        film, p = self.project(state)
        r = state[1][self.obs_unit]
        d = film_per_camera(p, self.c)
        jx = d @ r
        blocks = [-jx, -d @ cross_matrix(p)]  # station; rotation: dp/ddelta = delta x p = -[p]x delta
        if self.n_shift:
            blocks.append(np.broadcast_to(np.eye(2), (len(p), 2, 2)))
        blocks.append(self.u)
        z = state[3].reshape(-1, self.q)[self.obs_model] if self.q else np.zeros((len(p), 0))
        r0 = film + np.einsum("nab,nb->na", self.u, z) - self.y
        return r0, np.concatenate(blocks, axis=2), jx

    def normal_equations(self, state, lin):
        r0, jc, jx = lin
        nc, npt = self.nc, self.n_free
        jtw = np.einsum("nai,nab->nib", jc, self.w)
        ncc, bc = np.zeros((nc, nc)), np.zeros(nc)
        np.add.at(ncc, (self.cols[:, :, None], self.cols[:, None, :]), jtw @ jc)
        np.add.at(bc, self.cols, -np.einsum("nib,nb->ni", jtw, r0))
        f = self.free[self.obs_point]
        ok = f >= 0
        jxw = np.einsum("nai,nab->nib", jx[ok], self.w[ok])
        npp, bp, ncp = np.zeros((npt, 3, 3)), np.zeros((npt, 3)), np.zeros((nc, npt, 3))
        np.add.at(npp, f[ok], jxw @ jx[ok])
        np.add.at(bp, f[ok], -np.einsum("nib,nb->ni", jxw, r0[ok]))
        np.add.at(ncp, (self.cols[ok][:, :, None], f[ok][:, None, None], np.arange(3)), jtw[ok] @ jx[ok])
        nuis = np.arange(self.off_nuis, nc)
        ncc[nuis, nuis] += 1.0  # the nuisances' unit prior: z ~ N(0, I)
        bc[nuis] -= state[3]
        if len(self.ctrl_point):
            npp[self.ctrl_free] += self.ctrl_inv_var[:, :, None] * np.eye(3)
            bp[self.ctrl_free] -= self.ctrl_inv_var * (state[4][self.ctrl_point] - self.ctrl_xyz)
        return ncc, bc, npp, bp, ncp

    def quadratic_form(self, state, r0) -> float:
        omega = np.einsum("na,nab,nb->", r0, self.w, r0) + state[3] @ state[3]
        d = state[4][self.ctrl_point] - self.ctrl_xyz
        return float(omega + np.sum(self.ctrl_inv_var * d * d))

    def names(self) -> list[str]:
        out = [f"photo {k} station {a}" for k in range(self.k) for a in "XYZ"]
        for k, j in zip(self.unit_photo, self.unit_model):
            out += [f"photo {k}{'' if j < 0 else f' (model {j})'} rotation {a}" for a in "xyz"]
        out += [f"photo {k} principal point {a}" for k in range(self.n_shift // 2) for a in "xz"]
        n_models = int(self.obs_model.max()) + 1
        return out + [f"model {j} orientation nuisance {i}" for j in range(n_models) for i in range(self.q)]


def adjust_models(
    models: Sequence[StereoModel],
    control: ControlPoints,
    approach: str = "D",
    weighting: Weighting | int = 7,
    *,
    sigma0_um: float,
    iterations: int = 30,
    tol: float = 1e-11,
    diagnostics: bool | None = None,
    start: StartValues | None = None,
    keep: np.ndarray | None = None,
) -> ModelAdjustment:
    """Step 3: the simultaneous adjustment of the models' derived observations for one approach (A, C, D, E, F) and
    weighting (a Weighting or a Table 2 case number), with the a-priori sigma0 (eq. 7A/7B: sigma0^2 = sigma_01^2 +
    sigma_02^2 in the seed). Stops when the largest step is below tol (rad; m per extent of the points; mm for C's
    shifts). diagnostics (default: when there are at most 4000 unknowns): Q_vv and the whitened residuals.
    start: starting values (default: strip_formation's). keep: which rows take part (gross_errors.py's
    rejection): a boolean mask over the derived coordinates (2 per observation, in obs order), optionally followed
    by the weighted control's (3 per point); all by default."""
    if approach not in APPROACHES:
        raise AdjustmentError(
            f"adjust_models: expected approach one of {APPROACHES}, found {approach!r}; fix: pick one"
        )
    weighting = SEED_CASES[weighting] if isinstance(weighting, int) and weighting in SEED_CASES else weighting
    if not isinstance(weighting, Weighting) or not (math.isfinite(sigma0_um) and sigma0_um > 0) or iterations < 1:
        raise AdjustmentError(
            f"adjust_models: expected a Weighting (or Table 2 case 1..7), sigma0_um > 0 and iterations >= 1, found "
            f"{weighting!r}, {sigma0_um!r} and {iterations!r}; fix: e.g. weighting=7, sigma0_um=math.sqrt(66.89)"
        )
    if len(models) == 0:
        raise AdjustmentError("adjust_models: expected at least one model, found none; fix: form_models first")
    pb = _Problem(models, control, approach, weighting, sigma0_um, start, keep)
    photos_seen = np.unique(pb.obs_photo)
    if len(photos_seen) != pb.k:
        raise AdjustmentError(
            f"adjust_models: expected every photo 0..{pb.k - 1} in a model, found "
            f"{sorted(set(range(pb.k)) - set(photos_seen.tolist()))} in none; fix: number the models' photos 0..K-1"
        )
    names = pb.names()
    state = pb.state
    conditions = {"E": rotation_conditions, "F": convergence_conditions}.get(approach)
    for it in range(1, iterations + 1):
        lin = pb.linearise(state)
        ncc, bc, npp, bp, ncp = pb.normal_equations(state, lin)
        if it == 1:
            check_points(npp, pb.point_ids[~pb.fixed])
        s, rhs, npp_inv, _ = reduced(ncc, bc, npp, bp, ncp)
        cons, g = rotation_conditions(pb, state) if approach == "E" else (np.zeros((0, pb.nc)), np.zeros(0))
        dc, _ = solve_reduced(s, rhs, cons, g, names, check=it == 1)
        if approach == "F" and it == 1:  # the identity holds at any linearisation point, the start's too
            convergence_conditions(pb, state)
        dp = np.einsum("pij,pj->pi", npp_inv, bp - np.einsum("cpi,c->pi", ncp, dc))
        stations, rot, shift, z, points = state
        dr = dc[pb.off_rot : pb.off_shift].reshape(-1, 3)
        d_shift = dc[pb.off_shift : pb.off_nuis]
        points = points.copy()
        points[~pb.fixed] += dp
        state = [stations + dc[: pb.off_rot].reshape(-1, 3), Rotation.from_rotvec(dr).as_matrix() @ rot]
        state += [shift + d_shift.reshape(-1, 2) if pb.n_shift else shift, z + dc[pb.off_nuis :], points]
        moves_m = np.concatenate([dc[: pb.off_rot], dp.ravel()])
        step = max(np.abs(dr).max(initial=0), np.abs(moves_m).max() / pb.scale_m, np.abs(d_shift).max(initial=0))
        if step < tol:
            break
    else:
        raise AdjustmentError(
            f"adjust_models: expected Gauss-Newton to converge within {iterations} iterations, found the last step "
            f"{step:.3g}; fix: check the derived observations for gross errors and the control's ids"
        )
    lin = pb.linearise(state)
    ncc, bc, npp, bp, ncp = pb.normal_equations(state, lin)
    s, rhs, npp_inv, y = reduced(ncc, bc, npp, bp, ncp)
    cons, g = rotation_conditions(pb, state) if approach == "E" else (np.zeros((0, pb.nc)), np.zeros(0))
    _, q_cc = solve_reduced(s, rhs, cons, g, names, check=False)  # checked at the start; the solution is near it
    n_cond, n_indep, cond_max = 0, 0, 0.0
    if conditions is not None:
        n_cond, n_indep, cond_max = conditions(pb, state, summary=True)
    n_obs = int(pb.keep.sum())
    n_unknowns = pb.n_real_cam + 3 * pb.n_free
    dof = n_obs - n_unknowns + n_indep
    if dof < 1:
        raise AdjustmentError(
            f"adjust_models: expected a redundancy (observations - unknowns + conditions) >= 1, found {dof} "
            f"({n_obs} - {n_unknowns} + {n_indep}); fix: more points per model or more control"
        )
    omega = pb.quadratic_form(state, lin[0])
    q_pp = npp_inv + np.einsum("cpi,cd,dpj->pij", y, q_cc, y)
    point_cov = np.zeros((len(pb.point_ids), 3, 3))
    point_cov[~pb.fixed] = q_pp
    film, _ = pb.project(state)
    v_mm = film - pb.y
    extra = {}
    if diagnostics or (diagnostics is None and n_unknowns <= _DIAGNOSTICS_MAX_UNKNOWNS):
        extra = residual_cofactors(pb, state, lin, q_cc, y, npp_inv, v_mm, sigma0_um)
    return ModelAdjustment(
        approach=approach,
        weighting=weighting,
        sigma0_um=float(sigma0_um),
        sigma0_sq_hat_um2=float(sigma0_um**2 * omega / dof),
        dof=int(dof),
        n_observations=int(n_obs),
        n_unknowns=int(n_unknowns),
        n_conditions=int(n_cond),
        n_independent_conditions=int(n_indep),
        condition_max_rad=float(cond_max),
        iterations=it,
        stations_m=state[0],
        rotation_photo=pb.unit_photo,
        rotation_model=pb.unit_model,
        cam_from_object=state[1],
        principal_point_shift_mm=state[2],
        point_ids=pb.point_ids,
        points_m=state[4],
        point_fixed=pb.fixed,
        point_cov_prior_m2=point_cov,
        obs_model=pb.obs_model,
        obs_photo=pb.obs_photo,
        obs_point=pb.obs_point,
        derived_film_mm=pb.y,
        residuals_um=1e3 * v_mm,
        sigma_prior_um=1e3 * np.sqrt(np.diagonal(pb.cov, axis1=1, axis2=2) + np.sum(pb.u**2, axis=2)),
        control_point=pb.ctrl_point,
        control_residuals_m=state[4][pb.ctrl_point] - pb.ctrl_xyz,
        control_sigma_m=pb.ctrl_sigma,
        keep=pb.keep,
        camera_cofactor=q_cc,
        point_gain=y,
        **extra,
    )


def adjust_all(
    models: Sequence[StereoModel],
    control: ControlPoints,
    approaches: Sequence[str] = APPROACHES,
    weightings: Sequence[Weighting | int] = tuple(SEED_CASES),
    *,
    sigma0_um: float,
    **options,
) -> dict[tuple[str, str], ModelAdjustment]:
    """Every approach x weighting case (the seed's Tables 4C and 5), keyed by (approach, weighting name)."""
    out = {}
    for w in weightings:
        weighting = SEED_CASES[w] if isinstance(w, int) and w in SEED_CASES else w
        for a in approaches:
            out[(a, getattr(weighting, "name", str(w)))] = adjust_models(
                models, control, a, weighting, sigma0_um=sigma0_um, **options
            )
    return out
