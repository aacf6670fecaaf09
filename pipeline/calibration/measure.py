"""One photo's measured field points: a calibration board's corners or circles (detect/boards.py), or this
project's target plates (detect/detector.py), as positions in the TestField and OpenCV pixels. Pure: the
image comes in as an array."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config_photos import BoardConfig
from ..detect.boards import BoardSpec, board_points_m, detect_board
from ..detect.detector import detect_image
from ..testfield.plates import PlateLayout
from .field import TestField


@dataclass(frozen=True)
class Measured:
    """positions: (n,) TestField positions; uv_px: (n, 2); reason: why nothing usable was found ("" if found);
    rejected_uv_px: (k, 2) candidates the detector refused (plates only), for the overlay."""

    positions: np.ndarray
    uv_px: np.ndarray
    reason: str
    rejected_uv_px: np.ndarray


def board_spec(board: BoardConfig) -> BoardSpec:
    """The detector's description of a configured board."""
    return BoardSpec(
        kind=board.type, squares=tuple(board.squares), square_m=board.square_m, marker_m=board.marker_m,
        dictionary=board.dictionary, asymmetric=board.asymmetric, legacy=board.legacy,
    )  # fmt: skip


def board_field_points(board: BoardConfig) -> tuple[np.ndarray, np.ndarray]:
    """(ids (N,), points (N, 3)) of every measurable point of the board, in its own frame."""
    return board_points_m(board_spec(board))


def measure_board(image_u8: np.ndarray, board: BoardConfig, field: TestField) -> Measured:
    """image_u8: (H, W) uint8 grey."""
    found = detect_board(image_u8, board_spec(board))
    pos = field.index_of(found.ids)
    ok = pos >= 0
    return Measured(pos[ok], found.uv_px[ok], found.reason, np.zeros((0, 2)))


def measure_plates(image: np.ndarray, layout: PlateLayout, field: TestField) -> Measured:
    """image: (H, W) float linear. Targets are identified by their marker ids, which are the field's ids; a plate
    whose id the survey does not list is ignored. The detector gets no camera (the interior orientation is what
    the calibration estimates), so the centre is in the image's own (distorted) pixels, and the calibration models
    the distortion itself."""
    n_targets = int(field.ids.max()) + 1
    result = detect_image(image, layout, n_targets)
    ids = np.array([d.target_id for d in result.detections], dtype=int)
    uv = np.array([[d.u_px, d.v_px] for d in result.detections], dtype=float).reshape(-1, 2)
    pos = field.index_of(ids) if ids.size else np.zeros(0, dtype=int)
    ok = pos >= 0
    rejected = np.array([[r.u_px, r.v_px] for r in result.rejections], dtype=float).reshape(-1, 2)
    reason = "" if ok.any() else f"no target plate found ({result.n_markers} markers decoded)"
    return Measured(pos[ok], uv[ok], reason, rejected)
