"""Calibration-board detection (pipeline.detect.boards): the real stereo chessboard and ChArUco photographs in
../shared/real/, and synthetic renders with known truth for accuracy and the canonical order."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.detect.boards import BoardDetection, BoardSpec, board_points_m, detect_board
from pipeline.detect.conics import eccentricity_px
from pipeline.detect.markers import apply_h
from pipeline.errors import DetectError

REAL = Path(__file__).resolve().parents[1] / ".." / "shared" / "real"
needs_real = pytest.mark.skipif(not REAL.is_dir(), reason=f"real photographs not present at {REAL.resolve()}")
PAIRS = (1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14)
STEREO = BoardSpec("chessboard", (10, 7), 1.0)
MONITOR = BoardSpec("charuco", (18, 9), 0.020, 0.015, "DICT_4X4_250")
NOISE = 2.0  # grey levels, on a 30 -> 220 contrast: a good camera at base ISO
# RMS tolerance on corner/centre positions at NOISE. The noise alone moves a cornerSubPix corner by ~0.01 px (the
# 2/190 grey-level noise averaged over a 9-15 px window); measured bias floor of the method on anti-aliased edges
# 0.03-0.06 px (module docstring). 0.1 px leaves a factor ~2 and is well below what matters for SB (0.3-0.46 px) or
# OpenCV's own ChArUco refinement (0.07-0.14 px).
TOL_PX = 0.1


# ----------------------------------------------------------------------------------------------- synthetic renders
def _view(out_wh, board_wh, tilt_deg, roll_deg, fill=0.75):
    """(3, 3) homography board-image px -> image px (both pixel centres at integers): the board centred, rolled
    in-plane, then tilted about the image x axis, seen by a pinhole of focal length 1.2 image widths."""
    (w, h), (bw, bh) = out_wh, board_wh
    f = 1.2 * w
    k = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    a, t = math.radians(roll_deg), math.radians(tilt_deg)
    rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, math.cos(t), -math.sin(t)], [0, math.sin(t), math.cos(t)]])
    r = rx @ rz
    s = fill * min(w / bw, h / bh)
    centre = np.array([[s, 0, -s * (bw - 1) / 2], [0, s, -s * (bh - 1) / 2], [0, 0, 1]])
    hom = k @ np.column_stack([r[:, 0], r[:, 1], [0, 0, f]]) @ centre
    return hom / hom[2, 2]


def _render(board: np.ndarray, hom: np.ndarray, out_wh, seed: int, ss: int = 4) -> np.ndarray:
    """board (uint8, white 255) seen through hom at out_wh: warped at ss x ss samples per pixel and box-averaged
    (anti-aliased edges without a blur of their own), mapped to 30..220, Gaussian noise NOISE, rounded to uint8."""
    w, h = out_wh
    to_ss = np.array([[ss, 0, (ss - 1) / 2], [0, ss, (ss - 1) / 2], [0, 0, 1]])
    big = cv2.warpPerspective(
        board.astype(np.float32), to_ss @ hom, (w * ss, h * ss), flags=cv2.INTER_LINEAR, borderValue=255
    )
    img = 30 + 190 / 255 * cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)
    img += np.random.default_rng(seed).normal(0.0, NOISE, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _chessboard(w: int, h: int, sq: int = 60, margin: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """W x H squares, the top-left one black (OpenCV's pattern); truth (N, 2) inner corners, board_points_m order."""
    yy, xx = np.mgrid[0 : h * sq, 0 : w * sq]
    img = np.full((h * sq + 2 * margin, w * sq + 2 * margin), 255, np.uint8)
    img[margin:-margin, margin:-margin] = np.where((xx // sq + yy // sq) % 2 == 0, 0, 255)
    i, j = np.divmod(np.arange((w - 1) * (h - 1)), w - 1)
    return img, np.column_stack([j + 1, i + 1]) * sq + margin - 0.5


def _rot180(img: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    h, w = img.shape
    return np.ascontiguousarray(img[::-1, ::-1]), np.column_stack([w - 1 - uv[:, 0], h - 1 - uv[:, 1]])


def _rms(det: BoardDetection, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((det.uv_px - truth[det.ids]) ** 2, axis=1))))


# ------------------------------------------------------------------------------------------ real stereo chessboard
@pytest.fixture(scope="module")
def stereo() -> dict[str, tuple[np.ndarray, BoardDetection]]:
    out = {}
    for side in ("left", "right"):
        for n in PAIRS:
            img = cv2.imread(str(REAL / "stereo_chessboard" / f"{side}{n:02d}.jpg"), cv2.IMREAD_UNCHANGED)
            out[f"{side}{n:02d}"] = img, detect_board(img, STEREO)
    return out


@needs_real
def test_stereo_chessboard_all_found_and_accurate(stereo):
    ids, pts = board_points_m(STEREO)
    assert len(ids) == 54
    for name, (_, det) in stereo.items():
        assert det.reason == "", name
        assert np.array_equal(det.ids, np.arange(54)), name
        assert det.uv_px.shape == (54, 2) and det.uv_px.dtype == np.float64
        # one homography for the whole board: what is left is lens distortion (a few px at the corners here)
        hom, _ = cv2.findHomography(pts[:, :2], det.uv_px, 0)
        assert np.sqrt(np.mean(np.sum((apply_h(hom, pts[:, :2]) - det.uv_px) ** 2, axis=1))) < 3.0, name
    for side in ("left", "right"):
        uv = [stereo[f"{side}{n:02d}"][1].uv_px.astype(np.float32) for n in PAIRS]
        rms = cv2.calibrateCamera([pts.astype(np.float32)] * len(uv), uv, (640, 480), None, None)[0]
        # measured 0.176 / 0.179 px; OpenCV's sample (cornerSubPix 23 x 23 px) gives 0.41 / 0.46 px
        assert rms < 0.22, side


@needs_real
def test_stereo_chessboard_canonical_order(stereo):
    for n in PAIRS:
        (img_l, left), (_, right) = stereo[f"left{n:02d}"], stereo[f"right{n:02d}"]
        # the rig's cameras are nearly parallel: the same corner is ~13 px apart vertically in every pair,
        # while the 180-deg relabelling of one of them would put it 100-190 px away
        dv = left.uv_px[:, 1] - right.uv_px[:, 1]
        assert np.median(np.abs(dv)) < 25 and np.ptp(dv) < 25, n
        assert np.median(np.abs(left.uv_px[:, 1] - right.uv_px[::-1, 1])) > 80, n
        x_l, x_r = left.uv_px[8] - left.uv_px[0], right.uv_px[8] - right.uv_px[0]
        assert x_l @ x_r > 0.9 * np.linalg.norm(x_l) * np.linalg.norm(x_r), n
        # the square diagonal to corner 0, inward, is black: darker than its two neighbours along the first row/column
        g = left.uv_px.reshape(6, 9, 2)
        centre = [
            ((g[a, b] + g[a + 1, b] + g[a, b + 1] + g[a + 1, b + 1]) / 4).round().astype(int)
            for a, b in ((0, 0), (0, 1), (1, 0))
        ]
        level = [int(img_l[v, u]) for u, v in centre]
        assert level[0] < min(level[1:]), (n, level)


# ----------------------------------------------------------------------------------------------- real ChArUco
@needs_real
def test_charuco_monitor_counts():
    ids_all, _ = board_points_m(MONITOR)
    assert len(ids_all) == 17 * 8
    counts, markers = [], []
    for n in range(1, 10):
        det = detect_board(cv2.imread(str(REAL / "charuco_monitor" / f"{n:08d}.jpg")), MONITOR)
        assert det.reason == ""
        assert det.ids.min() >= 0 and det.ids.max() < len(ids_all)
        assert len(np.unique(det.ids)) == len(det.ids) and np.all(np.diff(det.ids) > 0)
        assert np.isfinite(det.uv_px).all()
        counts.append(len(det.ids))
        markers.append(det.n_markers)
    # what plain OpenCV finds too (shared/real/README.md): the re-refinement drops none
    assert counts == [136] * 6 + [132] + [136] * 2
    assert markers == [81] * 6 + [80] + [81] * 2


# ------------------------------------------------------------------------------------- synthetic accuracy, order
@pytest.mark.parametrize("tilt, roll", [(0, 5), (40, 20)])
def test_chessboard_synthetic_accuracy_and_order(tilt, roll):
    spec = BoardSpec("chessboard", (8, 5), 0.03)  # 7 + 4 inner corners: odd, so the colour fixes the order
    board, truth_b = _chessboard(8, 5)
    hom = _view((480, 360), board.shape[::-1], tilt, roll)
    img, truth = _render(board, hom, (480, 360), seed=tilt), apply_h(hom, truth_b)
    det = detect_board(img, spec)
    assert np.array_equal(det.ids, np.arange(28))
    assert _rms(det, truth) < TOL_PX
    # the measurement behind the choice of cornerSubPix over SB's own positions
    ok, sb = cv2.findChessboardCornersSB(img, (7, 4), flags=cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY)
    sb = sb.reshape(-1, 2)
    sb_rms = min(np.sqrt(np.mean(np.sum((c - truth) ** 2, axis=1))) for c in (sb, sb[::-1]))
    assert ok and _rms(det, truth) < sb_rms
    # the same board turned upside down in the photo: ids stay on the same physical corners
    img_r, truth_r = _rot180(img, truth)
    det_r = detect_board(img_r, spec)
    assert np.array_equal(det_r.ids, np.arange(28)) and _rms(det_r, truth_r) < TOL_PX
    # float input in [0, 1] is the same image
    assert np.allclose(detect_board(img / 255.0, spec).uv_px, det.uv_px)


def test_chessboard_ambiguous_order_points_x_right():
    """9 x 7 squares ((W-1)+(H-1) even): colour cannot tell the two orders apart, the x axis is made to point to
    image +u (module docstring), also when the board is rolled past 90 deg."""
    board, truth_b = _chessboard(9, 7, sq=40)
    hom = _view((400, 320), board.shape[::-1], 20, 170)
    det = detect_board(_render(board, hom, (400, 320), seed=3), BoardSpec("chessboard", (9, 7), 1.0))
    assert len(det.ids) == 48 and det.uv_px[7, 0] > det.uv_px[0, 0]


@pytest.mark.parametrize("tilt, roll", [(0, 5), (30, 10), (40, 25)])
def test_charuco_synthetic_accuracy_and_order(tilt, roll):
    spec = BoardSpec("charuco", (7, 5), 0.04, 0.03, "DICT_4X4_50")  # marker / square 0.75 as the monitor board
    sq, margin = 80, 40
    board_cv = cv2.aruco.CharucoBoard((7, 5), 0.04, 0.03, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    board = board_cv.generateImage((7 * sq + 2 * margin, 5 * sq + 2 * margin), marginSize=margin, borderBits=1)
    _, pts = board_points_m(spec)
    truth_b = pts[:, :2] / 0.04 * sq + margin - 0.5
    hom = _view((560, 420), board.shape[::-1], tilt, roll, fill=0.85)  # squares ~60 px across
    img, truth = _render(board, hom, (560, 420), seed=10 + tilt), apply_h(hom, truth_b)
    det = detect_board(img, spec)
    assert len(det.ids) == 24 and det.n_markers == 17
    assert _rms(det, truth) < TOL_PX
    # OpenCV's own refinement: 0.071, 0.088, 0.039 px here, ours 0.058, 0.043, 0.041 px. Its window can reach into
    # the marker (then ours gains up to 2x); elsewhere the two are within 10 %
    plain_uv, plain_ids, _, _ = cv2.aruco.CharucoDetector(board_cv).detectBoard(img)
    plain = np.sqrt(np.mean(np.sum((plain_uv.reshape(-1, 2) - truth[plain_ids.ravel()]) ** 2, axis=1)))
    assert _rms(det, truth) < 1.15 * plain
    img_r, truth_r = _rot180(img, truth)
    det_r = detect_board(img_r, spec)
    assert np.array_equal(det_r.ids, det.ids) and _rms(det_r, truth_r) < TOL_PX


def _circles(w: int, h: int, asym: bool, sp: int, radius: float, margin: int) -> tuple[np.ndarray, np.ndarray]:
    """Black discs of radius (px; cv2.circle draws them 0.6 px larger) on white, anti-aliased, at OpenCV's grid
    positions; truth (N, 2) centres."""
    i, j = np.divmod(np.arange(w * h), w)
    centres = np.column_stack([2 * j + i % 2 if asym else j, i]) * sp + margin
    size = (int(centres[:, 0].max() + margin + 1), int(centres[:, 1].max() + margin + 1))
    img = np.full(size[::-1], 255, np.uint8)
    for x, y in centres:
        cv2.circle(img, (int(x * 16), int(y * 16)), int(round(radius * 16)), 0, -1, cv2.LINE_AA, 4)
    return img, centres.astype(float)


@pytest.mark.parametrize("asym, tilt, roll", [(False, 0, 5), (False, 40, 80), (True, 0, 10), (True, 40, 20)])
def test_circles_synthetic(asym, tilt, roll):
    w, h, sp, radius = (4, 11, 40, 14.0) if asym else (7, 5, 70, 21.0)
    spec = BoardSpec("circles", (w, h), 0.02, asymmetric=asym)
    board, truth_b = _circles(w, h, asym, sp, radius, margin=50)
    hom = _view((520, 400), board.shape[::-1], tilt, roll)
    img, truth = _render(board, hom, (520, 400), seed=20 + tilt), apply_h(hom, truth_b)
    det = detect_board(img, spec)
    # order: asymmetric grids with an odd row count are unambiguous; symmetric ones get x towards image +u, which
    # the truth's x axis is here (roll 80 deg: OpenCV itself returned a mirror-image order)
    assert np.array_equal(det.ids, np.arange(w * h))
    # against the image of each circle's centre, not the ellipse centre the blob detector measures
    assert _rms(det, truth) < 0.05
    if tilt:
        shift = [eccentricity_px(hom @ np.array([[1, 0, x], [0, 1, y], [0, 0, 1]]), radius) for x, y in truth_b]
        assert np.sqrt(np.mean(np.sum(np.square(shift), axis=1))) > 0.05  # what the correction removed


# -------------------------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "kwargs",
    [
        dict(kind="checkerboard", squares=(10, 7), square_m=1.0),
        dict(kind="chessboard", squares=(10, 0), square_m=1.0),
        dict(kind="chessboard", squares=(3, 7), square_m=1.0),
        dict(kind="chessboard", squares=(10, 7), square_m=0.0),
        dict(kind="chessboard", squares=(10, 7), square_m=-1.0),
        dict(kind="charuco", squares=(5, 4), square_m=0.02, marker_m=0.02),
        dict(kind="charuco", squares=(5, 4), square_m=0.02, marker_m=0.0),
        dict(kind="charuco", squares=(5, 4), square_m=0.02, marker_m=0.015, dictionary="DICT_4X4_51"),
        dict(kind="charuco", squares=(11, 10), square_m=0.02, marker_m=0.015, dictionary="DICT_4X4_50"),
        dict(kind="chessboard", squares=(10, 7), square_m=1.0, asymmetric=True),
        dict(kind="circles", squares=(4, 11), square_m=1.0, legacy=True),
    ],
)
def test_bad_spec_raises(kwargs):
    with pytest.raises(DetectError, match="expected"):
        BoardSpec(**kwargs)


@pytest.mark.parametrize(
    "image",
    [
        np.zeros((100, 100), np.uint16),
        np.zeros((100, 100, 4), np.uint8),
        np.zeros((100, 100, 3), np.float32),
        np.zeros(100, np.uint8),
        np.full((100, 100), 2.0),
        np.full((100, 100), np.nan),
    ],
)
def test_bad_image_raises(image):
    with pytest.raises(DetectError, match="expected"):
        detect_board(image, STEREO)


@pytest.mark.parametrize(
    "spec, words",
    [
        (BoardSpec("chessboard", (10, 7), 1.0), "9 x 6 inner corners"),
        (BoardSpec("charuco", (5, 4), 0.02, 0.015), "0 markers"),
        (BoardSpec("circles", (4, 11), 0.02, asymmetric=True), "asymmetric circle grid of 4 x 11"),
    ],
)
def test_blank_image_is_no_detection(spec, words):
    det = detect_board(np.full((240, 320), 128, np.uint8), spec)
    assert det.ids.shape == (0,) and det.uv_px.shape == (0, 2) and det.n_markers == 0
    assert words in det.reason


def test_circles_larger_than_opencv_default_blob_cap():
    """Discs 120 px across: over the 5000 px^2 area cap of OpenCV's default blob detector, which finds nothing."""
    board, truth_b = _circles(4, 3, False, 200, 60.0, margin=120)
    hom = _view((900, 700), board.shape[::-1], 30, 10, fill=0.8)
    img, truth = _render(board, hom, (900, 700), seed=30, ss=2), apply_h(hom, truth_b)
    det = detect_board(img, BoardSpec("circles", (4, 3), 1.0))
    assert np.array_equal(det.ids, np.arange(12)) and _rms(det, truth) < 0.05
    assert not cv2.findCirclesGrid(img, (4, 3))[0]


@pytest.mark.skipif(not (REAL / "stereo_chessboard").is_dir(), reason="the real photographs are not at ../shared/real")
def test_a_large_frame_finds_the_grid_on_a_copy_and_keeps_the_full_resolution_corners(monkeypatch):
    """A frame beyond _FIND_MAX_SIDE_PX is searched on an area-averaged copy; the corners still come from the full
    frame's cornerSubPix, equal to a search of the full frame to 1e-3 px."""
    import pipeline.detect.boards as boards

    grey = cv2.imread(str(REAL / "stereo_chessboard" / "left01.jpg"), cv2.IMREAD_GRAYSCALE)
    big = np.clip(cv2.resize(grey.astype(np.float32), None, fx=3, fy=3, interpolation=cv2.INTER_CUBIC), 0, 255)
    big = big.astype(np.uint8)
    assert max(big.shape) > boards._FIND_MAX_SIDE_PX
    spec = BoardSpec("chessboard", (10, 7), 1.0)
    on_copy = detect_board(big, spec)
    monkeypatch.setattr(boards, "_FIND_MAX_SIDE_PX", 10**6)
    full = detect_board(big, spec)
    assert len(on_copy.ids) == 54 and np.array_equal(on_copy.ids, full.ids)
    assert np.abs(on_copy.uv_px - full.uv_px).max() < 1e-3
