"""OpenCV calibration boards (chessboard, ChArUco, circle grids) in real or rendered photographs, at sub-pixel
precision, for the self-calibrating bundle adjustment: ids into `board_points_m` and pixel positions.

Measured (OpenCV 5.1; synthetic = analytic anti-aliased renders, 4x4 supersampled, Gaussian noise 2-5 of a 190
grey-level contrast, 0-55 deg tilt; real = `calibrateCamera` reprojection RMS on shared/real, which also holds the
lens-model misfit, so only differences between detectors are meaningful):

- chessboard: `findChessboardCornersSB`'s own positions were the worst: 0.26-0.49 px RMS against the truth on the
  noisy synthetic views (0.03-0.17 px noise-free: it is very sensitive to noise) and 0.256 / 0.250 px calibration RMS on
  the left / right stereo sets. `cornerSubPix` with a half-window of 0.3 x the corner's own spacing to its grid
  neighbours gave 0.035-0.06 px synthetic and 0.176 / 0.180 px real, whichever detector found the grid (OpenCV's
  sample window, 11 = 23 x 23 px, reaches the neighbouring corners on these 19-45 px squares: 0.41 / 0.46 px; half
  0.25, 0.35 and one global window were within 0.01 px of 0.3; 0.4 and 0.5 were worse, 0.29-1.4 px). So SB (flags
  NORMALIZE | EXHAUSTIVE | ACCURACY, then NORMALIZE alone: the full set missed right09.jpg) or else the classic
  detector finds the grid, and `cornerSubPix` always places the corners. Partial chessboards are not found: both
  OpenCV detectors need every inner corner in view (use ChArUco for boards cut by the frame edge).
- charuco: `CharucoDetector` refines with `cornerSubPix` windows of (distance to the nearest marker corner - 2) px,
  up to 10, stopping at 0.1 px moves: a square window of that half-size reaches into the marker when the board is
  square to the image. Re-running `cornerSubPix` with the largest window that keeps 1.5 px clear of every decoded
  marker corner (Chebyshev distance; 0.5 / 1 / 2 / 3 px tried) and tight stopping: pooled over 0-50 deg tilts and
  5-60 deg rolls, 0.047 vs 0.061 px (marker / square 0.75) and 0.043-0.045 vs 0.053-0.070 px (0.6) at 50-60 px
  squares, equal within 0.006 px at 24-35 px; per view from 2x better to 10 % worse; real: 0.3224 px either way.
  Tighter stopping alone, marker corner refinement (CORNER_REFINE_SUBPIX) and tryRefineMarkers changed nothing or
  made it worse (0.33 px real).
- circles: the blob centres of `findCirclesGrid` are within 0.01-0.02 px of the imaged ellipse centres, but an
  ellipse centre is not the image of the circle's centre under perspective (0.23 px at 40 deg tilt for 24 px radius
  circles). It is corrected with the board homography fitted to the centres and the circle radius measured in the
  image (the spec does not give it), as `conics.eccentricity_px` does for the test-field discs.

Canonical order: OpenCV returns a grid in any order that maps the pattern onto itself (180 deg rotations, 90 deg ones
for square patterns, and for circle grids even mirror images, seen at 80 deg roll). Of these relabellings the one
kept must (1) be seen from the front (the board-to-image homography keeps orientation: x along W, y along H, z into
the board); (2) for chessboards, have the square diagonal to corner 0 (inward) black, the usual and OpenCV's printed
board; (3) of any still left, have the board x axis nearest to image +u. (3) decides only where the pattern itself
cannot: chessboards with (W-1)+(H-1) even, square chessboards (two or four orders left), symmetric circle grids, and
asymmetric ones with an even number of rows. There the order is the same across photos only while the camera's roll
relative to the board stays within +-90 deg (+-45 deg where four are left); use ChArUco or asymmetric grids with an
odd row count (OpenCV's 4 x 11) where that is not so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import DetectError
from .conics import eccentricity_px
from .markers import apply_h

KINDS = ("chessboard", "charuco", "circles")
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
_CHESS_WINDOW = 0.3  # cornerSubPix half-window / the corner's spacing to its neighbours (module docstring)
_CHARUCO_MARGIN_PX = 1.5  # between the cornerSubPix window and the nearest marker corner: the edge blur
_SB_FLAGS = (
    cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY,
    cv2.CALIB_CB_NORMALIZE_IMAGE,
)

# Frames wider or taller than this are searched for the grid on an area-averaged copy of this size.
_FIND_MAX_SIDE_PX = 1600


@dataclass(frozen=True)
class BoardSpec:
    """A calibration board. kind: "chessboard" | "charuco" | "circles". squares (W, H): chessboard and charuco: the
    number of squares across and down (W x H squares have (W-1) x (H-1) inner corners); circles: circles across and
    down (OpenCV patternSize; asymmetric: circles per row, rows). square_m: square side, circles: OpenCV's squareSize
    (centre spacing; asymmetric: half the spacing within a row, the spacing between rows), in metres (any length unit
    works: results are in it). marker_m: charuco ArUco marker side. dictionary: charuco cv2.aruco predefined
    dictionary name. asymmetric: circles only, OpenCV's asymmetric grid. legacy: charuco only,
    CharucoBoard.setLegacyPattern (boards made by OpenCV < 4.6). Raises DetectError when inconsistent."""

    kind: str
    squares: tuple[int, int]
    square_m: float
    marker_m: float = 0.0
    dictionary: str = "DICT_4X4_50"
    asymmetric: bool = False
    legacy: bool = False

    def __post_init__(self):
        _check_spec(self)


@dataclass(frozen=True)
class BoardDetection:
    """ids (N,) int: indices into `board_points_m`'s ids, ascending. uv_px (N, 2) float64: pixel positions, OpenCV
    convention (pixel centres at integers). n_markers: charuco ArUco markers of the board decoded, others 0. reason:
    "" when found, otherwise why nothing was (for the report)."""

    ids: np.ndarray
    uv_px: np.ndarray
    n_markers: int
    reason: str


def _check_spec(spec: BoardSpec) -> None:
    if spec.kind not in KINDS:
        raise DetectError(f"board kind: expected one of {', '.join(KINDS)}, found {spec.kind!r}; fix: use one of them")
    sq = spec.squares
    if not (isinstance(sq, tuple) and len(sq) == 2 and all(isinstance(n, int | np.integer) for n in sq)):
        raise DetectError(f"board squares: expected a tuple (W, H) of two ints, found {sq!r}; fix: e.g. (10, 7)")
    least = {"chessboard": 4, "charuco": 2, "circles": 2}[spec.kind]
    what = "circles" if spec.kind == "circles" else "squares"
    if min(sq) < least:
        raise DetectError(
            f"board squares: expected at least {least} {what} each way for a {spec.kind}, found {sq[0]} x {sq[1]}; "
            + (
                "fix: count squares, not inner corners (9 x 6 inner corners = (10, 7))"
                if least == 4
                else "fix: recount"
            )
        )
    if not (math.isfinite(spec.square_m) and spec.square_m > 0):
        raise DetectError(f"board square_m: expected a positive length, found {spec.square_m!r}; fix: measure it")
    if spec.asymmetric and spec.kind != "circles":
        raise DetectError(f"board asymmetric: expected only for circles, found kind {spec.kind!r}; fix: drop it")
    if spec.legacy and spec.kind != "charuco":
        raise DetectError(f"board legacy: expected only for charuco, found kind {spec.kind!r}; fix: drop it")
    if spec.kind != "charuco":
        return
    if not (math.isfinite(spec.marker_m) and 0 < spec.marker_m < spec.square_m):
        raise DetectError(
            f"board marker_m: expected a marker side between 0 and square_m = {spec.square_m:g}, found "
            f"{spec.marker_m!r}; fix: measure the printed ArUco marker (its black border included)"
        )
    name = spec.dictionary
    if not (isinstance(name, str) and name.startswith("DICT_") and hasattr(cv2.aruco, name)):
        raise DetectError(
            f"board dictionary: expected a cv2.aruco predefined dictionary name such as DICT_4X4_50, found {name!r}; "
            "fix: use the name the board was generated with"
        )
    n_dict = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)).bytesList.shape[0]
    if sq[0] * sq[1] // 2 > n_dict:
        raise DetectError(
            f"board dictionary: expected at least {sq[0] * sq[1] // 2} markers for {sq[0]} x {sq[1]} squares, found "
            f"{n_dict} in {name}; fix: check the squares or the dictionary"
        )


def _charuco_board(spec: BoardSpec):
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary))
    board = cv2.aruco.CharucoBoard(tuple(int(n) for n in spec.squares), spec.square_m, spec.marker_m, dictionary)
    board.setLegacyPattern(bool(spec.legacy))
    return board


def _grid_shape(spec: BoardSpec) -> tuple[int, int]:
    """(nx, ny): points per row and rows of the point grid OpenCV's detectors return."""
    w, h = spec.squares
    return (w, h) if spec.kind == "circles" else (w - 1, h - 1)


def board_points_m(spec: BoardSpec) -> tuple[np.ndarray, np.ndarray]:
    """All the board's measurable points: ids (N,) int and points (N, 3) float in metres in the board frame (z = 0),
    OpenCV's object points: x along W, y along H, id = row * points_per_row + column. Chessboard: (j s, i s), origin
    at the first inner corner (OpenCV's calibration sample). Circles: (j s, i s), asymmetric ((2 j + i % 2) s, i s).
    ChArUco: `CharucoBoard.getChessboardCorners` itself, whose origin is the board's outer corner, so corner 0 is at
    (s, s); ids are the ChArUco corner ids."""
    if spec.kind == "charuco":
        pts = np.asarray(_charuco_board(spec).getChessboardCorners(), dtype=float).reshape(-1, 3)
        return np.arange(len(pts)), pts
    nx, ny = _grid_shape(spec)
    i, j = np.divmod(np.arange(nx * ny), nx)
    x = 2 * j + i % 2 if spec.asymmetric else j
    pts = np.column_stack([x, i, np.zeros(nx * ny)]).astype(float) * spec.square_m
    return np.arange(nx * ny), pts


def detect_board(image: np.ndarray, spec: BoardSpec) -> BoardDetection:
    """Find `spec`'s board in `image`: (H, W) uint8 grey, (H, W) float in [0, 1] (converted to uint8) or (H, W, 3)
    BGR uint8. Returns the points found, in pixels (OpenCV convention), ids ascending and the same physical point in
    every photo (module docstring: canonical order). A board not found is not an error: an empty detection with
    `reason` set. Raises DetectError for an image of the wrong dtype or shape."""
    grey = _grey(image)
    if spec.kind == "chessboard":
        return _detect_chessboard(grey, spec)
    if spec.kind == "charuco":
        return _detect_charuco(grey, spec)
    return _detect_circles(grey, spec)


def _grey(image: np.ndarray) -> np.ndarray:
    a = np.asarray(image)
    fix = "fix: pass a grey (H, W) uint8 or [0, 1] float image, or a BGR (H, W, 3) uint8 one"
    if a.ndim == 3 and a.shape[2] == 3:
        if a.dtype != np.uint8:
            raise DetectError(f"image: expected a colour (H, W, 3) image to be uint8 BGR, found {a.dtype}; {fix}")
        return cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_BGR2GRAY)
    if a.ndim != 2 or min(a.shape) < 8:
        raise DetectError(f"image: expected (H, W) or (H, W, 3) of at least 8 x 8 px, found shape {a.shape}; {fix}")
    if a.dtype == np.uint8:
        return np.ascontiguousarray(a)
    if np.issubdtype(a.dtype, np.floating):
        lo, hi = (float(np.min(a)), float(np.max(a))) if np.isfinite(a).all() else (math.nan, math.nan)
        if not (lo >= -1e-6 and hi <= 1 + 1e-6):
            raise DetectError(f"image: expected float values in [0, 1], found [{lo:g}, {hi:g}]; {fix} (scale it)")
        return np.rint(np.clip(a, 0.0, 1.0) * 255.0).astype(np.uint8)
    raise DetectError(f"image: expected uint8 or float data, found {a.dtype} of shape {a.shape}; {fix}")


def _empty(reason: str, n_markers: int = 0) -> BoardDetection:
    return BoardDetection(np.zeros(0, dtype=int), np.zeros((0, 2)), n_markers, reason)


def _found(ids: np.ndarray, uv: np.ndarray, n_markers: int = 0) -> BoardDetection:
    order = np.argsort(ids, kind="stable")
    return BoardDetection(np.asarray(ids, dtype=int)[order], np.asarray(uv, dtype=np.float64)[order], n_markers, "")


def _subpix(grey: np.ndarray, uv: np.ndarray, half: np.ndarray) -> np.ndarray:
    """uv (N, 2) refined by cornerSubPix, each with its own half-window half (N,) px (one call per window size)."""
    out = np.asarray(uv, dtype=np.float32).reshape(-1, 1, 2).copy()
    for k in np.unique(half):
        sel = half == k
        out[sel] = cv2.cornerSubPix(grey, np.ascontiguousarray(out[sel]), (int(k), int(k)), (-1, -1), _SUBPIX_CRITERIA)
    return out.reshape(-1, 2).astype(np.float64)


def _find_grid(grey: np.ndarray, nx: int, ny: int) -> np.ndarray | None:
    """(nx ny, 2) corners of the grid (SB, then the classic detector), or None."""
    for flags in _SB_FLAGS:
        ok, c = cv2.findChessboardCornersSB(grey, (nx, ny), flags=flags)
        if ok:
            return c.reshape(-1, 2).astype(np.float64)
    ok, c = cv2.findChessboardCorners(grey, (nx, ny), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    return c.reshape(-1, 2).astype(np.float64) if ok else None


def _detect_chessboard(grey: np.ndarray, spec: BoardSpec) -> BoardDetection:
    nx, ny = _grid_shape(spec)
    # The grid is found on a copy at most _FIND_MAX_SIDE_PX wide (SB takes 8 s on an 11 MP frame, 0.2 s at
    # 640 x 480); only its corners' positions come from the full frame, through cornerSubPix below.
    scale = min(1.0, _FIND_MAX_SIDE_PX / max(grey.shape))
    small = grey if scale == 1.0 else cv2.resize(grey, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    uv = _find_grid(small, nx, ny)
    if uv is None and scale < 1.0:
        uv = _find_grid(grey, nx, ny)  # a board too small to find on the copy
        scale = 1.0
    if uv is None:
        return _empty(f"no chessboard of {nx} x {ny} inner corners found")
    uv = (uv + 0.5) / scale - 0.5  # pixel centres at integers in both images
    # each corner's own window: one for the whole board is set by its far, foreshortened end
    g = uv.reshape(ny, nx, 2)
    dx, dy = np.linalg.norm(np.diff(g, axis=1), axis=2), np.linalg.norm(np.diff(g, axis=0), axis=2)
    spacing = np.full((ny, nx), np.inf)
    spacing[:, 1:], spacing[:, :-1] = np.minimum(spacing[:, 1:], dx), np.minimum(spacing[:, :-1], dx)
    spacing[1:, :], spacing[:-1, :] = np.minimum(spacing[1:, :], dy), np.minimum(spacing[:-1, :], dy)
    uv = _subpix(grey, uv, np.clip(np.rint(_CHESS_WINDOW * spacing.ravel()), 2, 30).astype(int))
    return _found(*_canonical(uv, spec, grey))


def _detect_charuco(grey: np.ndarray, spec: BoardSpec) -> BoardDetection:
    board = _charuco_board(spec)
    corners, ids, marker_corners, marker_ids = cv2.aruco.CharucoDetector(board).detectBoard(grey)
    on_board = set(int(i) for i in np.asarray(board.getIds()).ravel())
    found_ids = np.ravel(marker_ids) if marker_ids is not None else []
    marks = [c.reshape(4, 2) for c, i in zip(marker_corners, found_ids) if int(i) in on_board]
    if ids is None or len(ids) == 0:
        # OpenCV is silent when the pattern convention is wrong: markers decode, no corner comes out
        hint = "; check BoardSpec.legacy (OpenCV < 4.6 boards)" if marks and spec.squares[1] % 2 == 0 else ""
        return _empty(
            f"no ChArUco corners found ({len(marks)} markers of {spec.dictionary} on the board decoded{hint})",
            len(marks),
        )
    ids, uv = np.asarray(ids).ravel().astype(int), corners.reshape(-1, 2).astype(np.float64)
    # the largest square window that keeps clear of every decoded marker corner: the marker beyond it opens away
    # from the ChArUco corner, so the corner's Chebyshev distance decides, at any roll and under perspective
    apexes = np.concatenate(marks)
    clear = np.abs(uv[:, None, :] - apexes[None]).max(axis=2).min(axis=1)
    half = np.floor(clear - _CHARUCO_MARGIN_PX)
    good = half >= 2  # a 3 x 3 px window or less: no better than OpenCV's position
    refined = uv.copy()
    if good.any():
        refined[good] = _subpix(grey, uv[good], np.minimum(half[good], 30).astype(int))
    # a move beyond the window means it locked onto something else: not a corner to give the adjustment
    keep = np.linalg.norm(refined - uv, axis=1) <= np.maximum(half, 1.0)
    return _found(ids[keep], refined[keep], len(marks))


def _detect_circles(grey: np.ndarray, spec: BoardSpec) -> BoardDetection:
    nx, ny = _grid_shape(spec)
    grid = cv2.CALIB_CB_ASYMMETRIC_GRID if spec.asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
    params = cv2.SimpleBlobDetector_Params()
    # OpenCV's default 5000 px^2 cap misses circles over 80 px across; none can exceed image / count
    params.maxArea = max(float(params.maxArea), float(grey.size) / (nx * ny))
    blobs = cv2.SimpleBlobDetector_create(params)
    found = None
    for flags in (grid, grid | cv2.CALIB_CB_CLUSTERING):
        ok, c = cv2.findCirclesGrid(grey, (nx, ny), flags=flags, blobDetector=blobs)
        if ok:
            found = c
            break
    kind = "asymmetric" if spec.asymmetric else "symmetric"
    if found is None:
        return _empty(f"no {kind} circle grid of {nx} x {ny} found")
    ids, uv = _canonical(found.reshape(-1, 2).astype(np.float64), spec, grey)
    return _found(ids, _eccentricity_corrected(grey, uv, spec))


def _symmetries(xy: np.ndarray) -> list[np.ndarray]:
    """Permutations p (N,) of the board points xy (N, 2), one per rotation or reflection about the pattern's centre
    that maps the point set onto itself: it moves point k onto point p[k]. The identity comes first."""
    c = (xy.min(axis=0) + xy.max(axis=0)) / 2
    step = np.min(np.ptp(xy, axis=0)[np.ptp(xy, axis=0) > 0], initial=1.0) / 1e3
    key = np.rint((xy - c) / step).astype(np.int64)
    where = {tuple(k): n for n, k in enumerate(key)}
    perms = []
    for t in (
        (1, 0, 0, 1),
        (-1, 0, 0, -1),
        (0, -1, 1, 0),
        (0, 1, -1, 0),
        (-1, 0, 0, 1),
        (1, 0, 0, -1),
        (0, 1, 1, 0),
        (0, -1, -1, 0),
    ):
        moved = key @ np.array(t).reshape(2, 2).T
        p = [where.get(tuple(k)) for k in moved]
        if None not in p:
            perms.append(np.array(p))
    return perms


def _canonical(uv: np.ndarray, spec: BoardSpec, grey: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ids, uv) relabelled by the rules of the module docstring from OpenCV's grid order uv (N, 2)."""
    ids, pts = board_points_m(spec)
    xy = pts[:, :2] / spec.square_m
    centre = xy.mean(axis=0)
    candidates = []
    for p in _symmetries(xy):
        relabelled = np.empty_like(uv)
        relabelled[p] = uv
        h, _ = cv2.findHomography(xy, relabelled, 0)
        if h is None:
            continue
        w = h[2] @ np.array([*centre, 1.0])
        if np.linalg.det(h) * w < 0:  # the board seen from behind, i.e. a mirrored labelling
            continue
        x_dir = np.diff(apply_h(h, np.array([centre, centre + [1.0, 0.0]])), axis=0)[0]
        candidates.append((relabelled, x_dir[0] / (np.linalg.norm(x_dir) + 1e-12)))
    if not candidates:  # a degenerate fit: keep OpenCV's order rather than lose the photo
        return ids, uv
    if spec.kind == "chessboard":
        dark = [c for c in candidates if _first_square_dark(c[0], spec, grey)]
        candidates = dark or candidates
    return ids, max(candidates, key=lambda c: c[1])[0]


def _first_square_dark(uv: np.ndarray, spec: BoardSpec, grey: np.ndarray) -> bool:
    """Whether in the labelling uv (N, 2) the inner squares of corner 0's colour (row + column even) are the darker
    ones: all squares vote, so a lighting gradient across the board does not decide it."""
    nx, ny = _grid_shape(spec)
    g = uv.reshape(ny, nx, 2)
    centres = (g[:-1, :-1] + g[1:, :-1] + g[:-1, 1:] + g[1:, 1:]) / 4
    blurred = cv2.GaussianBlur(grey, (0, 0), 1.0).astype(np.float32)
    level = cv2.remap(
        blurred,
        centres[..., 0].astype(np.float32),
        centres[..., 1].astype(np.float32),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    even = (np.add.outer(np.arange(ny - 1), np.arange(nx - 1)) % 2) == 0
    return bool(level[even].mean() < level[~even].mean())


def _eccentricity_corrected(grey: np.ndarray, uv: np.ndarray, spec: BoardSpec) -> np.ndarray:
    """Circle centres uv (N, 2) px (blob centroids = imaged ellipse centres) moved to the images of the circle
    centres, with the board homography fitted to them (twice: the first fit is to the biased centroids) and the
    radius measured as the dark area inside each circle's share of the image."""
    _, pts = board_points_m(spec)
    xy = pts[:, :2]
    h, _ = cv2.findHomography(xy, uv, 0)
    radius = _circle_radius_m(grey, uv, xy, h) if h is not None else None
    if radius is None:
        return uv
    corrected = uv
    for _ in range(2):
        shift = np.array([eccentricity_px(h @ np.array([[1, 0, x], [0, 1, y], [0, 0, 1.0]]), radius) for x, y in xy])
        corrected = uv - shift
        h, _ = cv2.findHomography(xy, corrected, 0)
        if h is None:
            return uv
    return corrected


def _circle_radius_m(grey: np.ndarray, uv: np.ndarray, xy: np.ndarray, h: np.ndarray) -> float | None:
    """The circles' radius in board units: median over circles of the area darker than the mid level between the
    circle and its surround (the 2nd and 98th percentiles: noise moves both alike), within half the distance to the
    nearest other circle, divided by the homography's area scale there. None when no circle can be measured."""
    dist = np.linalg.norm(uv[:, None] - uv[None], axis=2)
    np.fill_diagonal(dist, np.inf)
    radii = []
    for (u, v), (x, y), near in zip(uv, xy, dist.min(axis=1)):
        r = 0.5 * near
        u0, u1 = int(max(math.floor(u - r), 0)), int(min(math.ceil(u + r) + 1, grey.shape[1]))
        v0, v1 = int(max(math.floor(v - r), 0)), int(min(math.ceil(v + r) + 1, grey.shape[0]))
        vv, uu = np.mgrid[v0:v1, u0:u1]
        inside = (uu - u) ** 2 + (vv - v) ** 2 <= r * r
        vals = grey[v0:v1, u0:u1][inside].astype(float)
        if vals.size < 20:
            continue
        lo, hi = np.percentile(vals, [2, 98])
        if hi - lo < 10:
            continue
        q = h @ np.array([x, y, 1.0])
        scale = abs(np.linalg.det(h)) / abs(q[2]) ** 3  # px^2 per board unit^2 at the circle
        radii.append(math.sqrt(np.count_nonzero(vals < (lo + hi) / 2) / (math.pi * scale)))
    return float(np.median(radii)) if radii else None
