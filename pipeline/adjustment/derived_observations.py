"""Independent models, steps 1-2 of seed 002: each stereo model relatively oriented on its own, and its model
coordinates turned back into image coordinates of both its photos -- the derived observations (eq. 1, 1A, 1B).
Pure numpy + the relative orientation of relative.py, no I/O.

A model's frame is relative.py's: its left photo a's camera frame, the base of length 1 model unit towards photo b.
In that frame the seed's perspective centres (U_o, V_o, W_o) are 0 (photo a) and `base_m` (photo b), its matrices
A_R are I and `cam2_from_model`, and eq. 1A / 1B read, for model point M and projection centre U_o,

    p = A_R (M - U_o),        Y = (x, z) = (-c p_x / p_y, -c p_z / p_y)        (this package's collinearity, f = c)

The seed measured M in a stereoplotter; here M is the intersection of the photos' rays with the estimated
orientation (`RelativeOrientation.model_points_m`). For the covariance of eq. 8A-9C each model keeps B_k = dY_k/dM
(eq. 8A, 8B; (2, 3) per point and photo) and H_k = dY_k/dX_R at fixed M ((2, 5); zero for photo a, the datum).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..camera.model import CameraModel
from ..errors import AdjustmentError
from .relative import RelativeOrientation, base_derivatives, relative_orientation, rotation_derivatives

# Hallert's radial law of the seed's Table 2 (eq. 11B): S = C1 - C2 r + C3 r^2, S in um, r in mm.
SEED_RADIAL_C_UM = (4.1, 0.017, 0.000567)


@dataclass(frozen=True)
class PhotoObservations:
    """One photo's measurements: ids (M,) point ids (integers, unique), film_mm (M, 2) ideal film (x, z) in mm
    (distortion removed: CameraModel.ideal_from_pixel), sigma_um (M, 2) or (M,) standard deviations or None
    (then the radial law S(r) of eq. 11B weights the relative orientation)."""

    ids: np.ndarray
    film_mm: np.ndarray
    sigma_um: np.ndarray | None = None

    def __post_init__(self):
        ids = np.asarray(self.ids)
        film = np.asarray(self.film_mm, dtype=float)
        where = "PhotoObservations"
        if ids.ndim != 1 or not np.issubdtype(ids.dtype, np.integer) or len(np.unique(ids)) != len(ids):
            raise AdjustmentError(
                f"{where}: expected ids an (M,) array of unique integers, found shape {ids.shape} dtype {ids.dtype}; "
                "fix: give each measured point its target id once per photo"
            )
        if film.shape != (len(ids), 2) or not np.all(np.isfinite(film)):
            raise AdjustmentError(
                f"{where}: expected film_mm of shape ({len(ids)}, 2) with finite entries, found shape {film.shape}; "
                "fix: pass one ideal film (x, z) per id and drop unmeasured points"
            )
        sig = None
        if self.sigma_um is not None:
            sig = np.asarray(self.sigma_um, dtype=float)
            sig = np.repeat(sig[:, None], 2, axis=1) if sig.shape == (len(ids),) else sig
            if sig.shape != (len(ids), 2) or not np.all(np.isfinite(sig)) or np.any(sig <= 0):
                raise AdjustmentError(
                    f"{where}: expected sigma_um positive and finite of shape ({len(ids)},) or ({len(ids)}, 2), "
                    f"found shape {np.shape(self.sigma_um)}; fix: pass standard deviations in um, or None"
                )
        object.__setattr__(self, "ids", ids.astype(np.int64))
        object.__setattr__(self, "film_mm", film)
        object.__setattr__(self, "sigma_um", sig)


def strip_models(n_photos: int) -> list[tuple[int, int]]:
    """The models of a strip: each consecutive pair (k, k + 1)."""
    return [(k, k + 1) for k in range(n_photos - 1)]


def ring_models(n_photos: int) -> list[tuple[int, int]]:
    """The models of a closed ring: the strip's pairs and (n - 1, 0)."""
    return strip_models(n_photos) + [(n_photos - 1, 0)]


def radial_sigma_um(r_mm, c_um: Sequence[float] = SEED_RADIAL_C_UM) -> np.ndarray:
    """Eq. 11B: the standard error S (um) of an image coordinate at radial distance r_mm from the principal point,
    S = C1 - C2 r + C3 r^2. With (4.1, 0.017, 0.000567) S is 4.1 um at the centre, 3.97 at its minimum (15 mm),
    8.1 at 100 mm and 14.3 at the 230 mm format's corner (162 mm)."""
    c1, c2, c3 = (float(c) for c in c_um)
    r = np.asarray(r_mm, dtype=float)
    s = c1 - c2 * r + c3 * r * r
    if not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise AdjustmentError(
            f"radial_sigma_um: expected S = C1 - C2 r + C3 r^2 > 0 at every image point, found min {np.min(s):.4g} um "
            f"with C = {tuple(c_um)} over r up to {np.max(r):.4g} mm; fix: choose C1..C3 (um, r in mm) positive "
            "over the format"
        )
    return s


def derived_film_mm(model_points_m, cam_from_model, centre_m, c_mm: float) -> np.ndarray:
    """Eq. 1A / 1B: (N, 2) film (x, z) mm of model points (N, 3) from a projection centre centre_m (3,) (the seed's
    U_o, V_o, W_o) with rotation cam_from_model (3, 3) (its A_R) and principal distance c_mm (its f)."""
    p = (np.asarray(model_points_m, dtype=float) - np.asarray(centre_m, dtype=float)) @ np.asarray(cam_from_model).T
    return -c_mm * p[:, [0, 2]] / p[:, 1:2]


def film_per_camera(p: np.ndarray, c_mm) -> np.ndarray:
    """(N, 2, 3) d(film x, z)/d(camera-frame point) of the collinearity at camera-frame points p (N, 3), c_mm a
    scalar or (N,)."""
    x, y, z = p.T
    zero = np.zeros_like(x)
    return np.stack(
        [np.stack([-c_mm / y, c_mm * x / y**2, zero], -1), np.stack([zero, c_mm * z / y**2, -c_mm / y], -1)], 1
    )


@dataclass(frozen=True)
class StereoModel:
    """One independently oriented model (steps 1 and 2).

    photos: (a, b) the photo indices, a the left (the model frame's datum); ids: (N,) the points measured on both;
    relative: photo b relative to photo a (relative.py); film_mm: (N, 2, 2) the measured ideal film per point,
    photo (a, b) and (x, z); film_sigma_mm: (N, 2, 2) the standard deviations the orientation weighted them with;
    sigma_given: whether those came with the photos (else the radial law S(r) of eq. 11B);
    derived_film_mm: (N, 2, 2) eq. 1A / 1B; film_jacobian_mm_per_m: (N, 2, 2, 3) B_k = dY_k/dM, mm per model unit;
    orientation_jacobian_mm_per_rad: (N, 2, 2, 5) H_k = dY_k/dX_R at fixed M, mm per rad (photo a's is zero).
    """

    photos: tuple[int, int]
    ids: np.ndarray
    relative: RelativeOrientation
    film_mm: np.ndarray
    film_sigma_mm: np.ndarray
    sigma_given: bool
    derived_film_mm: np.ndarray
    film_jacobian_mm_per_m: np.ndarray
    orientation_jacobian_mm_per_rad: np.ndarray

    @property
    def model_points_m(self) -> np.ndarray:
        """(N, 3) the model coordinates M (model units: the base is 1 unless the orientation was given another)."""
        return self.relative.model_points_m

    @property
    def cam_from_model(self) -> np.ndarray:
        """(2, 3, 3) A_R' = I and A_R'' of the two photos."""
        return np.stack([np.eye(3), self.relative.cam2_from_model])

    @property
    def centres_m(self) -> np.ndarray:
        """(2, 3) the projection centres (U_o', V_o', W_o') = 0 and (U_o'', V_o'', W_o'') = the base."""
        return np.stack([np.zeros(3), self.relative.base_m])

    @property
    def c_mm(self) -> tuple[float, float]:
        return self.relative.camera1.principal_distance_mm, self.relative.camera2.principal_distance_mm


def derive_model(relative: RelativeOrientation, photos, ids, film_mm, film_sigma_mm, sigma_given) -> StereoModel:
    """Step 2 for one oriented model: the derived observations (eq. 1A, 1B) and their Jacobians B_k, H_k."""
    m = relative.model_points_m
    x = relative.parameters_rad
    rot, d_rot = rotation_derivatives(*x[:3])
    d_base = relative.base_length_m * base_derivatives(x[3], x[4])  # (2, 3) d(base)/d(azimuth, elevation)
    c_mm = (relative.camera1.principal_distance_mm, relative.camera2.principal_distance_mm)
    poses = [(np.eye(3), np.zeros(3)), (rot, relative.base_m)]
    derived = np.stack([derived_film_mm(m, r, centre, c) for (r, centre), c in zip(poses, c_mm)], axis=1)
    d_cam = [film_per_camera((m - centre) @ r.T, c) for (r, centre), c in zip(poses, c_mm)]
    jac_m = np.stack([d @ r for d, (r, _) in zip(d_cam, poses)], axis=1)  # (N, 2, 2, 3)
    jac_x = np.zeros((len(m), 2, 2, 5))
    for k in range(3):  # photo b's rotation: d p / d angle = dR (M - b)
        jac_x[:, 1, :, k] = np.einsum("nij,nj->ni", d_cam[1], (m - relative.base_m) @ d_rot[k].T)
    jac_x[:, 1, :, 3:] = -jac_m[:, 1] @ d_base.T  # moving the centre moves the image opposite to moving M
    return StereoModel(tuple(photos), ids, relative, film_mm, film_sigma_mm, sigma_given, derived, jac_m, jac_x)


def form_models(
    photos: Sequence[PhotoObservations],
    cameras: CameraModel | Sequence[CameraModel],
    pairs: Sequence[tuple[int, int]],
    radial_c_um: Sequence[float] = SEED_RADIAL_C_UM,
    min_points: int = 6,
) -> list[StereoModel]:
    """Steps 1-2 for every model: pairs (j) = (a, b) photo indices; each model takes the points measured on both
    photos (in id order), is relatively oriented on its own (relative.py, weighted by the photos' sigma_um or, where
    none came, by S(r) of eq. 11B with radial_c_um) and turned into derived observations (eq. 1A, 1B).
    cameras: one CameraModel for all photos or one per photo (only the principal distance enters: the film
    coordinates are ideal)."""
    n_photos = len(photos)
    cams = [cameras] * n_photos if isinstance(cameras, CameraModel) else list(cameras)
    if n_photos < 2 or len(cams) != n_photos:
        raise AdjustmentError(
            f"form_models: expected N >= 2 photos and one camera for all or one per photo, found {n_photos} photos "
            f"and {len(cams)} cameras; fix: pass every photo's PhotoObservations and its CameraModel"
        )
    seen = set()
    for j, pair in enumerate(pairs):
        a, b = (int(p) for p in pair)
        if not (0 <= a < n_photos and 0 <= b < n_photos) or a == b or (a, b) in seen or (b, a) in seen:
            raise AdjustmentError(
                f"form_models: expected model {j} a pair of two different photo indices in [0, {n_photos}) not "
                f"given before, found {tuple(pair)}; fix: list each model once as (left, right), e.g. strip_models(n)"
            )
        seen.add((a, b))
    models = []
    for j, (a, b) in enumerate((int(p), int(q)) for p, q in pairs):
        ids, ia, ib = np.intersect1d(photos[a].ids, photos[b].ids, return_indices=True)
        if len(ids) < min_points:
            raise AdjustmentError(
                f"form_models: expected model {j} (photos {a}, {b}) to share at least {min_points} measured points, "
                f"found {len(ids)}; fix: check the overlap of the two photos or the pairs listed"
            )
        film = np.stack([photos[a].film_mm[ia], photos[b].film_mm[ib]], axis=1)
        given = photos[a].sigma_um is not None and photos[b].sigma_um is not None
        if given:
            sigma = np.stack([photos[a].sigma_um[ia], photos[b].sigma_um[ib]], axis=1) * 1e-3
        else:
            sigma = np.repeat(radial_sigma_um(np.linalg.norm(film, axis=2), radial_c_um)[..., None], 2, axis=2) * 1e-3
        try:
            ro = relative_orientation(film[:, 0], film[:, 1], cams[a], cams[b], sigma_mm=sigma)
        except AdjustmentError as exc:
            raise AdjustmentError(f"form_models: model {j} (photos {a}, {b}): {exc}") from exc
        models.append(derive_model(ro, (a, b), ids, film, sigma, given))
    return models
