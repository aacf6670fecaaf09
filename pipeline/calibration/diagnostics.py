"""Evidence for a systematic effect when the check points disagree with their prediction. The prediction assumes
independent image errors, a rigid field of the given shape and a camera the model describes; each test here looks
at one of those:

- neighbour correlation: the correlation of the residuals of image points whose field points are neighbours, in
  the same photo. Independent errors give 0 (SE ~ 1 / sqrt(pairs)); a large value is a smooth error pattern the
  model lacks (unmodelled distortion, a warped field), and it makes the covariance too optimistic;
- scale: the check points' errors regressed on their position from the field's centre, per axis: a field printed
  or shown at another scale than stated;
- bowl: for a planar field, the out-of-plane errors fitted with a + b rho^2: a field that is not flat.
Pure numpy/scipy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .calibrate import Calibration
from .field import TestField


@dataclass(frozen=True)
class Diagnostics:
    """neighbour_rho: (2,) residual correlation of neighbouring points in u and v, neighbour_pairs its count;
    mean_m, mean_t: (3,) check-point mean error and its t; scale, scale_t: (3,) relative scale error per axis and
    its t; bowl_share: the share of the out-of-plane spread a bowl explains (None for a 3D field), out_of_plane_rms_m
    and out_of_plane_sigma_m its size and prediction."""

    neighbour_rho: np.ndarray
    neighbour_pairs: int
    mean_m: np.ndarray | None
    mean_t: np.ndarray | None
    scale: np.ndarray | None
    scale_t: np.ndarray | None
    bowl_share: float | None
    out_of_plane_rms_m: float | None
    out_of_plane_sigma_m: float | None


def neighbour_correlation(cal: Calibration) -> tuple[np.ndarray, int]:
    """((2,) correlation in u and v, pairs) of the residuals of neighbouring field points seen in one photo."""
    net, res = cal.network, cal.result.residuals_px
    tree = cKDTree(net.points_m)
    dist, _ = tree.query(net.points_m, k=2)
    spacing = float(np.median(dist[:, 1]))
    pairs = np.array(sorted(tree.query_pairs(spacing * 1.01)), dtype=int).reshape(-1, 2)
    a, b = [], []
    for p in range(net.n_photos):
        idx = np.flatnonzero(net.photo == p)
        where = np.full(len(net.points_m), -1)
        where[net.point[idx]] = idx
        both = (where[pairs[:, 0]] >= 0) & (where[pairs[:, 1]] >= 0)
        a.append(res[where[pairs[both, 0]]]), b.append(res[where[pairs[both, 1]]])
    a, b = np.concatenate(a), np.concatenate(b)
    if len(a) < 3:
        return np.full(2, np.nan), len(a)
    return np.array([np.corrcoef(a[:, k], b[:, k])[0, 1] for k in range(2)]), len(a)


def diagnostics(cal: Calibration, field: TestField) -> Diagnostics:
    rho, n_pairs = neighbour_correlation(cal)
    ck = cal.check
    if ck is None:
        return Diagnostics(rho, n_pairs, None, None, None, None, None, None, None)
    e, sig = ck.error_m, ck.sigma_m
    n = len(e)
    mean = e.mean(axis=0)
    mean_t = mean / (np.sqrt(np.mean(sig**2, axis=0)) / np.sqrt(n))
    centred = (field.world_m[ck.point] - field.world_m.mean(axis=0)) @ field.object_from_world.T
    ss = np.sum(centred**2, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(ss > 0, np.sum(e * centred, axis=0) / ss, np.nan)
        scale_t = scale / np.sqrt(np.mean(sig**2, axis=0) / ss)
    share = rms = pred = None
    if field.planar and n >= 4:
        world = field.world_m
        _, _, vt = np.linalg.svd(world - world.mean(axis=0))
        normal = field.object_from_world @ vt[2]
        rho2 = np.sum(((world[ck.point] - world.mean(axis=0)) @ vt[:2].T) ** 2, axis=1)
        out = e @ normal
        design = np.column_stack([np.ones(n), rho2])
        coef, *_ = np.linalg.lstsq(design, out, rcond=None)
        spread = float(np.sum((out - out.mean()) ** 2))
        share = float(np.sum((design @ coef - out.mean()) ** 2) / spread) if spread > 0 else 0.0
        rms = float(np.sqrt(np.mean(out**2)))
        pred = float(np.sqrt(np.mean((sig @ np.abs(normal)) ** 2)))
    return Diagnostics(rho, n_pairs, mean, mean_t, scale, scale_t, share, rms, pred)
