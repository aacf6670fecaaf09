"""OpenCV's own calibration on the points an adjustment kept: cv2.calibrateCamera per camera and
cv2.stereoCalibrate per rig member, with the same distortion model (k1 k2 p1 p2 k3, the aspect fixed unless b1
was adjusted). The benchmark and the tests compare our figures with these; mrcal, the other peer, runs in its
own interpreter (benchmarks/peers/)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .calibrate import Calibration
from .field import PhotoPoints


@dataclass(frozen=True)
class Views:
    """A camera's kept points per photo: names (V,), stations (V,) (a rig's photos at one station share it), and per
    photo ids (n,) (TestField positions), object points (n, 3) float32 and pixels (n, 2) float32."""

    names: list[str]
    stations: list
    ids: list[np.ndarray]
    object_m: list[np.ndarray]
    uv_px: list[np.ndarray]


def kept_views(cal: Calibration, photos: list[PhotoPoints], camera: int) -> Views:
    """The image points the adjustment kept (rejected ones out), for one camera."""
    net = cal.network
    names, stations, ids, obj, uv = [], [], [], [], []
    for i, p in enumerate(photos):
        if p.camera != camera:
            continue
        mine = np.flatnonzero(net.photo == i)
        mine = mine[np.argsort(cal.field_points[net.point[mine]], kind="stable")]  # ascending ids: stereo pairs
        names.append(p.name)
        stations.append(p.station)
        ids.append(cal.field_points[net.point[mine]])
        obj.append(net.points_m[net.point[mine]].astype(np.float32))
        uv.append(net.uv_px[mine].astype(np.float32))
    return Views(names, stations, ids, obj, uv)


@dataclass(frozen=True)
class OpenCVCamera:
    """cv2.calibrateCameraExtended's result: rms (its per-point RMS, px), K (3, 3), dist (5,), sigma (n,) its
    stdDeviationsIntrinsics (fx fy cx cy k1 k2 p1 p2 k3 ...)."""

    rms: float
    k_matrix: np.ndarray
    dist: np.ndarray
    sigma: np.ndarray


def opencv_camera(views: Views, size: tuple[int, int], fix_aspect: bool, rational: bool = False) -> OpenCVCamera:
    """cv2.calibrateCameraExtended from OpenCV's own start (initCameraMatrix2D, a planar board); rational: the
    8-coefficient model (CALIB_RATIONAL_MODEL)."""
    flags = (cv2.CALIB_FIX_ASPECT_RATIO if fix_aspect else 0) | (cv2.CALIB_RATIONAL_MODEL if rational else 0)
    k0 = cv2.initCameraMatrix2D(views.object_m, views.uv_px, size)
    out = cv2.calibrateCameraExtended(views.object_m, views.uv_px, size, k0, np.zeros(8 if rational else 5),
                                      flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS)  # fmt: skip
    rms, k, dist, _, _, sd = out[:6]
    return OpenCVCamera(float(rms), k, dist.ravel(), sd.ravel())


@dataclass(frozen=True)
class OpenCVStereo:
    """cv2.stereoCalibrate's result: rms (px), R (3, 3), T (3,), K and dist of both cameras, pairs used."""

    rms: float
    rotation: np.ndarray
    translation: np.ndarray
    k_matrices: tuple[np.ndarray, np.ndarray]
    dists: tuple[np.ndarray, np.ndarray]
    pairs: int

    @property
    def baseline(self) -> float:
        return float(np.linalg.norm(self.translation))

    @property
    def rotation_deg(self) -> float:
        return float(np.degrees(np.linalg.norm(cv2.Rodrigues(self.rotation)[0])))


def opencv_stereo(v0: Views, v1: Views, size: tuple[int, int], fix_aspect: bool) -> OpenCVStereo:
    """cv2.stereoCalibrate on the points both cameras kept at the same station (the rig adjustment's stations),
    intrinsics adjusted jointly from each camera's own calibrateCamera, as the rig adjustment does."""
    o0, o1 = opencv_camera(v0, size, fix_aspect), opencv_camera(v1, size, fix_aspect)
    by_station = {s: j for j, s in enumerate(v1.stations)}
    obj, i0, i1 = [], [], []
    for a, station in enumerate(v0.stations):
        b = by_station.get(station)
        if b is None:
            continue
        common = np.intersect1d(v0.ids[a], v1.ids[b])
        ka, kb = np.searchsorted(v0.ids[a], common), np.searchsorted(v1.ids[b], common)
        obj.append(v0.object_m[a][ka]), i0.append(v0.uv_px[a][ka]), i1.append(v1.uv_px[b][kb])
    flags = cv2.CALIB_USE_INTRINSIC_GUESS | (cv2.CALIB_FIX_ASPECT_RATIO if fix_aspect else 0)
    ret = cv2.stereoCalibrate(obj, i0, i1, o0.k_matrix, o0.dist, o1.k_matrix, o1.dist, size, flags=flags)
    return OpenCVStereo(float(ret[0]), ret[5], ret[6].ravel(), (ret[1], ret[3]), (ret[2].ravel(), ret[4].ravel()),
                        len(obj))  # fmt: skip
