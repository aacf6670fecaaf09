"""What the residual tests need from the adjustment of independent models, for small problems: the cofactor matrix
of the residuals Q_vv = Q_Y - A Q_xx A^T per model (eq. 3, A = [A1 A2]), and the residuals whitened by each model's
Sigma_Y (R^T R = Q_Y^-1, R = L^-1 for Sigma_Y = L L^T) so that any weighting case -- correlated ones included -- hands
the tests (statistical_tests.py, gross_errors.py) uncorrelated unit-weight observations. Pure numpy/scipy.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_triangular

from .model_conditions import dense_rows


def unknowns_covariance(pb, q_cc: np.ndarray, y: np.ndarray, npp_inv: np.ndarray) -> np.ndarray:
    """(u, u) covariance of the real unknowns [camera block without nuisances | free points] from the reduced
    system: Q_cp = -Q_cc Y, Q_pp = blockdiag(N_pp^-1) + Y^T Q_cc Y (Y = N_cp N_pp^-1)."""
    rc = pb.n_real_cam
    yf = y.reshape(len(y), -1)
    q_cp = -q_cc[:rc] @ yf
    q_pp = yf.T @ q_cc @ yf
    idx = np.arange(pb.n_free)
    q_pp = q_pp.reshape(pb.n_free, 3, pb.n_free, 3)
    q_pp[idx, :, idx, :] += npp_inv
    q_pp = q_pp.reshape(3 * pb.n_free, 3 * pb.n_free)
    return np.block([[q_cc[:rc, :rc], q_cp], [q_cp.T, q_pp]])


def residual_cofactors(pb, state, lin, q_cc, y, npp_inv, v_mm, sigma0_um) -> dict:
    """qvv_diag (n, 2) (diag Q_vv / sigma0^2), whitened_residuals_um (m,) and whitened_qvv (m,): the derived
    observations model by model, then the weighted control coordinates; NaN for the rows left out."""
    q_xx = unknowns_covariance(pb, q_cc, y, npp_inv)
    s0_mm = sigma0_um * 1e-3
    qvv = np.full(v_mm.shape, np.nan)
    white_v = np.full(v_mm.size, np.nan)
    white_q = np.full(v_mm.size, np.nan)
    for j in range(int(pb.obs_model.max()) + 1):
        obs = np.flatnonzero(pb.obs_model == j)
        kept = pb.keep_obs[obs].ravel()
        rows = dense_rows(pb, lin, obs).reshape(2 * len(obs), -1)[kept]
        sigma = np.zeros((2 * len(obs), 2 * len(obs)))
        for i in range(len(obs)):
            sigma[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = pb.cov[obs[i]]
        u = pb.u[obs].reshape(2 * len(obs), -1)
        sigma = (sigma + u @ u.T)[np.ix_(kept, kept)]  # a left-out coordinate: its row and column go
        at = (2 * obs[:, None] + np.arange(2)).ravel()[kept]
        qvv.reshape(-1)[at] = (np.diag(sigma) - np.sum((rows @ q_xx) * rows, axis=1)) / s0_mm**2
        chol = np.linalg.cholesky(sigma)
        white_v[at] = sigma0_um * solve_triangular(chol, v_mm.reshape(-1)[at], lower=True)
        a = solve_triangular(chol, rows, lower=True)  # L^-1 Sigma L^-T = I, so q' = 1 - diag(L^-1 A Q A^T L^-T)
        white_q[at] = 1.0 - np.sum((a @ q_xx) * a, axis=1)
    ctrl_v = (state[4][pb.ctrl_point] - pb.ctrl_xyz) / pb.ctrl_sigma
    cols = pb.n_real_cam + 3 * pb.ctrl_free[:, None] + np.arange(3)
    ctrl_q = np.where(pb.keep_ctrl, 1.0 - q_xx[cols, cols] / pb.ctrl_sigma**2, np.nan)
    return {
        "qvv_diag": qvv,
        "whitened_residuals_um": np.concatenate([white_v, sigma0_um * ctrl_v.ravel()]),
        "whitened_qvv": np.concatenate([white_q, ctrl_q.ravel()]),
    }
