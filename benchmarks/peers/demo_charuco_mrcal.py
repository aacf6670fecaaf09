"""mrcal against OpenCV on the real ChArUco photos: the same detections, two calibrations.

    .venv/bin/python benchmarks/peers/demo_charuco_mrcal.py [--images DIR] [--keep DIR] [--lensmodel LENSMODEL_OPENCV5]

Detects the ChArUco corners of ../shared/real/charuco_monitor/ (9 views, 1280 x 720, board 18 x 9 squares of
0.020 m, markers 0.015 m, DICT_4X4_250) with the venv's OpenCV, calibrates them with cv2.calibrateCamera (5
coefficients, no flags) and, in a separate /usr/bin/python3 process, with mrcal (benchmarks/peers/mrcal_calibrate.py,
JSON in and out), and prints fx, fy, cx, cy [px], the RMS reprojection error [px] and mrcal's projection uncertainty
[px] at 0.5 m: at the image centre, the image corner and the detection nearest to it. Without mrcal for
/usr/bin/python3 it says how to get it (`bash scripts/setup_peers.sh`) and exits 0 with a "skipped" line.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from mrcal_client import REPO, SYSTEM_PYTHON, calibrate_mrcal, mrcal_available

IMAGES = REPO.parent / "shared" / "real" / "charuco_monitor"

SQUARES = (18, 9)  # ChArUco squares (x, y): inner corners 17 x 8
SQUARE_M, MARKER_M = 0.020, 0.015
GRID_W, GRID_H = SQUARES[0] - 1, SQUARES[1] - 1
UNCERTAINTY_DISTANCE_M = 0.5


def make_board() -> cv2.aruco.CharucoBoard:
    """The ChArUco board of the photos; checks that corner id k lies on the grid point (k % 17, k // 17)."""
    board = cv2.aruco.CharucoBoard(
        SQUARES, SQUARE_M, MARKER_M, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_250)
    )
    corners = board.getChessboardCorners()
    k = np.arange(len(corners))
    grid = np.stack([(k % GRID_W) * SQUARE_M, (k // GRID_W) * SQUARE_M, np.zeros(len(k))], axis=1)
    # OpenCV puts the board origin at the outer corner, so the first inner corner sits at (square, square): the
    # grid differs from getChessboardCorners() by that constant shift, which only moves each view's board pose.
    offset = corners - grid
    if len(corners) != GRID_W * GRID_H or np.ptp(offset, axis=0).max() > 1e-6:
        raise RuntimeError("ChArUco corner ids are not the row-major 17 x 8 grid this demo assumes")
    return board


def detect(board: cv2.aruco.CharucoBoard, image_dir: Path) -> tuple[list[dict], tuple[int, int]]:
    """ChArUco corners per image: [{name, ids, uv_px}] (uv in px, OpenCV's pixel-centre convention) and (w, h)."""
    detector = cv2.aruco.CharucoDetector(board)
    views, size = [], None
    for path in sorted(image_dir.glob("*.jpg")):
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            continue
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        elif size != (gray.shape[1], gray.shape[0]):
            raise RuntimeError(f"{path.name}: {gray.shape[1]} x {gray.shape[0]}, the others {size[0]} x {size[1]}")
        corners, ids, _, _ = detector.detectBoard(gray)
        # calibrateCamera needs >= 4 points per view, mrcal's PnP seeding a few more: keep views with >= 6.
        if ids is None or len(ids) < 6:
            print(f"  {path.name}: {0 if ids is None else len(ids)} corners, not used")
            continue
        views.append(
            {
                "name": path.name,
                "ids": [int(i) for i in ids.ravel()],
                "uv_px": [[float(u), float(v)] for u, v in corners.reshape(-1, 2)],
            }
        )
    if size is None:
        raise RuntimeError(f"no readable .jpg in {image_dir}")
    return views, size


def calibrate_opencv(board: cv2.aruco.CharucoBoard, views: list[dict], size: tuple[int, int]) -> dict:
    """cv2.calibrateCamera, 5 coefficients, no flags, on the same detections; fx fy cx cy [px], dist, RMS [px]
    (OpenCV's return value: sqrt of the mean squared per-point reprojection error)."""
    corners = board.getChessboardCorners().astype(np.float32)
    obj = [corners[np.array(v["ids"])] for v in views]
    img = [np.array(v["uv_px"], dtype=np.float32) for v in views]
    t0 = time.perf_counter()
    rms, K, dist, _, _ = cv2.calibrateCamera(obj, img, size, None, None)
    return {
        "fx": K[0, 0],
        "fy": K[1, 1],
        "cx": K[0, 2],
        "cy": K[1, 2],
        "dist": dist.ravel().tolist(),
        "rms_reprojection_px": rms,
        "seconds": time.perf_counter() - t0,
    }


def main() -> int:
    """Detect, calibrate both ways, print the comparison; exit 0 (also when mrcal is missing: skipped)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--images", type=Path, default=IMAGES, help="folder of ChArUco photos (default: %(default)s)")
    ap.add_argument("--keep", type=Path, help="keep the runner's IN/OUT JSON files here (default: a temp folder)")
    ap.add_argument("--lensmodel", default="LENSMODEL_OPENCV5", help="mrcal lens model (default: %(default)s)")
    args = ap.parse_args()

    if not mrcal_available():
        print(f"mrcal is not importable by {SYSTEM_PYTHON}; get it with:  bash scripts/setup_peers.sh")
        print("skipped: demo_charuco_mrcal (no mrcal)")
        return 0

    board = make_board()
    views, (w, h) = detect(board, args.images)
    print(f"detections: {len(views)} views, {sum(len(v['ids']) for v in views)} corners, {w} x {h} px")
    ocv = calibrate_opencv(board, views, (w, h))

    # Where to ask for mrcal's projection uncertainty (pixel centres at integer coordinates, as both tools): the
    # image centre, the top-left image corner, and the detected corner nearest to it (the edge of the data: the
    # boards stop ~240 px short of the image corners, and a 5-coefficient fit may not reach beyond).
    uv_all = np.concatenate([np.array(v["uv_px"]) for v in views])
    data_corner = uv_all[np.argmin(np.hypot(uv_all[:, 0], uv_all[:, 1]))]
    at = [[(w - 1) / 2, (h - 1) / 2], [0.0, 0.0], [round(float(data_corner[0]), 1), round(float(data_corner[1]), 1)]]
    problem = {
        "image_width": w,
        "image_height": h,
        "lensmodel": args.lensmodel,
        "board": {"width": GRID_W, "height": GRID_H, "spacing": SQUARE_M},
        "views": views,
        "uncertainty_at": {"uv_px": at, "distance": UNCERTAINTY_DISTANCE_M},
    }
    # Twice: mrcal as its CLI runs by default (outlier rejection, light regularization), and plain (neither), which
    # solves OpenCV's exact problem: the plain column checks the conventions, the default one shows mrcal's choices.
    plain = dict(problem, outlier_rejection=False, regularization=False)
    with tempfile.TemporaryDirectory() as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        mrc = calibrate_mrcal(problem, work, "mrcal")
        mrp = calibrate_mrcal(plain, work, "mrcal_plain")

    unc = mrc["projection_uncertainty_px"]
    sig = mrc["intrinsics_sigma"]
    print(f"\nmrcal {mrc['mrcal_version']}, {mrc['lensmodel']}; OpenCV {cv2.__version__} calibrateCamera (5 coeff.)")
    print("mrcal: default = outlier rejection + regularization (mrcal's CLI defaults); plain = neither, as OpenCV")
    print(f"{'':24s}{'OpenCV':>10s}{'mrcal':>10s}{'mrcal-OCV':>11s}{'1-sigma':>9s}{'plain':>10s}{'plain-OCV':>11s}")
    for key in ("fx", "fy", "cx", "cy"):
        print(
            f"{key + ' [px]':24s}{ocv[key]:10.2f}{mrc[key]:10.2f}{mrc[key] - ocv[key]:11.2f}{sig[key]:9.2f}"
            f"{mrp[key]:10.3f}{mrp[key] - ocv[key]:11.3f}"
        )
    key = "rms_reprojection_px"
    print(
        f"{'RMS reprojection [px]':24s}{ocv[key]:10.3f}{mrc[key]:10.3f}{mrc[key] - ocv[key]:11.3f}{'':9s}"
        f"{mrp[key]:10.3f}{mrp[key] - ocv[key]:11.3f}"
    )
    print(
        f"{'points used':24s}{sum(len(v['ids']) for v in views):10d}{mrc['n_points_used']:10d}{'':20s}"
        f"{mrp['n_points_used']:10d}"
    )
    print(f"{'dist OpenCV':24s}" + " ".join(f"{d:+.4f}" for d in ocv["dist"]))
    print(f"{'dist mrcal':24s}" + " ".join(f"{d:+.4f}" for d in mrc["dist"]))
    print(
        f"\nmrcal projection uncertainty at {unc['distance']} m, observed-pixel sigma "
        f"{mrc['observed_pixel_uncertainty_px']:.3f} px ({mrc['observed_pixel_uncertainty_source']}):"
    )
    labels = ("image centre", "image corner", "data corner")
    for label, uv, worst, rms in zip(labels, unc["uv_px"], unc["worst"], unc["rms"]):
        where = f"  {label:13s} ({uv[0]:6.1f}, {uv[1]:6.1f}) px: "
        if worst is None:
            print(where + f"n/a: the fitted {mrc['lensmodel']} has no ray here (it folds over beyond the data)")
        else:
            print(where + f"worst direction {worst:.3f} px, RMS {rms:.3f} px")
    print(
        f"\nmrcal: {mrc['n_points_used']} points used, {mrc['n_outliers']} rejected as outliers, "
        f"{mrc['n_missing']} undetected; solve {mrc['solve_seconds']:.2f} s, whole process "
        f"{mrc['process_seconds']:.2f} s; OpenCV {ocv['seconds']:.2f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
