"""Geometry rules a config can be checked against when it is read (pipeline/config.py calls them): every target
plane of the test object in front of every station. What needs the cameras' projections (which targets a photo
covers, whether their rays intersect) is checked when a case is predicted (accuracy/prediction.py)."""

from __future__ import annotations

import math

import numpy as np

from .camera.frames import cam_from_object


def depth_m(points_m: np.ndarray, position_m, rotation_deg) -> np.ndarray:
    """(N,) depth of (N, 3) object points along a station's optical axis (m): positive in front of the camera,
    <= 0 on or behind the plane through the projection centre parallel to the image plane (camera/exposure.py's
    convention, depth = -y_c)."""
    cam = (np.asarray(points_m, dtype=float) - np.asarray(position_m, dtype=float)) @ cam_from_object(rotation_deg).T
    return -cam[:, 1]


def check_planes_in_front(stations, points_m: np.ndarray, plane: np.ndarray, planes_y_m, where: str) -> None:
    """Raise ValueError naming the case (`where`), the station and the plane when any target of a plane lies at
    depth <= 0 from a station: behind the camera, where no photograph from there can see it, and where the
    normal-case formulas (distance Y0 - Y) would turn negative. stations: the case's StationConfigs; points_m (N, 3)
    and plane (N,) the targets and their plane index; planes_y_m: each plane's Y."""
    for s, station in enumerate(stations, start=1):
        depth = depth_m(points_m, station.position_m, station.rotation_deg)
        for k, y in enumerate(planes_y_m):
            d = depth[plane == k]
            behind = int(np.count_nonzero(d <= 0))
            if behind == 0:
                continue
            how = "lies behind" if behind == len(d) else f"lies partly behind ({behind} of its {len(d)} targets)"
            level = all(abs(a) < 1e-12 for a in station.rotation_deg)
            fix = (f"move the station to Y > {y:g} m (in front of the plane) or the plane below Y = "
                   f"{station.position_m[1]:g} m" if level else "move the station in front of the plane or turn it "
                   "towards the test object")  # fmt: skip
            raise ValueError(
                f"{where}: expected every test-object plane in front of station {s} (depth > 0 along its optical "
                f"axis), found plane {k + 1} (Y = {y:g} m) {how} the station at {list(station.position_m)} with "
                f"rotation_deg {list(station.rotation_deg)} (target depth down to {d.min():.4g} m): no photo from "
                f"there can see it; fix: {fix}"
            )


def check_bases(positions_m, min_base_m: float) -> None:
    """Every two stations of a case (their projection centres, (K, 3)) at least min_base_m apart: a shorter base is
    a repeated station, whose rays are parallel and whose normal matrices are singular. Raises ValueError."""
    for a in range(len(positions_m)):
        for b in range(a + 1, len(positions_m)):
            base_m = math.dist(positions_m[a], positions_m[b])
            if base_m < min_base_m * (1 - 1e-9):  # a base written as 1 mm may subtract to 0.999999999999 mm
                raise ValueError(
                    f"expected every two stations at least {min_base_m * 1e3:g} mm apart (the base), found "
                    f"{base_m * 1e3:.6g} mm between stations[{a}] {list(positions_m[a])} and stations[{b}] "
                    f"{list(positions_m[b])}; fix: move one station"
                )
