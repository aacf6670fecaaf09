"""The boards' printed faces (testfield/board_image.py) in the frame the board detector measures in: each board's
texture, detected as a photograph, puts every point where board_points_m says it is (to 0.01 px, the
detector's own precision on a noise-free image), so a twin rendered from the texture is measured in the frame the
real photos were adjusted in."""

import cv2
import numpy as np
import pytest

from pipeline.calibration.measure import board_spec
from pipeline.config_photos import BoardConfig
from pipeline.detect.boards import board_points_m, detect_board
from pipeline.testfield.board_image import board_image

BOARDS = [
    BoardConfig(type="chessboard", squares=(10, 7), square_m=0.025),
    BoardConfig(type="chessboard", squares=(8, 5), square_m=1.0),
    BoardConfig(type="charuco", squares=(18, 9), square_m=0.02, marker_m=0.015, dictionary="DICT_4X4_250"),
    BoardConfig(type="charuco", squares=(7, 5), square_m=0.04, marker_m=0.024, dictionary="DICT_5X5_100"),
    BoardConfig(type="circles", squares=(4, 11), square_m=0.02, asymmetric=True),
    BoardConfig(type="circles", squares=(7, 5), square_m=0.03),
]


@pytest.mark.parametrize("board", BOARDS, ids=lambda b: f"{b.type}-{b.squares[0]}x{b.squares[1]}")
def test_the_face_puts_every_point_where_the_detector_measures_it(board):
    face = board_image(board)
    # a photograph of the face: halved by area averaging (anti-aliased edges), grey levels of a print
    image = cv2.resize((30 + 200 * face.texture).astype(np.float32), None, fx=0.5, fy=0.5,
                       interpolation=cv2.INTER_AREA)  # fmt: skip
    found = detect_board(np.clip(np.rint(image), 0, 255).astype(np.uint8), board_spec(board))
    ids, points = board_points_m(board_spec(board))
    assert len(found.ids) == len(ids), found.reason
    x0, y0, x1, y1 = face.extent_m
    h, w = image.shape
    expected = np.column_stack([(points[found.ids, 0] - x0) / (x1 - x0) * w - 0.5,
                                (points[found.ids, 1] - y0) / (y1 - y0) * h - 0.5])  # fmt: skip
    assert np.abs(found.uv_px - expected).max() < 0.01
