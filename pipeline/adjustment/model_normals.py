"""The normal equations of the independent-model adjustment with the point blocks eliminated: the reduced system
of the camera block S = N_cc - N_cp N_pp^-1 N_pc, its solve bordered by linear conditions, and the checks that
every unknown is determined. Pure numpy.
"""

from __future__ import annotations

import numpy as np

from ..errors import AdjustmentError

# Correlation condition number of the reduced normal equations beyond which some combination of unknowns is not
# determined (a datum defect, too little overlap, or C's shifts on a flat point field).
_MAX_CONDITION = 1e12


def reduced(ncc, bc, npp, bp, ncp):
    """(S, its right-hand side, N_pp^-1 (P, 3, 3), Y = N_cp N_pp^-1 (nc, P, 3)) from the blocks of the normal
    equations: N_cc (nc, nc), b_c (nc,), N_pp (P, 3, 3), b_p (P, 3), N_cp (nc, P, 3)."""
    try:
        npp_inv = np.linalg.inv(npp)
    except np.linalg.LinAlgError:
        bad = np.flatnonzero(~(np.abs(np.linalg.det(npp)) > 0))
        raise AdjustmentError(
            f"adjust_models: expected every point determined by its rays, found {len(bad)} point block(s) singular "
            f"during the iterations (points at {bad[:10].tolist()} among the free points): the adjustment diverged "
            "or lost a point's rays; fix: more control or overlap, better start values, or another approach"
        ) from None
    y = np.einsum("cpi,pij->cpj", ncp, npp_inv)
    return ncc - np.einsum("cpj,dpj->cd", y, ncp), bc - np.einsum("cpj,pj->c", y, bp), npp_inv, y


def check_points(npp: np.ndarray, ids: np.ndarray) -> None:
    """Every point block N_pp (P, 3, 3) regular: each point (ids (P,)) on two rays or more."""
    ev = np.linalg.eigvalsh(npp)
    bad = np.flatnonzero(~(ev[:, 0] > ev[:, 2] * 1e-12))
    if len(bad):
        raise AdjustmentError(
            f"adjust_models: expected every pass point on two rays or more, found points {ids[bad][:10].tolist()} "
            "undetermined by the observations kept; fix: keep at least two rays (one model) per point"
        )


def solve_reduced(s, rhs, cons, g, names, check: bool):
    """Jacobi-scaled solve of the reduced system, bordered by the conditions cons (q, nc) dx = -g; returns (dx,
    covariance of the camera block (nc, nc))."""
    diag = np.diag(s)
    if not np.all(diag > 0):
        raise AdjustmentError(
            f"adjust_models: expected every unknown observed, found {names[int(np.argmin(diag))]} without any "
            "observation; fix: check the models and photos listed"
        )
    d = 1.0 / np.sqrt(diag)
    ss = s * np.outer(d, d)
    if check:
        w, v = np.linalg.eigh(ss)
        if not w[0] > w[-1] / _MAX_CONDITION:
            raise AdjustmentError(
                f"adjust_models: expected the unknowns determined by the derived observations and the control, found "
                f"the reduced normal equations singular (correlation condition number {w[-1] / max(w[0], 1e-300):.3g}"
                f", weakest: {names[int(np.argmax(np.abs(v[:, 0])))]}); fix: add control (>= 3 points not on a line, "
                "or weighted control that fixes the datum), more overlap between the models, or, for C, points "
                "spread in depth"
            )
    n = len(s)
    cc = cons * d
    kkt = np.block([[ss, cc.T], [cc, np.zeros((len(cc), len(cc)))]])
    inv = np.linalg.inv(kkt)
    dx = d * (inv[:n] @ np.concatenate([d * rhs, -g]))
    return dx, inv[:n, :n] * np.outer(d, d)
