"""Which of a disc's two plate normals is the plate's: a consensus over the image's discs.

An ellipse fixes its plate's normal only up to a mirror image about the line of sight (conics.circle_normals),
and the two choices put the target's centre apart by about twice its perspective eccentricity. The marker beside
the disc cannot settle it on these renders: its corners are off by ~0.2 px (4 samples per pixel on the marker's
edges, corners.py), more than the 0.1-0.5 px the mirror pose moves them at 15°, and "the normal nearer the optical
axis" (the rule for a plate set up to face the camera) takes the mirror for about half the discs of a convergent
photograph (measured: 30° incidence, 81 discs, RMS error 0.077 px against a bound of 0.0004 px).

What does settle it: plates that are parallel (every plane of a test field, a calibration board) share one normal
in the camera frame, while the mirror normals, 2 x incidence away from it, turn with each target's line of sight
and so scatter across the image. The normal most discs agree on (within CLUSTER_DEG) is the plane's; each of those
discs takes its candidate nearer to it, and the rest form clusters of their own or fall back on the marker."""

from __future__ import annotations

import numpy as np

# how far (degrees) a disc's normal may lie from its cluster's: real plates are set by hand to a few degrees; a
# mirror normal lies 2 x incidence away, so discs within CLUSTER_DEG / 2 of face-on may take either candidate
# (they are the ones whose candidates are both within the cluster: the nearer is taken)
CLUSTER_DEG = 5.0
# fewest discs that make a cluster (two mirror normals of neighbouring discs can agree by chance)
MIN_CLUSTER = 3


def oriented(normals: np.ndarray, ray: np.ndarray) -> np.ndarray:
    """(2, 3) unit normals turned to point away from the camera along `ray` (3,), the line of sight to the disc
    (circle_normals gives each with an arbitrary sign)."""
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    return n * np.where(n @ ray < 0, -1.0, 1.0)[:, None]


def consensus_choice(candidates: list[np.ndarray]) -> list[int | None]:
    """For each disc's (2, 3) oriented candidate normals, the index (0 or 1) of the one in a cluster of at least
    MIN_CLUSTER discs whose normals agree within CLUSTER_DEG, or None for a disc in no cluster. Clusters are taken
    greedily, largest first; a cluster's normal is the mean of its members' chosen candidates."""
    cos_tol = np.cos(np.radians(CLUSTER_DEG))
    choice: list[int | None] = [None] * len(candidates)
    left = np.arange(len(candidates))
    stack = np.asarray(candidates, dtype=float).reshape(-1, 2, 3)
    while len(left) >= MIN_CLUSTER:
        cands = stack[left]  # (L, 2, 3)
        pool = cands.reshape(-1, 3)  # (2 L, 3)
        support = (np.einsum("lkj,pj->plk", cands, pool).max(axis=2) >= cos_tol).sum(axis=1)  # (2 L,)
        best = pool[int(np.argmax(support))]
        # the cluster's normal from its members' nearer candidates, then the members again around it
        for _ in range(2):
            near = (cands @ best).max(axis=1) >= cos_tol
            chosen = cands[near, np.argmax(cands[near] @ best, axis=1)]
            best = chosen.sum(axis=0) / np.linalg.norm(chosen.sum(axis=0))
        near = (cands @ best).max(axis=1) >= cos_tol
        if near.sum() < MIN_CLUSTER:
            break
        for i, k in zip(left[near], np.argmax(cands[near] @ best, axis=1)):
            choice[int(i)] = int(k)
        left = left[~near]
    return choice
