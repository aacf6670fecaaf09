r"""Target plate design: the one place that says what a target looks like. Pure numpy (+ cv2.aruco for codes).

Each target of the test object is a separate flat plate in its plane Y = const, facing the stations (+Y):

    Z ^   +-------------------------------+   plate (black backing), 0.6 m x 0.3 m for d = 0.2 m
      |   |   ___         +-----------+   |
      |   |  /   \        | quiet zone|   |   white disc of diameter d centred exactly on the target point:
      |   | | (+) |       |  ArUco    |   |   the sub-pixel centre
      |   |  \___/        |  marker   |   |   ArUco DICT_5X5_1000 marker, id = target_id: the identity
      |   |               +-----------+   |
      |   +-------------------------------+
      +-------------------------------------> X

Lengths come from scenes/three_plane.yaml in units of the disc diameter d (`test_object.target_diameter_m`).
Plate coordinates (a, b) in metres are offsets from the target point along +X and +Z. The detector relies on
this module: `PlateLayout` for where the disc and the marker are, `marker_texture` for the code of each id.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import yaml

from ..config import TestObjectConfig
from ..errors import ConfigError

SCENE_FILE = Path(__file__).resolve().parents[2] / "scenes" / "three_plane.yaml"


@lru_cache(maxsize=4)
def scene_description(path: str | Path = SCENE_FILE) -> dict:
    """The parsed scene description (integrator, radiances, plate layout in units of d)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(
            f"{path}: expected the scene description, found nothing; fix: restore scenes/three_plane.yaml"
        )
    return yaml.safe_load(path.read_text(encoding="utf-8"))


@dataclass(frozen=True)
class PlateLayout:
    """A target plate in metres, offsets (a along +X, b along +Z) from the target point (the disc centre).

    disc_radius_m: the white disc; marker_centre_m: (2,) centre of the ArUco marker; marker_side_m: the black
    marker square (border included); quiet_side_m: the white square around it; plate_min_m / plate_max_m: (2,)
    corners of the black backing; backing_offset_m: how far the backing sits behind (towards -Y).
    """

    disc_radius_m: float
    marker_dictionary: str
    marker_modules: int
    quiet_zone_modules: int
    module_m: float
    marker_centre_m: np.ndarray
    plate_min_m: np.ndarray
    plate_max_m: np.ndarray
    backing_offset_m: float

    @property
    def marker_side_m(self) -> float:
        return self.marker_modules * self.module_m

    @property
    def texture_modules(self) -> int:
        """Texels per side of one marker texture (marker plus quiet zone, one texel per module)."""
        return self.marker_modules + 2 * self.quiet_zone_modules

    @property
    def quiet_side_m(self) -> float:
        return self.texture_modules * self.module_m

    @property
    def quiet_min_m(self) -> np.ndarray:
        return self.marker_centre_m - self.quiet_side_m / 2

    @property
    def quiet_max_m(self) -> np.ndarray:
        return self.marker_centre_m + self.quiet_side_m / 2


def plate_layout(spec: TestObjectConfig, description: dict | None = None) -> PlateLayout:
    """The plate of `spec.target_diameter_m`, checked to fit the target grid (plates must not overlap)."""
    d = spec.target_diameter_m
    layout = plate_of_diameter(d, description)
    size = layout.plate_max_m - layout.plate_min_m
    steps = (spec.x_m.step, spec.z_m.step)
    for axis, extent, step, n in zip("XZ", size, steps, (len(spec.x_m.values()), len(spec.z_m.values()))):
        if n > 1 and extent >= step:
            raise ConfigError(
                f"test_object.target_diameter_m: expected plates narrower than the {axis} grid step "
                f"({step:g} m), found a plate {extent:.4g} m wide for a {d:g} m disc; fix: use a disc of at most "
                f"{d * step / extent * 0.95:.3g} m or a coarser grid"
            )
    return layout


def plate_of_diameter(d: float, description: dict | None = None) -> PlateLayout:
    """The plate design of scenes/three_plane.yaml for a disc of diameter d (m), whatever field it sits in."""
    plate = (description or scene_description())["plate"]
    return PlateLayout(
        disc_radius_m=d / 2,
        marker_dictionary=str(plate["marker_dictionary"]),
        marker_modules=int(plate["marker_modules"]),
        quiet_zone_modules=int(plate["quiet_zone_modules"]),
        module_m=float(plate["module"]) * d,
        marker_centre_m=np.asarray(plate["marker_centre"], dtype=float) * d,
        plate_min_m=np.asarray(plate["plate_min"], dtype=float) * d,
        plate_max_m=np.asarray(plate["plate_max"], dtype=float) * d,
        backing_offset_m=float(plate["backing_offset"]) * d,
    )


def _aruco_dictionary(name: str):
    import cv2

    if not hasattr(cv2, "aruco"):
        raise ConfigError(
            "cv2.aruco is missing: expected opencv-contrib-python-headless, found an OpenCV without the contrib "
            "modules; fix: pip uninstall opencv-python && pip install opencv-contrib-python-headless"
        )
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def marker_count(layout: PlateLayout) -> int:
    return int(_aruco_dictionary(layout.marker_dictionary).bytesList.shape[0])


def marker_texture(layout: PlateLayout, marker_id: int) -> np.ndarray:
    """(T, T) float32 in {0, 1}, one texel per module, row 0 at the top (+Z), column 0 at the left (-X).

    T = marker_modules + 2 * quiet_zone_modules: the ArUco code with its black border inside a white quiet zone.
    """
    import cv2

    dictionary = _aruco_dictionary(layout.marker_dictionary)
    n = layout.marker_modules
    code = cv2.aruco.generateImageMarker(dictionary, int(marker_id), n, borderBits=1)  # (n, n) uint8, 1 px/module
    q = layout.quiet_zone_modules
    tex = np.ones((n + 2 * q, n + 2 * q), dtype=np.float32)
    tex[q : q + n, q : q + n] = code.astype(np.float32) / 255.0
    return tex


def marker_atlas(layout: PlateLayout, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All marker textures of `ids` (N,) packed in one image.

    Returns atlas (H, W) float32, row 0 at the top, and cell (N, 2) int: the (row, column) of each id's cell;
    each cell is T x T texels with T = layout.texture_modules.
    """
    ids = np.asarray(ids)
    available = marker_count(layout)
    if len(ids) and (ids.min() < 0 or ids.max() >= available):
        raise ConfigError(
            f"test_object: expected at most {available} targets ({layout.marker_dictionary} has {available} "
            f"codes), found target ids up to {int(ids.max())}; fix: use fewer targets or a larger dictionary "
            f"in scenes/three_plane.yaml"
        )
    t = layout.texture_modules
    cols = max(1, int(np.ceil(np.sqrt(len(ids)))))
    rows = max(1, int(np.ceil(len(ids) / cols)))
    atlas = np.ones((rows * t, cols * t), dtype=np.float32)
    cell = np.column_stack([np.arange(len(ids)) // cols, np.arange(len(ids)) % cols])
    for (r, c), i in zip(cell, ids):
        atlas[r * t : (r + 1) * t, c * t : (c + 1) * t] = marker_texture(layout, int(i))
    return atlas, cell


# ------------------------------------------------------------------------------------- plate-frame geometry


def disc_rim_m(layout: PlateLayout, n: int = 64) -> np.ndarray:
    """(n, 2) plate-frame points (a, b) in m evenly spaced on the disc's rim."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return layout.disc_radius_m * np.column_stack([np.cos(t), np.sin(t)])


def rect_ab(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(4, 2) corners of the plate-frame rectangle [lo, hi] (2,), counter-clockwise from lo."""
    return np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])


def plate_points_m(points_m: np.ndarray, ab_m: np.ndarray, dy_m: float = 0.0) -> np.ndarray:
    """(N, K, 3) object points of plate offsets ab_m (K, 2) around each target (N, 3), dy_m along Y."""
    out = np.repeat(points_m[:, None, :], len(ab_m), axis=1).copy()
    out[:, :, 0] += ab_m[None, :, 0]
    out[:, :, 2] += ab_m[None, :, 1]
    out[:, :, 1] += dy_m
    return out
