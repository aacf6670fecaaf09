"""The test field the photos show, in the adjustment's right-handed world frame, and its measurements per photo.

A board is its own world (OpenCV's object points); a surveyed field (points_csv) is given in this project's
object frame and enters the world as `frames.WORLD_FROM_OBJECT @ P_object`, so that the reported coordinates go
back the same way. Pure: the stage reads the files.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass

import numpy as np

from ..camera.frames import WORLD_FROM_OBJECT
from ..errors import ConfigError

POINTS_COLUMNS = ("id", "X_m", "Y_m", "Z_m", "sigma_m", "role")
ROLES = ("control", "check")
_PLANAR_TOL = 1e-9  # a board's points lie exactly in z = 0


@dataclass(frozen=True)
class TestField:
    """ids: (N,) the points' own ids; world_m: (N, 3) world coordinates; sigma_m: (N,) of each given coordinate (0
    = exact); check: (N,) bool, held out of the control; object_from_world: (3, 3), the frame results are given in
    (identity for a board, WORLD_FROM_OBJECT for a surveyed field)."""

    ids: np.ndarray
    world_m: np.ndarray
    sigma_m: np.ndarray
    check: np.ndarray
    object_from_world: np.ndarray

    @property
    def planar(self) -> bool:
        """Whether the points lie in one plane (a board): then the interior orientation needs several views."""
        centred = self.world_m - self.world_m.mean(axis=0)
        s = np.linalg.svd(centred, compute_uv=False)
        return bool(s[-1] <= max(_PLANAR_TOL, 1e-9 * s[0]))

    def index_of(self, ids) -> np.ndarray:
        """(n,) positions of the given ids in the field (-1 for an id it does not have)."""
        lookup = {int(i): k for k, i in enumerate(self.ids)}
        return np.array([lookup.get(int(i), -1) for i in np.asarray(ids).ravel()], dtype=int)


@dataclass(frozen=True)
class PhotoPoints:
    """One photo's measured points: name (the file), camera / station / member indices, ids: (n,) positions in the
    TestField, uv_px: (n, 2) OpenCV pixels; reason: why the photo is not used ("" when it is)."""

    name: str
    camera: int
    station: int
    member: int
    ids: np.ndarray
    uv_px: np.ndarray
    reason: str = ""


def board_field(ids: np.ndarray, points_m: np.ndarray) -> TestField:
    """A board's points (ids (N,), points (N, 3), OpenCV object points), each exact."""
    n = len(ids)
    return TestField(np.asarray(ids, int), np.asarray(points_m, float), np.zeros(n), np.zeros(n, bool), np.eye(3))


def parse_points_csv(text: str, source: str) -> TestField:
    """A surveyed field from CSV text with header POINTS_COLUMNS (any order; sigma_m and role optional: 0 and
    control). Raises ConfigError naming the line for a bad header, a non-number, a negative sigma, an unknown role
    or a repeated id."""
    reader = csv.DictReader(io.StringIO(text))
    header = [h.strip() for h in (reader.fieldnames or [])]
    need = ("id", "X_m", "Y_m", "Z_m")
    missing = [c for c in need if c not in header]
    unknown = [c for c in header if c not in POINTS_COLUMNS]
    if missing or unknown:
        raise ConfigError(
            f"{source}: expected the header {', '.join(POINTS_COLUMNS)} (sigma_m and role optional), found "
            f"{', '.join(header) or 'nothing'}; fix: rename the columns"
            + (f" (missing {', '.join(missing)})" if missing else "")
            + (f" (unknown {', '.join(unknown)})" if unknown else "")
        )
    ids, xyz, sig, check, seen = [], [], [], [], {}
    for line, row in enumerate(reader, start=2):
        row = {k.strip(): (v or "").strip() for k, v in row.items() if k is not None}
        try:
            i = int(row["id"])
            p = [float(row[c]) for c in ("X_m", "Y_m", "Z_m")]
            s = float(row.get("sigma_m") or 0.0)
        except ValueError:
            raise ConfigError(
                f"{source}, line {line}: expected an integer id and numbers X_m Y_m Z_m sigma_m, found "
                f"{[row.get(c, '') for c in POINTS_COLUMNS]}; fix: correct the line"
            ) from None
        if not (np.all(np.isfinite(p)) and np.isfinite(s) and s >= 0):
            raise ConfigError(f"{source}, line {line}: expected finite coordinates and sigma_m >= 0, found {row}")
        role = row.get("role") or "control"
        if role not in ROLES:
            raise ConfigError(f"{source}, line {line}: expected role control or check, found {role!r}")
        if i in seen:
            raise ConfigError(
                f"{source}, line {line}: expected each id once, found id {i} again (first on line {seen[i]}); "
                "fix: remove or renumber the repeat"
            )
        seen[i] = line
        ids.append(i), xyz.append(p), sig.append(s), check.append(role == "check")
    if len(ids) < 4:
        raise ConfigError(f"{source}: expected at least 4 surveyed points, found {len(ids)}; fix: survey more")
    obj = np.array(xyz)
    return TestField(np.array(ids), obj @ WORLD_FROM_OBJECT.T, np.array(sig), np.array(check), WORLD_FROM_OBJECT.copy())


def spread_subset(points_m: np.ndarray, count: int) -> np.ndarray:
    """(count,) indices of points spread over the field: farthest-point sampling from the point nearest the
    centroid, so that check points cover the centre and the edges. Deterministic (ties go to the lower index)."""
    n = len(points_m)
    count = min(count, n)
    if count <= 0:
        return np.array([], dtype=int)
    chosen = [int(np.argmin(np.linalg.norm(points_m - points_m.mean(axis=0), axis=1)))]
    dist = np.linalg.norm(points_m - points_m[chosen[0]], axis=1)
    while len(chosen) < count:
        k = int(np.argmax(dist))
        chosen.append(k)
        dist = np.minimum(dist, np.linalg.norm(points_m - points_m[k], axis=1))
    return np.sort(np.array(chosen))
