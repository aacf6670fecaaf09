"""The observations of a bundle: image coordinates (ideal film mm, or pixels taken through the camera model) with
their covariances, and control points (fixed, weighted or free per coordinate). Boundary checks only; the
adjustment is bundle.py."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera.model import CameraModel
from ..errors import AdjustmentError
from .checks import checked_covariances


@dataclass(frozen=True)
class Observations:
    """Image measurements. photo, point: (M,) indices; film_mm: (M, 2) ideal film (x, z); cov_mm2: (M, 2, 2)."""

    photo: np.ndarray
    point: np.ndarray
    film_mm: np.ndarray
    cov_mm2: np.ndarray


def index_array(a, name: str) -> np.ndarray:
    arr = np.asarray(a)
    if arr.ndim != 1 or (arr.size and not np.issubdtype(arr.dtype, np.integer)):
        raise AdjustmentError(
            f"bundle: expected {name} a 1-D integer array, found shape {arr.shape} dtype {arr.dtype}; fix: pass "
            "np.asarray(indices, dtype=int)"
        )
    return arr.astype(np.int64)


def finite_array(a, shape: tuple, name: str, fix: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        bad = "" if arr.shape != shape else " with NaN or inf"
        raise AdjustmentError(
            f"bundle: expected {name} of shape {shape} with finite entries, found {arr.shape}{bad}; fix: {fix}"
        )
    return arr


def film_observations(photo, point, film_mm, sigma_mm=None, cov_mm2=None) -> Observations:
    """Observations from ideal film coordinates film_mm (M, 2) with sigma_mm (scalar, (M,) or (M, 2)) or a full
    covariance cov_mm2 (M, 2, 2) per observation."""
    photo, point = index_array(photo, "photo"), index_array(point, "point")
    m = len(photo)
    if len(point) != m:
        raise AdjustmentError(
            f"bundle: expected photo and point of equal length, found {m} and {len(point)}; fix: "
            "one (photo, point) pair per observation"
        )
    film = finite_array(film_mm, (m, 2), "film_mm", "one (x, z) per observation, in mm")
    if cov_mm2 is None:
        if sigma_mm is None:
            raise AdjustmentError(
                "bundle: expected sigma_mm or cov_mm2, found neither; fix: give the observations' "
                "standard deviations (mm)"
            )
        sig = np.asarray(sigma_mm, dtype=float)
        sig = sig[:, None] if sig.ndim == 1 else sig
        try:
            sig = np.broadcast_to(sig, (m, 2))
        except ValueError:
            raise AdjustmentError(
                f"bundle: expected sigma_mm a scalar, (M,) or (M, 2) with M = {m}, found shape "
                f"{np.shape(sigma_mm)}; fix: one sigma per observation or coordinate"
            ) from None
        if not np.all(np.isfinite(sig) & (sig > 0)):
            raise AdjustmentError(
                "bundle: expected sigma_mm > 0 and finite, found a zero, negative or non-finite "
                "one; fix: check the units (mm)"
            )
        cov = np.zeros((m, 2, 2))
        cov[:, 0, 0], cov[:, 1, 1] = sig[:, 0] ** 2, sig[:, 1] ** 2
    else:
        cov = checked_covariances(cov_mm2, (m, 2, 2), "bundle", "cov_mm2", "observation")
    return Observations(photo=photo, point=point, film_mm=film, cov_mm2=cov)


def pixel_observations(cameras, photo, point, uv_px, sigma_px=None, cov_px2=None) -> Observations:
    """Observations from image pixels uv_px (M, 2) (distortion included) with sigma_px or cov_px2 (M, 2, 2):
    undistorted to ideal film mm by each photo's CameraModel, the covariance through d film / d pixel."""
    photo = index_array(photo, "photo")
    m = len(photo)
    n_photos = len(cameras) if not isinstance(cameras, CameraModel) else (int(photo.max()) + 1 if m else 0)
    cams = cameras_per_photo(cameras, n_photos)
    if m and (photo.min() < 0 or photo.max() >= n_photos):
        raise AdjustmentError(
            f"bundle: expected photo indices in 0..{n_photos - 1} (one camera each), found "
            f"{photo.min()}..{photo.max()}; fix: index the photos from 0, one CameraModel per photo"
        )
    uv = finite_array(uv_px, (m, 2), "uv_px", "one (u, v) per observation, in pixels")
    if cov_px2 is None:
        base = film_observations(photo, point, uv, sigma_mm=sigma_px)
        cov_px2 = base.cov_mm2
    cov_px2 = checked_covariances(cov_px2, (m, 2, 2), "bundle", "cov_px2", "observation")
    film = np.empty((m, 2))
    cov = np.empty((m, 2, 2))
    for j in np.unique(photo):
        idx = np.flatnonzero(photo == j)
        cam = cams[j]
        film[idx] = cam.ideal_from_pixel(uv[idx])
        flip = np.diag([cam.pixel_pitch_mm, -cam.pixel_pitch_mm])  # d image film / d pixel
        jac = np.linalg.inv(cam.distortion_jacobian(film[idx])) @ flip
        cov[idx] = jac @ cov_px2[idx] @ jac.transpose(0, 2, 1)
    return film_observations(photo, point, film, cov_mm2=cov)


@dataclass(frozen=True)
class Control:
    """Control points. point: (K,) indices; coordinates_m: (K, 3) given X, Y, Z; sigma_m: (K, 3) per coordinate:
    0 = fixed, > 0 = weighted with that a-priori sigma, inf = not controlled."""

    point: np.ndarray
    coordinates_m: np.ndarray
    sigma_m: np.ndarray

    @classmethod
    def of(cls, point, coordinates_m, sigma_m=0.0) -> Control:
        idx = index_array(point, "control point")
        k = len(idx)
        xyz = finite_array(coordinates_m, (k, 3), "control coordinates_m", "one (X, Y, Z) per control point, in m")
        sig = np.asarray(sigma_m, dtype=float)
        sig = sig[:, None] if sig.ndim == 1 else sig  # (K,): one sigma per point
        try:
            sig = np.broadcast_to(sig, (k, 3)).copy()
        except ValueError:
            raise AdjustmentError(
                f"bundle: expected control sigma_m a scalar, (K,) or (K, 3) with K = {k}, found "
                f"shape {np.shape(sigma_m)}; fix: one sigma per point or coordinate"
            ) from None
        if np.any(np.isnan(sig) | (sig < 0)):
            raise AdjustmentError(
                "bundle: expected control sigma_m >= 0 (0 fixed, inf free), found a negative or "
                "NaN one; fix: check the control's sigmas (m)"
            )
        return cls(point=idx, coordinates_m=xyz, sigma_m=sig)


def cameras_per_photo(cameras, n_photos: int) -> list[CameraModel]:
    """One CameraModel per photo from a single model or a sequence of n_photos models."""
    cams = [cameras] * n_photos if isinstance(cameras, CameraModel) else list(cameras)
    if len(cams) != n_photos or not all(isinstance(c, CameraModel) for c in cams):
        raise AdjustmentError(
            f"bundle: expected one CameraModel or one per photo ({n_photos}), found "
            f"{len(cams)} items; fix: pass a CameraModel or a list of them"
        )
    return cams
