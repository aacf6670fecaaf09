"""The ArUco marker beside each disc: decoding, the homography image_from_plate from its four corners, the
rigid plate pose (planar PnP) that decides between the two plate normals a disc ellipse allows, and the
marker's black and white levels that the disc's contrast must match."""

from __future__ import annotations

import cv2
import numpy as np

from ..camera.model import CameraModel
from ..testfield.plates import PlateLayout
from .settings import DetectSettings


def marker_corners_plate_m(layout: PlateLayout) -> np.ndarray:
    """(4, 2) plate (a, b) in m of the marker's outer corners in ArUco's order: top-left, top-right,
    bottom-right, bottom-left of the marker as printed (row 0 of `marker_texture` at the top, +b)."""
    (ca, cb), s = layout.marker_centre_m, layout.marker_side_m / 2
    return np.array([[ca - s, cb + s], [ca + s, cb + s], [ca + s, cb - s], [ca - s, cb - s]])


def homography_image_from_plate(corners_px: np.ndarray, layout: PlateLayout) -> np.ndarray:
    """(3, 3) image_from_plate (plate metres → pixels) from the 4 marker corners (4, 2) in pixels (DLT)."""
    src = marker_corners_plate_m(layout)
    a = []
    for (x, y), (u, v) in zip(src, np.asarray(corners_px, dtype=float)):
        a.append([x, y, 1, 0, 0, 0, -u * x, -u * y, -u])
        a.append([0, 0, 0, x, y, 1, -v * x, -v * y, -v])
    _, _, vt = np.linalg.svd(np.asarray(a))
    h = vt[-1].reshape(3, 3)
    return h / h[2, 2]


def leave_one_out_discs(corners_px: np.ndarray, layout: PlateLayout) -> list[tuple[np.ndarray, np.ndarray]]:
    """The disc ellipse (centre (2,), M (2, 2)) predicted from each three of the four marker corners (4, 2) by the
    affine map they fix, one per corner left out. A nearer plate reaching into the white quiet ring can merge with
    the marker's black border and move one corner by 2.5-4.7 px (paper cases 6-9), which moves the homography's
    disc by 7-9 px; the three good corners still predict it (an affine map over a marker is within a few hundredths
    of a pixel of the perspective one at these scales)."""
    plate = marker_corners_plate_m(layout)
    out = []
    for drop in range(4):
        keep = [i for i in range(4) if i != drop]
        src = np.column_stack([plate[keep], np.ones(3)])
        affine = np.linalg.solve(src, np.asarray(corners_px, dtype=float)[keep]).T  # (2, 3): image = A [a, b, 1]
        out.append((affine[:, 2].copy(), sym_sqrt(affine[:, :2] @ affine[:, :2].T) * layout.disc_radius_m))
    return out


def sym_sqrt(a: np.ndarray) -> np.ndarray:
    """The symmetric positive square root of a (2, 2) positive-definite matrix: the ellipse {c + M n : |n| = 1} that
    an affine map L sends the unit circle to has M = sqrt(L L^T)."""
    w, v = np.linalg.eigh(a)
    return v @ np.diag(np.sqrt(np.maximum(w, 0.0))) @ v.T


def apply_h(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(N, 2) points mapped by a (3, 3) homography."""
    p = np.column_stack([pts, np.ones(len(pts))]) @ h.T
    return p[:, :2] / p[:, 2:]


def pose_homography(
    corners_px: np.ndarray, layout: PlateLayout, k_matrix: np.ndarray
) -> tuple[np.ndarray, bool] | None:
    """(3, 3) image_from_plate = K [r1 r2 t] of the rigid plate pose that best fits the 4 marker corners
    (planar PnP, IPPE; of its two solutions the one with the smaller reprojection error), corners in ideal
    pixels of the pinhole camera k_matrix (3, 3). None on failure.

    Returns (H, decisive): decisive when the other IPPE solution fits clearly worse (error > 3x + 0.01 px).
    Used only to choose between the two plate normals that the fitted disc ellipse allows (`circle_normals`):
    the marker's own tilt estimate is too noisy to correct with (a free 8-dof homography of a small marker moved
    the correction of a fronto-parallel plate by 0.02 px, docs/detect.md). Under weak perspective a plane and
    its mirror about the line of sight image alike, so for small markers the choice is not decisive (case 1 of
    the paper config, 47-px markers: errors 0.012 vs 0.022 px, and the better one was the wrong, 50° pose).
    """
    obj = np.column_stack([marker_corners_plate_m(layout), np.zeros(4)])
    try:
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(
            obj, np.asarray(corners_px, dtype=np.float64).reshape(4, 1, 2), k_matrix, None,
            flags=cv2.SOLVEPNP_IPPE,
        )  # fmt: skip
    except cv2.error:
        return None
    if not n:
        return None
    errs = np.asarray(errs, dtype=float).ravel()
    best = int(np.argmin(errs))
    other = np.delete(errs, best)
    decisive = bool(len(other) == 0 or other.min() > 3.0 * errs[best] + 0.01)
    r, _ = cv2.Rodrigues(rvecs[best])
    h = k_matrix @ np.column_stack([r[:, 0], r[:, 1], np.asarray(tvecs[best]).ravel()])
    return h / h[2, 2], decisive


def _sample_bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    from scipy.ndimage import map_coordinates

    return map_coordinates(image, [uv[:, 1], uv[:, 0]], order=1, mode="nearest")


def marker_levels(
    image: np.ndarray, image_from_plate: np.ndarray, layout: PlateLayout, camera: CameraModel | None = None
) -> tuple[float, float]:
    """(black, white) linear levels of a marker: medians at the centres of its black border modules and of
    its white quiet-zone modules. The disc's contrast must match (same paint, same plate). image_from_plate maps
    to ideal pixels of `camera` when one is given (distorted), else to the image's pixels."""
    t = layout.texture_modules
    q = layout.quiet_zone_modules
    idx = np.arange(t)
    rr, cc = np.meshgrid(idx, idx, indexing="ij")
    ring_white = (rr < q) | (rr >= t - q) | (cc < q) | (cc >= t - q)
    ring_black = ~ring_white & ((rr == q) | (rr == t - q - 1) | (cc == q) | (cc == t - q - 1))
    a = layout.quiet_min_m[0] + (cc + 0.5) * layout.module_m
    b = layout.quiet_max_m[1] - (rr + 0.5) * layout.module_m
    pts = np.column_stack([a.ravel(), b.ravel()])
    uv = apply_h(image_from_plate, pts)
    if camera is not None:
        uv = camera.pixel_from_ideal_pixel(uv)
    vals = _sample_bilinear(image, uv).reshape(t, t)
    return float(np.median(vals[ring_black])), float(np.median(vals[ring_white]))


def aruco_detector(layout: PlateLayout, shape: tuple[int, int], settings: DetectSettings):
    params = cv2.aruco.DetectorParameters()
    # OpenCV measures perimeters relative to the larger image side; its default 0.03 would reject the small
    # markers of a large image (47 px in 11700 px) — set it from the smallest marker we want instead
    params.minMarkerPerimeterRate = max(1e-4, 4.0 * settings.min_marker_side_px / max(shape))
    params.maxMarkerPerimeterRate = 4.0
    if settings.corner_refine == "subpix":
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, layout.marker_dictionary))
    return cv2.aruco.ArucoDetector(dictionary, params)


# Black margin around the image for ArUco: its adaptive threshold and contour search treat the image border
# differently from the interior. Unpadded, a marker whose white quiet ring came within ~7 px of the border was
# missed (synthetic plates; on configs/modern_camera.yaml 3 of 6 markers at the bottom edge), while others, cut
# by up to 4 px, decoded. On a black margin wider than the largest threshold window (23 px) a marker decodes
# exactly when its square (black border included) is inside the image, whatever is left of its quiet ring
# (tests/test_detect.py), which is the rule testfield/visibility.py predicts with.
ARUCO_PAD_PX = 32


def decode_markers(u8: np.ndarray, layout: PlateLayout, settings: DetectSettings) -> tuple[list[np.ndarray], list[int]]:
    """ArUco markers in an 8-bit image (H, W) whose black is 0: (corners (4, 2) each, in the image's pixels, ids)."""
    padded = cv2.copyMakeBorder(u8, *(ARUCO_PAD_PX,) * 4, cv2.BORDER_CONSTANT, value=0)
    corners, ids, _ = aruco_detector(layout, padded.shape, settings).detectMarkers(padded)
    ids = [] if ids is None else [int(i) for i in np.asarray(ids).ravel()]
    return [np.asarray(c, dtype=float).reshape(4, 2) - ARUCO_PAD_PX for c in corners], ids
