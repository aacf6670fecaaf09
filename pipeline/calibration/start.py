"""Start values of a calibration network: each camera's interior orientation (given, or from the images), each
photo's resection (cv2.solvePnP), and a rig's relative poses (the rotation mean of the photos' own). Good start
values are what lets the bundle converge in a handful of Gauss–Newton steps, so each comes from a closed-form or
well-conditioned estimate rather than a guess."""

from __future__ import annotations

import cv2
import numpy as np

from ..adjustment.self_calibration import Estimate, opencv_intrinsics
from ..errors import AdjustmentError
from .field import PhotoPoints, TestField


def _normaliser(x: np.ndarray) -> np.ndarray:
    """Hartley's similarity (d+1, d+1) taking points (n, d) to centroid 0 and RMS distance sqrt(d)."""
    d = x.shape[1]
    centre = x.mean(axis=0)
    scale = np.sqrt(d) / max(float(np.sqrt(np.mean(np.sum((x - centre) ** 2, axis=1)))), 1e-300)
    t = np.eye(d + 1)
    t[:d, :d] *= scale
    t[:d, d] = -scale * centre
    return t


def _dlt_camera(world_m: np.ndarray, uv_px: np.ndarray) -> np.ndarray | None:
    """K (3, 3) from the DLT of one photo of a non-planar field (>= 6 points), or None if it is degenerate.
    Both sides are normalised first (Hartley): raw pixels and metres make the design matrix ill-conditioned."""
    tw, ti = _normaliser(world_m), _normaliser(uv_px)
    xw = np.column_stack([world_m, np.ones(len(world_m))]) @ tw.T
    xi = np.column_stack([uv_px, np.ones(len(uv_px))]) @ ti.T
    a = []
    for (x, y, z, w), (u, v, _) in zip(xw, xi):
        a.append([x, y, z, w, 0, 0, 0, 0, -u * x, -u * y, -u * z, -u * w])
        a.append([0, 0, 0, 0, x, y, z, w, -v * x, -v * y, -v * z, -v * w])
    _, s, vt = np.linalg.svd(np.asarray(a))
    if s[-2] <= 1e-12 * s[0]:
        return None
    proj = np.linalg.inv(ti) @ vt[-1].reshape(3, 4) @ tw
    if np.linalg.det(proj[:, :3]) < 0:  # P and -P both solve the DLT; the camera has det(M) > 0
        proj = -proj
    k = cv2.decomposeProjectionMatrix(proj)[0]
    k = k / k[2, 2]
    return k if k[0, 0] > 0 and k[1, 1] > 0 else None


def camera_start(field: TestField, photos: list[PhotoPoints], size_px: tuple[int, int]) -> np.ndarray:
    """(12,) INTRINSICS start of a camera to calibrate from its photos (image size (W, H)): OpenCV's closed form
    for a planar field, the median of the photos' DLT cameras for a 3D one; no distortion, principal point at the
    image centre (both are well inside the bundle's convergence radius for a photographic lens)."""
    w, h = size_px
    centre = ((w - 1) / 2, (h - 1) / 2)
    if field.planar:
        obj = [field.world_m[p.ids].astype(np.float32) for p in photos]
        img = [p.uv_px.astype(np.float32) for p in photos]
        k = cv2.initCameraMatrix2D(obj, img, (w, h))
        c = float(np.sqrt(k[0, 0] * k[1, 1]))
    else:
        cs = [
            k[1, 1] for p in photos if len(p.ids) >= 6 and (k := _dlt_camera(field.world_m[p.ids], p.uv_px)) is not None
        ]
        if not cs:
            raise AdjustmentError(
                "calibration start: expected a photo with at least 6 non-coplanar field points, found none; fix: "
                "give the camera as a block or file (start values), or photograph more of the field"
            )
        c = float(np.median(cs))
    if not np.isfinite(c) or c <= 0:
        raise AdjustmentError(f"calibration start: the principal distance came out {c}; fix: give a camera block")
    return np.array([c, centre[0], centre[1], 0, 0, 0, 0, 0, 0, 0, 0, 0.0])


def resection(field: TestField, photo: PhotoPoints, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rvec (3,), tvec (3,)) of one photo from its points with the camera (12,) INTRINSICS held (cv2.solvePnP,
    then its Levenberg–Marquardt refinement)."""
    k, dist = opencv_intrinsics(theta)
    obj = field.world_m[photo.ids].astype(np.float64)
    img = photo.uv_px.astype(np.float64)
    ok, r, t = cv2.solvePnP(obj, img, k, dist, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        ok, r, t = cv2.solvePnP(obj, img, k, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise AdjustmentError(f"{photo.name}: resection failed (cv2.solvePnP); fix: check the detections")
    r, t = cv2.solvePnPRefineLM(obj, img, k, dist, r, t)
    return r.ravel(), t.ravel()


def _mean_rotation(rvecs: list[np.ndarray]) -> np.ndarray:
    """The chordal L2 mean of rotations given as rvecs: the SVD projection of the mean matrix."""
    m = sum(cv2.Rodrigues(r)[0] for r in rvecs) / len(rvecs)
    u, _, vt = np.linalg.svd(m)
    r = u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt
    return cv2.Rodrigues(r)[0].ravel()


def network_start(
    field: TestField, photos: list[PhotoPoints], intrinsics: np.ndarray, n_stations: int, n_members: int
) -> Estimate:
    """Start values of every unknown: intrinsics (C, 12) as given; photos resected one by one; a rig member's
    relative pose the mean over the stations that have both it and the reference; each station's pose from its
    reference photo, or from another member's through its relative pose."""
    poses = {(p.station, p.member): resection(field, p, intrinsics[p.camera]) for p in photos}
    member_r = np.zeros((n_members, 3))
    member_t = np.zeros((n_members, 3))
    for k in range(1, n_members):
        rel = []
        for s in range(n_stations):
            if (s, 0) in poses and (s, k) in poses:
                r0, t0 = poses[(s, 0)]
                rk, tk = poses[(s, k)]
                r_rel = cv2.Rodrigues(rk)[0] @ cv2.Rodrigues(r0)[0].T
                rel.append((cv2.Rodrigues(r_rel)[0].ravel(), tk - r_rel @ t0))
        if not rel:
            raise AdjustmentError(
                f"rig: expected at least one station photographed by the reference camera and member {k}, found "
                "none; fix: check the photos' stations (file-name digits or `station:`)"
            )
        member_r[k] = _mean_rotation([r for r, _ in rel])
        member_t[k] = np.median([t for _, t in rel], axis=0)
    station_r = np.zeros((n_stations, 3))
    station_t = np.zeros((n_stations, 3))
    for s in range(n_stations):
        members = sorted(k for (ss, k) in poses if ss == s)
        k = members[0]
        r, t = poses[(s, k)]
        if k:
            rk = cv2.Rodrigues(member_r[k])[0]
            rot = rk.T @ cv2.Rodrigues(r)[0]
            r, t = cv2.Rodrigues(rot)[0].ravel(), rk.T @ (t - member_t[k])
        station_r[s], station_t[s] = r, t
    return Estimate(intrinsics.copy(), station_r, station_t, member_r, member_t, field.world_m.copy())


__all__ = ["camera_start", "network_start", "resection"]
