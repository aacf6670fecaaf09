"""Control points of an orientation from the photos: which of the targets measured on both photos are control
(known object coordinates), and the seeded survey noise on their coordinates. Pure numpy.

Patterns are chosen among the measured targets, as a surveyor places control inside the photos' overlap:
- corners4: for each plan diagonal (object X, Z, normalised to the measured extent) the target farthest along it;
  of targets at the same plan position (several planes) the one with the lowest id, the rear-most plane.
- spread8: those four and, for each edge, the target farthest out on it nearest its middle; of several at the
  same plan position the highest id, the front-most plane, so that the eight span the depth as well.
- every_nth: every n-th measured target in id order, starting with the first.
"""

from __future__ import annotations

import numpy as np

from ..config_orientation import MIN_CONTROL_POINTS, ControlConfig, plan_collinear
from ..errors import AdjustmentError

_CORNERS = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
_EDGES = np.array([[0.0, -1.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
_TIE = 1e-9  # normalised plan units: positions closer than this count as the same


def _normalised_plan(points_m: np.ndarray) -> np.ndarray:
    xz = points_m[:, [0, 2]]
    lo, hi = xz.min(axis=0), xz.max(axis=0)
    half = np.where(hi > lo, (hi - lo) / 2, 1.0)
    return (xz - (hi + lo) / 2) / half


def _pick(ids: np.ndarray, plan: np.ndarray, direction: np.ndarray, edge: bool, taken: set[int]) -> int | None:
    """The target farthest along `direction` not yet taken; on an edge the one nearest its middle among those."""
    free = np.array([int(t) not in taken for t in ids])
    if not free.any():
        return None
    along = plan @ direction
    best = along[free].max()
    cand = free & (along >= best - _TIE)
    if edge:
        across = np.abs(plan @ np.array([-direction[1], direction[0]]))
        cand &= across <= across[cand].min() + _TIE
        return int(ids[cand].max())
    return int(ids[cand].min())


def control_ids(control: ControlConfig, ids: np.ndarray, points_m: np.ndarray) -> np.ndarray:
    """(n,) sorted control target ids for `control` among the measured targets ids (N,) at their object
    coordinates points_m (N, 3). Explicit ids are returned as given (sorted): whether the photos measured them
    is checked by check_control_measured."""
    ids = np.asarray(ids, dtype=int)
    if control.ids is not None:
        return np.array(sorted(control.ids), dtype=int)
    order = np.argsort(ids)
    ids, points_m = ids[order], np.asarray(points_m, dtype=float)[order]
    if control.pattern == "every_nth":
        return ids[:: control.every_nth].copy()
    plan = _normalised_plan(points_m) if len(ids) else np.zeros((0, 2))
    taken: set[int] = set()
    directions = [(d, False) for d in _CORNERS]
    if control.pattern == "spread8":
        directions += [(d, True) for d in _EDGES]
    for d, edge in directions:
        t = _pick(ids, plan, d, edge, taken)
        if t is not None:
            taken.add(t)
    return np.array(sorted(taken), dtype=int)


def check_control_measured(chosen: np.ndarray, ids: np.ndarray, points_m: np.ndarray, what: str) -> np.ndarray:
    """(N,) bool mask of the control among the measured ids (N,) (points_m (N, 3) their object coordinates), after
    checking that every chosen id was measured on both photos, that there are at least MIN_CONTROL_POINTS not on
    one line in plan, and that at least one measured target is left as a check point."""
    ids = np.asarray(ids, dtype=int)
    missing = sorted(set(chosen.tolist()) - set(ids.tolist()))
    if missing:
        raise AdjustmentError(
            f"{what}: expected every control target measured on both photos, found {missing} not (of {len(chosen)} "
            f"control; {len(ids)} targets measured on both); fix: choose control among the measured targets "
            "(detections.csv of both stations) or use a pattern"
        )
    mask = np.isin(ids, chosen)
    if mask.sum() < MIN_CONTROL_POINTS:
        raise AdjustmentError(
            f"{what}: expected at least {MIN_CONTROL_POINTS} control points (the 7-parameter similarity needs 3 not "
            f"on a line, Hallert's height adjustment 4 for its mu), found {int(mask.sum())} of the {len(ids)} "
            "targets measured on both photos; fix: a smaller every_nth, another pattern, or more overlap"
        )
    if plan_collinear(np.asarray(points_m)[mask][:, [0, 2]]):
        raise AdjustmentError(
            f"{what}: expected control points not all on one line in plan (object X, Z), found {ids[mask].tolist()} "
            "collinear; fix: choose control off the line (another pattern or ids)"
        )
    if mask.all():
        raise AdjustmentError(
            f"{what}: expected at least one check point (a measured target that is not control), found all "
            f"{len(ids)} measured targets control; fix: fewer control points"
        )
    return mask


def control_noise_m(n_targets: int, sigma_m: float, seed: int) -> np.ndarray:
    """(n_targets, 3) N(0, sigma_m) survey noise for every target of the test object, by id: a target's noise
    depends only on the seed and its id, not on which others are control or were measured."""
    return sigma_m * np.random.default_rng(seed).standard_normal((n_targets, 3))
