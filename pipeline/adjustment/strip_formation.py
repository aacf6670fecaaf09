"""Starting values for the simultaneous adjustment of independent models (the seed's X1^o, X2^o): strip formation by
spatial transformation, then the whole strip onto the control. Pure numpy, no I/O.

Each model is joined to one already placed through the photo they share: the rotation and the projection centre of
that photo in both models give strip_from_model's rotation and translation, the points the two models share give
its scale (the median ratio of their distances from that centre). The models are placed in breadth-first order
from model 0, so a ring closes on the last model without being forced to. The strip then goes onto the control by
the 7-parameter similarity (similarity.py). The result carries each half-photo's pose separately, the seed's
"space resection ... considering only half of it" (Table 4B): the whole-photo approaches take their mean.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import AdjustmentError
from .derived_observations import StereoModel
from .similarity import fit_similarity


@dataclass(frozen=True)
class StartValues:
    """half_photo: (H,) and half_model: (H,) the photo and model of each half; half_cam_from_object: (H, 3, 3);
    stations_m: (K, 3) the mean of each photo's halves' centres; point_ids: (P,); points_m: (P, 3)."""

    half_photo: np.ndarray
    half_model: np.ndarray
    half_cam_from_object: np.ndarray
    stations_m: np.ndarray
    point_ids: np.ndarray
    points_m: np.ndarray


def mean_rotation(rotations: np.ndarray) -> np.ndarray:
    """(3, 3) the proper rotation nearest the mean of (n, 3, 3) rotations (chordal L2 mean)."""
    u, _, vt = np.linalg.svd(np.sum(rotations, axis=0))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    return u @ d @ vt


def _join(placed: tuple, model: StereoModel, side: int, shared_points: tuple) -> tuple:
    """(s, Q, t) of strip = s Q model + t for `model`, whose photo on `side` is placed with (cam_from_strip,
    centre_strip) = placed, and whose points shared_points[1] (M, 3) are shared_points[0] (M, 3) in the strip."""
    r_strip, c_strip = placed
    r_model, c_model = model.cam_from_model[side], model.centres_m[side]
    q = r_strip.T @ r_model
    p_strip, p_model = shared_points
    ratio = np.linalg.norm(p_strip - c_strip, axis=1) / np.linalg.norm(p_model - c_model, axis=1)
    s = float(np.median(ratio))
    return s, q, c_strip - s * q @ c_model


def strip_formation(
    models: Sequence[StereoModel], n_photos: int, control_ids, control_m, control_sigma_m
) -> StartValues:
    """Starting values in the object frame for every photo half, station and point (module docstring)."""
    placed: dict[int, tuple[float, np.ndarray, np.ndarray]] = {0: (1.0, np.eye(3), np.zeros(3))}
    queue = deque([0])
    while queue:
        j = queue.popleft()
        s, q, t = placed[j]
        for j2, other in enumerate(models):
            if j2 in placed:
                continue
            shared = [(sa, sb) for sa in range(2) for sb in range(2) if models[j].photos[sa] == other.photos[sb]]
            if not shared:
                continue
            sa, sb = shared[0]
            ids, ia, ib = np.intersect1d(models[j].ids, other.ids, return_indices=True)
            if len(ids) == 0:
                raise AdjustmentError(
                    f"strip_formation: expected models {j} and {j2}, which share photo {other.photos[sb]}, to share "
                    "points as well (the scale passes from model to model through them), found none; fix: give the "
                    "photos more than 50 % overlap, so that points lie in the triple overlap"
                )
            pose = (models[j].cam_from_model[sa] @ q.T, s * q @ models[j].centres_m[sa] + t)
            strip_pts = s * models[j].model_points_m[ia] @ q.T + t
            placed[j2] = _join(pose, other, sb, (strip_pts, other.model_points_m[ib]))
            queue.append(j2)
    if len(placed) != len(models):
        missing = sorted(set(range(len(models))) - set(placed))
        raise AdjustmentError(
            f"strip_formation: expected every model joined to model 0 through shared photos, found models {missing} "
            "unconnected; fix: list models that form one strip, ring or block (each sharing a photo with another)"
        )
    point_ids = np.unique(np.concatenate([m.ids for m in models]))
    total = np.zeros((len(point_ids), 3))
    count = np.zeros(len(point_ids))
    half_photo, half_model, half_rot, half_centre = [], [], [], []
    for j, m in enumerate(models):
        s, q, t = placed[j]
        idx = np.searchsorted(point_ids, m.ids)
        np.add.at(total, idx, s * m.model_points_m @ q.T + t)
        np.add.at(count, idx, 1.0)
        for side in range(2):
            half_photo.append(m.photos[side])
            half_model.append(j)
            half_rot.append(m.cam_from_model[side] @ q.T)
            half_centre.append(s * q @ m.centres_m[side] + t)
    strip_pts = total / count[:, None]
    known = np.isin(control_ids, point_ids)
    if known.sum() < 3:
        raise AdjustmentError(
            f"strip_formation: expected at least 3 control points among the models' points (the similarity that "
            f"puts the strip into the object frame has 7 parameters), found {int(known.sum())}; fix: add control "
            "points measured on two photos of one model"
        )
    sigma = 1.0 if control_sigma_m is None else np.broadcast_to(control_sigma_m, (len(control_ids), 3))[known]
    sim = fit_similarity(control_m[known], strip_pts[np.searchsorted(point_ids, control_ids[known])], sigma_m=sigma)
    rot_obj = sim.target_from_source
    half_photo = np.array(half_photo)
    centres = sim.apply(np.array(half_centre))
    stations = np.zeros((n_photos, 3))
    for k in range(n_photos):
        stations[k] = centres[half_photo == k].mean(axis=0)
    return StartValues(
        half_photo=half_photo,
        half_model=np.array(half_model),
        half_cam_from_object=np.array(half_rot) @ rot_obj.T,
        stations_m=stations,
        point_ids=point_ids,
        points_m=sim.apply(strip_pts),
    )
