"""The conditions of the seed's approaches E and F (Table 4A) on top of approach D's half-photo rotations. Pure numpy.

E, between parameters: both halves of a photo have one rotation, R_h = R_h0 for every further half h of the photo
whose first half is h0. Linearised with the increments of independent_models.py (R <- exp([delta]x) R):
rotvec(R_h R_h0^T) + delta_h - delta_h0 = 0, three independent rows per further half. They turn D's unknowns into
A's: E is A.

F, between observations: for a pass point seen on both halves of a photo (the triple overlap of two adjacent
models), the two rays from the photo's perspective centre -- r = R_h^T (x, -c, z) with (x, z) the adjusted
observation of each half -- meet at zero space angle (Fig. 1): g = r_0 x r_1 / (|r_0| |r_1|) = 0, two independent
components per pair. With the adjusted observations f(X, C, R_h) of D's collinearity equations each ray is
(-c / p_y) (X - C) whatever R_h is, so g vanishes identically in the unknowns and so does its linearisation: the
conditions add no independent equation (rank 0) and F is D -- the seed's argument, computed here (the rank is
taken from the linearised rows against the size of their separate terms).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..camera.frames import cross_matrix
from ..errors import AdjustmentError

# A linearised condition row smaller than this fraction of its separate terms is zero to rounding.
_RANK_RTOL = 1e-9
_E_MAP = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])  # film (x, z) -> camera-frame ray (x, ., z)


def rotation_conditions(pb, state, summary: bool = False):
    """E: (rows (q, nc), values (q,)) with rows @ d_camera + values = 0, or with summary (count, independent
    count, largest |rotvec| rad at state)."""
    rows, values = [], []
    for k in range(pb.k):
        units = np.flatnonzero(pb.unit_photo == k)
        for u in units[1:]:
            g = Rotation.from_matrix(state[1][u] @ state[1][units[0]].T).as_rotvec()
            for i in range(3):
                row = np.zeros(pb.nc)
                row[pb.off_rot + 3 * u + i], row[pb.off_rot + 3 * units[0] + i] = 1.0, -1.0
                rows.append(row)
                values.append(g[i])
    rows = np.array(rows).reshape(-1, pb.nc)
    values = np.array(values)
    if summary:
        return len(values), len(values), float(np.abs(values).max(initial=0.0))
    return rows, values


def dense_rows(pb, lin, obs: np.ndarray) -> np.ndarray:
    """(len(obs), 2, u) the observation equations' rows over the real unknowns [camera block without nuisances |
    free points], for small sets of observations."""
    _, jc, jx = lin
    u = pb.n_real_cam + 3 * pb.n_free
    out = np.zeros((len(obs), 2, u))
    real = pb.cols[obs] < pb.n_real_cam
    for i, o in enumerate(obs):
        out[i][:, pb.cols[o][real[i]]] = jc[o][:, real[i]]
        if pb.free[pb.obs_point[o]] >= 0:
            out[i][:, pb.n_real_cam + 3 * pb.free[pb.obs_point[o]] + np.arange(3)] = jx[o]
    return out


def ray_pairs(pb) -> np.ndarray:
    """(Q, 2) observation pairs: one point on two halves (two models) of one photo."""
    pairs = []
    key = pb.obs_photo * (len(pb.point_ids) + 1) + pb.obs_point
    order = np.argsort(key, kind="stable")
    bounds = np.flatnonzero(np.diff(key[order])) + 1
    for group in np.split(order, bounds):
        pairs += [(group[0], o) for o in group[1:] if pb.obs_unit[o] != pb.obs_unit[group[0]]]
    return np.array(pairs, dtype=int).reshape(-1, 2)


def convergence_conditions(pb, state, summary: bool = True):
    """F: (number of conditions, independent ones, largest space angle in rad) at state."""
    pairs = ray_pairs(pb)
    if len(pairs) == 0:
        return 0, 0, 0.0
    lin = pb.linearise(state)
    film, _ = pb.project(state)
    obs = pairs.ravel()
    rows = dense_rows(pb, lin, obs).reshape(len(pairs), 2, 2, -1)
    q = np.column_stack([film[obs, 0], -pb.c[obs], film[obs, 1]]).reshape(-1, 2, 3)
    rot = state[1][pb.obs_unit[obs]].reshape(-1, 2, 3, 3)
    r = np.einsum("psji,psj->psi", rot, q)  # R^T q
    d_r = np.einsum("psji,jk,pskn->psin", rot, _E_MAP, rows)  # R^T E J dx
    turn = np.einsum("psji,psjk->psik", rot, cross_matrix(q))  # d(R^T q)/d delta = R^T [q]x
    units = pb.obs_unit[obs].reshape(-1, 2)
    for s in range(2):
        for i in range(3):
            d_r[np.arange(len(pairs)), s, :, pb.off_rot + 3 * units[:, s] + i] += turn[:, s, :, i]
    norm = np.linalg.norm(r[:, 0], axis=1) * np.linalg.norm(r[:, 1], axis=1)
    term0 = -np.einsum("pij,pjn->pin", cross_matrix(r[:, 1]), d_r[:, 0]) / norm[:, None, None]
    term1 = np.einsum("pij,pjn->pin", cross_matrix(r[:, 0]), d_r[:, 1]) / norm[:, None, None]
    total = (term0 + term1).reshape(-1, term0.shape[-1])
    size = max(np.abs(term0).max(), np.abs(term1).max())
    rank = 0
    if np.abs(total).max() > _RANK_RTOL * size:
        sv = np.linalg.svd(total, compute_uv=False)
        rank = int(np.sum(sv > _RANK_RTOL * size))
    if rank:
        raise AdjustmentError(
            f"convergence_conditions: expected F's space-angle conditions implied by D's collinearity equations "
            f"(rank 0), found rank {rank} of {2 * len(pairs)}; fix: this is a defect of the linearisation, report it"
        )
    angle = np.linalg.norm(np.cross(r[:, 0], r[:, 1]), axis=1) / norm
    return 2 * len(pairs), rank, float(angle.max())
