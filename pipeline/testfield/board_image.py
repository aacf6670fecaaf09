"""The printed face of a calibration board as an image, in the board frame detect/boards.py measures in: what a
synthetic photograph of the board (the photos command's twin) renders as the board's texture. Pure numpy/OpenCV.

Frames (detect/boards.board_points_m): x along the board's first side, y along the second, z = 0. A chessboard's
origin is its first inner corner and the square [0, s] x [0, s] is black (the order boards.py makes canonical);
a ChArUco board's origin is its outer corner (OpenCV's getChessboardCorners); a circle grid's origin is its first
circle. Every board gets a white margin of one square (circle spacing) around its pattern.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..config_photos import BoardConfig
from ..errors import ConfigError

TEXELS_PER_SQUARE = 60  # a chessboard's squares are whole texels: its corners fall exactly on texel edges
CIRCLE_RADIUS_SQUARES = 0.3  # the circle grid's printed radius, in spacings (the config does not give it)


@dataclass(frozen=True)
class BoardImage:
    """texture: (H, W) float32 in [0, 1], row 0 at y = y0_m; extent_m: (x0, y0, x1, y1) of the texture in the
    board frame (x to the right of row 0, y down the rows)."""

    texture: np.ndarray
    extent_m: tuple[float, float, float, float]


def _chessboard(board: BoardConfig) -> BoardImage:
    w, h = board.squares
    n = TEXELS_PER_SQUARE
    # squares i = -1 .. w-2 along x, j likewise along y, plus one white square of margin on each side
    i = np.arange(-2, w)[None, :]
    j = np.arange(-2, h)[:, None]
    inside = (i >= -1) & (i <= w - 2) & (j >= -1) & (j <= h - 2)
    black = inside & ((i + j) % 2 == 0)
    cells = np.where(black, 0.0, 1.0).astype(np.float32)
    texture = np.kron(cells, np.ones((n, n), np.float32))
    s = board.square_m
    return BoardImage(texture, (-2 * s, -2 * s, w * s, h * s))


def _charuco(board: BoardConfig) -> BoardImage:
    w, h = board.squares
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, board.dictionary))
    cb = cv2.aruco.CharucoBoard((w, h), board.square_m, board.marker_m, dictionary)
    if board.legacy:
        cb.setLegacyPattern(True)
    n = TEXELS_PER_SQUARE
    image = cb.generateImage(((w + 2) * n, (h + 2) * n), marginSize=n, borderBits=1)
    s = board.square_m
    return BoardImage(image.astype(np.float32) / 255.0, (-s, -s, (w + 1) * s, (h + 1) * s))


def _circles(board: BoardConfig) -> BoardImage:
    w, h = board.squares
    s = board.square_m
    if board.asymmetric:
        centres = np.array([((2 * jx + iy % 2) * s, iy * s) for iy in range(h) for jx in range(w)])
    else:
        centres = np.array([(ix * s, iy * s) for iy in range(h) for ix in range(w)])
    lo, hi = centres.min(axis=0) - s, centres.max(axis=0) + s
    n = TEXELS_PER_SQUARE
    size = np.ceil((hi - lo) / s * n).astype(int)
    texture = np.ones((size[1], size[0]), np.float32)
    shift = 4  # cv2.circle's fixed point: 1/16 texel
    for c in centres:
        u, v = (c - lo) / s * n - 0.5
        cv2.circle(texture, (int(round(u * 2**shift)), int(round(v * 2**shift))),
                   int(round(CIRCLE_RADIUS_SQUARES * n * 2**shift)), 0.0, -1, cv2.LINE_AA, shift)  # fmt: skip
    return BoardImage(texture, (lo[0], lo[1], lo[0] + size[0] * s / n, lo[1] + size[1] * s / n))


def board_image(board: BoardConfig) -> BoardImage:
    """The board's face (see the module docstring for its frame)."""
    if board.type == "chessboard":
        return _chessboard(board)
    if board.type == "charuco":
        return _charuco(board)
    if board.type == "circles":
        return _circles(board)
    raise ConfigError(f"board type: expected chessboard, charuco or circles, found {board.type!r}")
