"""The rows and summary of a calibration, as the photos stage writes them (orientations.csv, points.csv,
check_points.csv, residuals.csv, summary.json). Pure: a Calibration in, lists of dicts out.

Frames: coordinates are given in the field's frame (a board's own, or the survey's); rvec / tvec are OpenCV's
(cam_cv = R P_world + t); omega, phi, kappa are this project's angles (camera/frames.py) of cam_from_object for
the object frame WORLD_FROM_OBJECT @ world, which is the survey's frame, and a board's frame with y negated.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..adjustment.self_calibration import INTRINSICS, opencv_intrinsics, short_dist
from ..camera.frames import pose_from_opencv, rotation_deg_from
from .calibrate import Calibration
from .field import PhotoPoints, TestField

# Correlations the report lists: above this two parameters are separated mainly by the network's geometry, and a
# change of the photos' layout moves one into the other.
STRONG_CORRELATION = 0.9


@dataclass(frozen=True)
class Names:
    """What the tables call things: camera names (C,), station names (S,), rig camera names or None."""

    cameras: tuple[str, ...]
    stations: tuple[str, ...]
    rig: tuple[str, ...] | None


def reprojection_rms_px(residuals_px: np.ndarray) -> float:
    """OpenCV's reprojection RMS (what calibrateCamera returns): sqrt(mean |e|^2) over image points, e (M, 2)."""
    return float(np.sqrt(np.mean(np.sum(residuals_px**2, axis=1))))


def _exterior(station_rt: np.ndarray, member_rt: np.ndarray | None, object_from_world: np.ndarray) -> np.ndarray:
    """(6,) projection centre in the field frame and (omega, phi, kappa) in degrees of a photo whose station pose
    is station_rt (6,) (rvec, tvec) and, for a rig member, its relative pose member_rt (6,)."""
    r, t = station_rt[:3], station_rt[3:]
    if member_rt is not None:
        r, t = (a.ravel() for a in cv2.composeRT(r, t, member_rt[:3], member_rt[3:])[:2])
    centre = object_from_world @ (-cv2.Rodrigues(r)[0].T @ t)
    return np.concatenate([centre, rotation_deg_from(pose_from_opencv(r, t)[0])])


def _exterior_sigma(cal: Calibration, p: PhotoPoints, field: TestField) -> np.ndarray:
    """(6,) sigmas of _exterior's values, propagated from the adjustment's covariance of the station (and member)
    pose through a central-difference Jacobian (the map is smooth; a step of 1e-7 keeps the error ~1e-10)."""
    sc, est = cal.result, cal.result.estimate
    station = np.concatenate([est.station_rvec[p.station], est.station_tvec[p.station]])
    member = np.concatenate([est.member_rvec[p.member], est.member_tvec[p.member]]) if p.member else None
    x = station if member is None else np.concatenate([station, member])
    cols = sc.layout.station[p.station] if member is None else np.concatenate(
        [sc.layout.station[p.station], sc.layout.member[p.member]]
    )  # fmt: skip
    jac = np.empty((6, x.size))
    h = 1e-7
    for j in range(x.size):
        up, down = x.copy(), x.copy()
        up[j] += h
        down[j] -= h
        f_up = _exterior(up[:6], None if member is None else up[6:], field.object_from_world)
        f_down = _exterior(down[:6], None if member is None else down[6:], field.object_from_world)
        d = f_up - f_down
        d[3:] = (d[3:] + 180.0) % 360.0 - 180.0  # an angle's step across +-180 deg is small, not 360
        jac[:, j] = d / (2 * h)
    return np.sqrt(np.clip(np.diag(jac @ sc.block(cols) @ jac.T), 0, None))


def orientation_rows(cal: Calibration, photos: list[PhotoPoints], field: TestField, names: Names) -> list[dict]:
    """One row per used photo: projection centre in the field frame and omega phi kappa with their sigmas, rvec,
    tvec, points and residual RMS."""
    est = cal.result.estimate
    rows = []
    for i, p in enumerate(photos):
        r, t = est.photo_pose(p.station, p.member)
        values = _exterior(np.concatenate([r, t]), None, field.object_from_world)
        sigma = _exterior_sigma(cal, p, field)
        mine = cal.network.photo == i
        res = cal.result.residuals_px[mine]
        row = {"photo": p.name, "camera": names.cameras[p.camera], "station": names.stations[p.station]}
        labels = ("X0_m", "Y0_m", "Z0_m", "omega_deg", "phi_deg", "kappa_deg")
        row |= {k: float(v) for k, v in zip(labels, values)}
        row |= {f"sigma_{k}": float(v) for k, v in zip(labels, sigma)}
        row |= {f"rvec_{k}": float(v) for k, v in enumerate(r)}
        row |= {f"tvec_{k}": float(v) for k, v in enumerate(t)}
        row |= {"n_points": int(mine.sum()), "rms_px": reprojection_rms_px(res) if res.size else float("nan")}
        rows.append(row)
    return rows


def point_rows(cal: Calibration, field: TestField) -> list[dict]:
    """One row per point of the network: role, given and adjusted coordinates in the field frame, sigma (0 for
    a fixed coordinate) and rays."""
    sc, rot = cal.result, field.object_from_world
    rays = np.bincount(cal.network.point, minlength=len(cal.field_points))
    rows = []
    for k, f in enumerate(cal.field_points):
        given = rot @ field.world_m[f]
        adjusted = rot @ sc.estimate.points_m[k]
        sd = np.sqrt(np.abs(np.diag(rot @ sc.point_cov_m2(k) @ rot.T)))
        row = {"id": int(field.ids[f]), "role": "check" if field.check[f] else "control", "rays": int(rays[k])}
        row |= {f"{a}_given_m": float(v) for a, v in zip("XYZ", given)}
        row |= {f"{a}_m": float(v) for a, v in zip("XYZ", adjusted)}
        row |= {f"sigma_{a}_m": float(v) for a, v in zip("XYZ", sd)}
        rows.append(row)
    return rows


def check_rows(cal: Calibration, field: TestField) -> list[dict]:
    """One row per check point: error (adjusted - given) and its predicted sigma per axis, and e / sigma."""
    ck = cal.check
    if ck is None:
        return []
    rows = []
    for j, f in enumerate(ck.point):
        row = {"id": int(field.ids[f])}
        row |= {f"e{a}_m": float(v) for a, v in zip("XYZ", ck.error_m[j])}
        row |= {f"sigma_{a}_m": float(v) for a, v in zip("XYZ", ck.sigma_m[j])}
        row |= {f"z{a}": float(e / s) for a, e, s in zip("XYZ", ck.error_m[j], ck.sigma_m[j])}
        rows.append(row)
    return rows


def residual_rows(cal: Calibration, photos: list[PhotoPoints], field: TestField) -> list[dict]:
    """Every image point before rejection: measured pixel, residual (measured - adjusted; blank when rejected),
    redundancy numbers, and whether it was rejected."""
    full = cal.all_points
    rejected = np.zeros(len(full.photo), dtype=bool)
    rejected[cal.rejected] = True
    where = np.flatnonzero(~rejected)
    res = np.full((len(full.photo), 2), np.nan)
    red = np.full((len(full.photo), 2), np.nan)
    res[where] = cal.result.residuals_px
    red[where] = cal.result.redundancy_px
    rows = []
    for i in range(len(full.photo)):
        rows.append(
            {
                "photo": photos[full.photo[i]].name,
                "id": int(field.ids[cal.field_points[full.point[i]]]),
                "u_px": float(full.uv_px[i, 0]),
                "v_px": float(full.uv_px[i, 1]),
                "vu_px": float(res[i, 0]),
                "vv_px": float(res[i, 1]),
                "r_u": float(red[i, 0]),
                "r_v": float(red[i, 1]),
                "rejected": bool(rejected[i]),
            }
        )
    return rows


def camera_summary(cal: Calibration, camera: int) -> dict:
    """A camera's adjusted INTRINSICS with their sigmas and the largest correlation between two of them."""
    sc = cal.result
    theta = sc.estimate.intrinsics[camera]
    cov = sc.intrinsics_cov(camera)
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    free = sc.layout.intrinsics[camera] >= 0
    out = {name: float(v) for name, v in zip(INTRINSICS, theta)}
    out |= {f"sigma_{name}": float(s) for name, s, f in zip(INTRINSICS, sd, free) if f}
    out["free"] = [n for n, f in zip(INTRINSICS, free) if f]
    idx = np.flatnonzero(free)
    if idx.size > 1:
        corr = cov[np.ix_(idx, idx)] / np.outer(sd[idx], sd[idx])
        np.fill_diagonal(corr, 0)
        i, j = np.unravel_index(int(np.argmax(np.abs(corr))), corr.shape)
        out["max_correlation"] = {"between": [INTRINSICS[idx[i]], INTRINSICS[idx[j]]], "r": float(corr[i, j])}
        names = [INTRINSICS[k] for k in idx]
        out["correlation"] = {"parameters": names, "r": (corr + np.eye(len(idx))).tolist()}
        upper = sorted(((abs(corr[a, b]), a, b) for a in range(len(idx)) for b in range(a + 1, len(idx))), reverse=True)
        out["strong_correlations"] = [
            {"between": [names[a], names[b]], "r": float(corr[a, b])} for r, a, b in upper if r >= STRONG_CORRELATION
        ]
    out["covariance"] = cov.tolist()  # (12, 12) over INTRINSICS, zero rows and columns for fixed ones
    k, dist = opencv_intrinsics(theta)
    out["camera_matrix"] = k.tolist()
    out["distortion_coefficients"] = short_dist(dist).tolist()
    return out


def rig_summary(cal: Calibration, names: Names) -> list[dict]:
    """Each rig member's pose relative to the reference camera (OpenCV's stereoCalibrate R, T: x_k = R x_0 + T),
    its baseline |T| and rotation angle, with their sigmas from the adjustment."""
    if names.rig is None:
        return []
    sc = cal.result
    out = []
    for k in range(1, len(names.rig)):
        r, t = sc.estimate.member_rvec[k], sc.estimate.member_tvec[k]
        cov = sc.block(sc.layout.member[k])
        base = float(np.linalg.norm(t))
        angle = float(np.linalg.norm(r))
        g_base = np.concatenate([np.zeros(3), t / base])
        g_angle = np.concatenate([r / angle if angle > 0 else np.zeros(3), np.zeros(3)])
        out.append(
            {
                "camera": names.rig[k],
                "reference": names.rig[0],
                "rvec": r.tolist(),
                "T": t.tolist(),
                "R": cv2.Rodrigues(r)[0].tolist(),
                "baseline": base,
                "sigma_baseline": float(np.sqrt(g_base @ cov @ g_base)),
                "rotation_deg": float(np.degrees(angle)),
                "sigma_rotation_deg": float(np.degrees(np.sqrt(g_angle @ cov @ g_angle))),
            }
        )
    return out


def summary(cal: Calibration, photos: list[PhotoPoints], skipped: list[PhotoPoints], names: Names) -> dict:
    """summary.json: the figures a reader looks for first, then the cameras, the rig and the tests."""
    sc, ck = cal.result, cal.check
    out = {
        "reprojection_rms_px": reprojection_rms_px(sc.residuals_px),
        "rms_per_coordinate_px": sc.rms_px,
        "sigma0_px": sc.sigma0_hat * sc.sigma_px,
        "n_photos_used": len(photos),
        "n_photos_skipped": len(skipped),
        "skipped": [{"photo": p.name, "reason": p.reason} for p in skipped],
        "n_image_points": int(len(cal.network.photo)),
        "n_rejected": int(len(cal.rejected)),
        "redundancy": int(sc.redundancy),
        "iterations": int(sc.iterations),
    }
    if ck is not None:
        out |= {
            "n_check_points": int(len(ck.point)),
            "check_rmse_m": ck.rmse_m.tolist(),
            "predicted_check_m": ck.predicted_m.tolist(),
            "check_ratio": ck.ratio.tolist(),
            "check_ratio_interval": [ck.lo.tolist(), ck.hi.tolist()],
            "check_ratio_p": ck.p.tolist(),
            "check_nu": ck.nu.tolist(),
            "check_inside": ck.inside.tolist(),
        }
    if cal.variance_test is not None:
        vt = cal.variance_test
        out["variance_test"] = {"sigma0_sq_hat": vt.sigma0_sq_hat_um2, "interval": [vt.lo_um2, vt.hi_um2],
                                "p": vt.p, "accepted": vt.accepted}  # fmt: skip
    out["cameras"] = {n: camera_summary(cal, c) for c, n in enumerate(names.cameras)}
    out["rig"] = rig_summary(cal, names)
    return out
