"""Detect stage: find, identify and locate every target plate in an image at sub-pixel precision.

Pure core (no files): `load_image` is the only reader; `detect_image` works from the pixels alone (no truth, no
exterior orientation), knowing only the plate design (`targets.PlateLayout`) and how many target ids exist.
Thin wrapper `main` reads a run folder's renders and writes detections.csv per exposure plus a precision report.

Per image (docs/detect.md gives the measured reasons for each choice):
1. tone-map the linear image to 8 bit (ArUco needs 8-bit single channel) and run cv2.aruco (DICT of the
   layout) → ids and the 4 outer marker corners;
2. homography `image_from_plate` from those corners to their plate coordinates (metres, a along +X, b along +Z
   from the disc centre) → the predicted disc ellipse;
3. least-squares fit on the *linear* float image of an edge-blurred ellipse (centre, shape, background,
   contrast, edge width) over an annulus of pixels around the predicted edge: the ML estimator under Gaussian
   noise, which reaches the Cramér–Rao bound (a windowed centroid does not: its interior and background pixels
   add variance); covariance sigma^2 (J^T J)^-1 from the fit;
4. eccentricity: the image of the circle's centre is the pole of the plate's vanishing line with respect to
   the fitted ellipse (projective geometry, exact); the vanishing line comes from the marker homography and
   the correction is zero when the plate is parallel to the image plane;
5. rejection tests, each with its reason recorded: id outside the test object, duplicate id, window outside
   the image, failed fit, contrast unlike the marker's, radius or centre unlike the prediction, residual
   above the noise (overall or in any angular sector: an occluder or a partial disc).

Pixels: OpenCV convention (centres at integers, u right, v down), as the render stage's truth.csv.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.special import ndtr

from .errors import PipelineError
from .targets import PlateLayout

IMAGE_SUFFIXES = (".exr", ".png", ".tif", ".tiff", ".jpg", ".jpeg")
DETECTION_COLUMNS = (
    "target_id", "u_px", "v_px", "sigma_u_px", "sigma_v_px", "cov_uv_px2", "x_mm", "z_mm",
    "radius_px", "axis_ratio", "edge_width_px", "contrast", "background", "residual_rms", "residual_snr",
    "max_sector_rms", "anisotropy_px", "anisotropy_snr", "pose_decisive", "ecc_u_px", "ecc_v_px", "n_pixels",
)  # fmt: skip


REJECTION_COLUMNS = ("target_id", "u_px", "v_px", "reason")


class DetectError(PipelineError):
    """An image or run folder the detect stage cannot work on."""


# ------------------------------------------------------------------------------------------------ images


def load_image(path: str | Path) -> np.ndarray:
    """(H, W) float32 linear image from EXR (float, any channels) or PNG / TIFF / JPEG (8 / 16 bit or float).

    Integer images are scaled to [0, 1] by their type's maximum; colour images are averaged with Rec. 709
    weights. Values are taken as linear: the detector's centre is insensitive to a monotone tone curve in the
    normal case (the edge profile stays symmetric), so an sRGB preview still measures, with a larger residual.
    Raises DetectError (expected / found / fix) for a missing, empty, corrupt or unsupported file.
    """
    path = Path(path)
    if not path.is_file():
        raise DetectError(f"{path}: expected an image file, found nothing there; fix: check the path or render first")
    suffix = path.suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise DetectError(
            f"{path}: expected an image with suffix {', '.join(IMAGE_SUFFIXES)}, found {suffix or 'no suffix'!r}; "
            "fix: convert the image to EXR, PNG, TIFF or JPEG"
        )
    if path.stat().st_size == 0:
        raise DetectError(f"{path}: expected image data, found an empty file (0 bytes); fix: re-render or re-copy it")
    if suffix == ".exr":
        image = _read_exr(path)
    else:
        import cv2

        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.size == 0:
            raise DetectError(
                f"{path}: expected a readable {suffix[1:].upper()} image, found data OpenCV cannot decode "
                "(corrupt or truncated?); fix: re-render or re-copy it"
            )
        image = _to_gray(raw, bgr=True)
    if image.ndim != 2 or min(image.shape) < 8:
        raise DetectError(f"{path}: expected an image of at least 8 x 8 pixels, found shape {image.shape}")
    if not np.isfinite(image).all():
        bad = int((~np.isfinite(image)).sum())
        raise DetectError(f"{path}: expected finite pixel values, found {bad} NaN/Inf pixels; fix: re-render it")
    return image


def _read_exr(path: Path) -> np.ndarray:
    import OpenEXR

    try:
        with OpenEXR.File(str(path)) as f:
            channels = {name: np.asarray(ch.pixels) for name, ch in f.channels().items()}
    except (RuntimeError, OSError, ValueError, TypeError) as exc:  # what OpenEXR raises for corrupt data
        raise DetectError(
            f"{path}: expected a readable OpenEXR image, found {type(exc).__name__}: {exc}; "
            "fix: re-render it (the file is corrupt or truncated)"
        ) from None
    for key in ("Y", "L", "RGB", "RGBA"):
        if key in channels:
            return _to_gray(channels[key], bgr=False)
    if all(k in channels for k in "RGB"):
        return _to_gray(np.stack([channels[k] for k in "RGB"], axis=-1), bgr=False)
    if len(channels) == 1:
        return _to_gray(next(iter(channels.values())), bgr=False)
    raise DetectError(
        f"{path}: expected a luminance 'Y' or 'R','G','B' channels, found {sorted(channels)}; "
        "fix: write the image with a Y or RGB layer"
    )


def _to_gray(raw: np.ndarray, bgr: bool) -> np.ndarray:
    scale = 1.0
    if np.issubdtype(raw.dtype, np.integer):
        scale = 1.0 / float(np.iinfo(raw.dtype).max)
    img = raw.astype(np.float32) * np.float32(scale)
    if img.ndim == 3:
        img = img[..., :3]  # drop alpha
        w = np.array([0.0722, 0.7152, 0.2126] if bgr else [0.2126, 0.7152, 0.0722], dtype=np.float32)
        img = img @ w[: img.shape[-1]] / w[: img.shape[-1]].sum()
    return np.ascontiguousarray(img, dtype=np.float32)


def tone_map_u8(image: np.ndarray) -> tuple[np.ndarray, float, float]:
    """(H, W) uint8 copy for ArUco: black level at the median (target images are mostly black background, so
    the median is the background level and its noise is clipped symmetrically), white at the 90th percentile of
    the bright pixels (robust to hot pixels and to images that are mostly background, as ROI renders).
    Returns (u8, black, white) in the image's units."""
    sub = image[::4, ::4] if image.size > 4_000_000 else image
    black = float(np.median(sub))
    top = float(np.percentile(sub, 99.99))
    bright = sub[sub > black + 0.25 * (top - black)]
    white = float(np.percentile(bright, 90.0)) if bright.size else top
    if not white > black:
        white = black + 1.0
    scaled = (image - black) * (255.0 / (white - black))
    return np.clip(scaled + 0.5, 0, 255).astype(np.uint8), black, white


# ------------------------------------------------------------------------------------------------ settings


@dataclass(frozen=True)
class DetectSettings:
    """Detector tuning; defaults are the measured choices of docs/detect.md.

    min_marker_side_px: the smallest marker (black square, border included) to look for; sets ArUco's
    minMarkerPerimeterRate, whose default (0.03 of the image size) would reject the 47-px markers of an
    11700-px image. annulus_px: half width of the pixel band fitted around the predicted disc edge (grown to
    3.5 edge widths for blurred images). The rejection thresholds are relative to the image's own noise and to
    the marker's contrast, so they hold for any exposure level.
    """

    min_marker_side_px: float = 16.0
    annulus_px: float = 4.0
    reselect_px: float = 1.5  # refit on a band placed on the fitted edge when it lies this far (px) from the predicted
    corner_refine: str = "subpix"  # ArUco corner refinement: "subpix" or "none"
    max_radius_error: float = 0.10  # |fitted / predicted radius - 1|
    max_centre_shift: float = 0.15  # |fitted - predicted centre| in units of the predicted radius (plus 1.5 px)
    contrast_range: tuple[float, float] = (0.7, 1.4)  # disc contrast / marker contrast
    max_residual_ratio: float = 2.5  # fit residual RMS / the image's median fit residual ...
    residual_floor: float = 0.03  # ... or this fraction of the contrast, whichever is larger (model error)
    max_sector_ratio: float = 3.0  # the same for the worst of 16 angular sectors (occlusion, partial disc)
    sectors: int = 16
    eccentricity_tolerance_px: float = 0.001  # a tilt whose correction would be below this is not corrected
    weighted: bool = True  # refit with each pixel weighted by its noise variance, estimated from the residuals


# ------------------------------------------------------------------------------------------------ geometry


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


def apply_h(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(N, 2) points mapped by a (3, 3) homography."""
    p = np.column_stack([pts, np.ones(len(pts))]) @ h.T
    return p[:, :2] / p[:, 2:]


def circle_image_conic(image_from_plate: np.ndarray, radius_m: float) -> np.ndarray:
    """(3, 3) image conic (x^T C x = 0, homogeneous pixels) of the plate circle of radius_m about (0, 0)."""
    c_plate = np.diag([1.0, 1.0, -(radius_m**2)])
    hinv = np.linalg.inv(image_from_plate)
    return hinv.T @ c_plate @ hinv


def ellipse_from_conic(conic: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre (2,) and symmetric positive-definite M (2, 2) with ellipse = {centre + M n : |n| = 1}."""
    a = conic[:2, :2]
    centre = -np.linalg.solve(a, conic[:2, 2])
    k = -(conic[2, 2] + conic[:2, 2] @ centre)  # (x - c)^T A (x - c) = k
    q = a / k  # (x - c)^T Q (x - c) = 1, Q = M^-2
    w, v = np.linalg.eigh(q)
    if w.min() <= 0:
        raise ValueError("not an ellipse")
    m = v @ np.diag(1.0 / np.sqrt(w)) @ v.T
    return centre, m


def conic_from_ellipse(centre: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(3, 3) conic of {centre + M n : |n| = 1}."""
    n = np.linalg.inv(m)
    q = n.T @ n
    t = np.eye(3)
    t[:2, 2] = -centre
    c = np.zeros((3, 3))
    c[:2, :2] = q
    c[2, 2] = -1.0
    return t.T @ c @ t


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole interior orientation in pixels: principal distance c_px and principal point (cx_px, cy_px)
    (OpenCV pixels). Camera calibration, not exterior orientation: a metric camera knows it."""

    c_px: float
    cx_px: float
    cy_px: float

    @property
    def k(self) -> np.ndarray:
        return np.array([[self.c_px, 0.0, self.cx_px], [0.0, self.c_px, self.cy_px], [0.0, 0.0, 1.0]])

    @classmethod
    def of(cls, camera, film) -> Intrinsics:
        """From a CameraConfig and the render stage's FilmGeometry (pitch and principal point in pixels)."""
        return cls(camera.principal_distance_mm / film.pitch_mm, film.cx_px, film.cy_px)


def pose_homography(
    corners_px: np.ndarray, layout: PlateLayout, intrinsics: Intrinsics
) -> tuple[np.ndarray, bool] | None:
    """(3, 3) image_from_plate = K [r1 r2 t] of the rigid plate pose that best fits the 4 marker corners
    (planar PnP, IPPE; of its two solutions the one with the smaller reprojection error). None on failure.

    Returns (H, decisive): decisive when the other IPPE solution fits clearly worse (error > 3x + 0.01 px).
    Used only to choose between the two plate normals that the fitted disc ellipse allows (`circle_normals`):
    the marker's own tilt estimate is too noisy to correct with (a free 8-dof homography of a small marker moved
    the correction of a fronto-parallel plate by 0.02 px, docs/detect.md). Under weak perspective a plane and
    its mirror about the line of sight image alike, so for small markers the choice is not decisive (case 1 of
    the paper config, 47-px markers: errors 0.012 vs 0.022 px, and the better one was the wrong, 50° pose).
    """
    import cv2

    obj = np.column_stack([marker_corners_plate_m(layout), np.zeros(4)])
    try:
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(
            obj, np.asarray(corners_px, dtype=np.float64).reshape(4, 1, 2), intrinsics.k, None,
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
    h = intrinsics.k @ np.column_stack([r[:, 0], r[:, 1], np.asarray(tvecs[best]).ravel()])
    return h / h[2, 2], decisive


def circle_normals(conic: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """(2, 3) the two unit normals (OpenCV camera frame) of planes whose sections of the cone through the image
    conic (3, 3) are circles: n = a e1 ± b e3 from the eigen-decomposition l1 >= l2 > 0 > l3 of K^T C K, with
    a = sqrt((l1 - l2) / (l1 - l3)), b = sqrt((l2 - l3) / (l1 - l3)). Checked against known poses in tests."""
    k = intrinsics.k
    q = k.T @ conic @ k
    w, vec = np.linalg.eigh(q)
    if (w > 0).sum() == 1:
        w = -w
    order = np.argsort(w)[::-1]
    w, vec = w[order], vec[:, order]
    l1, l2, l3 = w
    a = math.sqrt(max(l1 - l2, 0.0) / (l1 - l3))
    b = math.sqrt(max(l2 - l3, 0.0) / (l1 - l3))
    return np.array([a * vec[:, 0] + b * vec[:, 2], a * vec[:, 0] - b * vec[:, 2]])


def centre_from_normal(conic: np.ndarray, intrinsics: Intrinsics, normal: np.ndarray) -> np.ndarray:
    """(2,) image of a circle's centre: the pole, w.r.t. its image conic, of the vanishing line K^-T n of its
    plane (a circle's centre is the pole of the line at infinity; projection keeps poles and polars)."""
    line = np.linalg.inv(intrinsics.k).T @ normal
    p = np.linalg.solve(conic, line)
    return p[:2] / p[2]


def eccentricity_px(image_from_plate: np.ndarray, radius_m: float) -> np.ndarray:
    """(2,) centre of the image ellipse of the plate circle minus the image of the circle's centre: what a
    fitted ellipse centre must be corrected by. Zero when the plate is parallel to the image plane."""
    centre, _ = ellipse_from_conic(circle_image_conic(image_from_plate, radius_m))
    return centre - apply_h(image_from_plate, np.zeros((1, 2)))[0]


def projected_circle_centre(conic: np.ndarray, image_from_plate: np.ndarray) -> np.ndarray:
    """(2,) image of the centre of a plate circle whose image is `conic`: the pole of the plate's vanishing
    line l = H^-T (0, 0, 1) with respect to the conic (a circle's centre is the pole of the line at infinity,
    and poles and polars are preserved by projection)."""
    line = np.linalg.inv(image_from_plate).T @ np.array([0.0, 0.0, 1.0])
    p = np.linalg.solve(conic, line)
    return p[:2] / p[2]


# ------------------------------------------------------------------------------------------------ disc fit


def _edge_geometry(params: np.ndarray, u: np.ndarray, v: np.ndarray):
    """Signed distance d (N,) px to the ellipse {c + M n : |n| = 1} (negative inside), polar angle (N,) of
    the normalised coordinate, and the |components| (N,), (N,) of the unit edge normal. With y = M^-1 (x - c),
    s = |y|: d = (s - 1) / |grad_x s|, second order in d/rho and exact for a circle (d = r - rho)."""
    cu, cv, m11, m12, m22 = params[:5]
    det = m11 * m22 - m12 * m12
    n11, n12, n22 = m22 / det, -m12 / det, m11 / det
    du, dv = u - cu, v - cv
    y1, y2 = n11 * du + n12 * dv, n12 * du + n22 * dv
    s = np.sqrt(y1 * y1 + y2 * y2) + 1e-12
    g1, g2 = (n11 * y1 + n12 * y2) / s, (n12 * y1 + n22 * y2) / s
    g = np.sqrt(g1 * g1 + g2 * g2)
    return (s - 1.0) / g, np.arctan2(y2, y1), np.abs(g1) / g, np.abs(g2) / g


def edge_distance_px(params: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance (N,) in px of pixels to the ellipse (negative inside) and the polar angle (N,).
    params = (cu, cv, m11, m12, m22, ...)."""
    d, ang, _, _ = _edge_geometry(params, u, v)
    return d, ang


def _g_terms(x: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(g2, dg2/dx, dg2/dsigma) at x: g2 = ((x^2 + sigma^2) Phi(-z) - sigma x phi(z)) / 2 is the second
    antiderivative in x of Phi(-x / sigma), dg2/dx = x Phi(-z) - sigma phi(z) the first, dg2/dsigma =
    sigma Phi(-z); z = x / sigma, one Phi and one phi shared."""
    z = x / sigma
    cdf = ndtr(-z)
    sphi = sigma * np.exp(-0.5 * z * z) / math.sqrt(2 * math.pi)
    return 0.5 * ((x * x + sigma * sigma) * cdf - x * sphi), x * cdf - sphi, sigma * cdf


def _profile_terms(d: np.ndarray, nx: np.ndarray, ny: np.ndarray, sigma: float, derivatives: bool):
    """pixel_edge_profile P (N,) and, with `derivatives`, (dP/dd, dP/dnx, dP/dny, dP/dsigma), each (N,)."""
    a = np.maximum(nx, 1e-4)
    b = np.maximum(ny, 1e-4)
    ha, hb = 0.5 * a, 0.5 * b
    # the four corners of the divided difference in one (4, N) pass: at a few hundred pixels per disc, numpy's
    # per-call overhead and not the arithmetic is the cost
    x = d + np.stack([ha + hb, ha - hb, hb - ha, -ha - hb])
    g, dg, sg = _g_terms(x, sigma)
    ab = a * b
    prof = (g[0] - g[1] - g[2] + g[3]) / ab
    if not derivatives:
        return prof, None
    p_d = (dg[0] - dg[1] - dg[2] + dg[3]) / ab
    # the clamp at 1e-4 (an edge along a pixel axis) makes P flat in that component there
    p_a = np.where(nx > 1e-4, 0.5 * (dg[0] - dg[1] + dg[2] - dg[3]) / ab - prof / a, 0.0)
    p_b = np.where(ny > 1e-4, 0.5 * (dg[0] + dg[1] - dg[2] - dg[3]) / ab - prof / b, 0.0)
    p_s = (sg[0] - sg[1] - sg[2] + sg[3]) / ab
    return prof, (p_d, p_a, p_b, p_s)


def pixel_edge_profile(d: np.ndarray, nx: np.ndarray, ny: np.ndarray, sigma: float) -> np.ndarray:
    """Fraction (N,) of a unit pixel, blurred by a Gaussian of `sigma` px, that lies inside a straight edge at
    signed distance d from the pixel centre with unit normal (nx, ny): exact pixel-area integral of the
    blurred step. The square's projection on the normal is the sum of two uniforms of widths |nx| and |ny|,
    so the result is a second divided difference of g2 (`_g_terms`). Why exact and not Phi(-d / w): the Gaussian
    stand-in for box ⊗ blur depends on the edge's angle to the pixel grid and left a 0.002 px centre error."""
    return _profile_terms(d, nx, ny, sigma, derivatives=False)[0]


def disc_model(params: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Pixel values (N,) of a disc of contrast `a` on background `b` whose edge is blurred by a Gaussian of
    sigma `w` px and integrated over each pixel's area (straight-edge approximation of the curved rim, error
    of order 1 / (24 rho) in the radius, none in the centre). params (8,) = (cu, cv, m11, m12, m22, b, a, w)."""
    d, _, nx, ny = _edge_geometry(params, u, v)
    sigma = math.sqrt(params[7] * params[7] + 1e-6)
    return params[5] + params[6] * pixel_edge_profile(d, nx, ny, sigma)


_UNIT_M = np.array([[[1.0, 0.0], [0.0, 0.0]], [[0.0, 1.0], [1.0, 0.0]], [[0.0, 0.0], [0.0, 1.0]]])


def _edge_geometry_jacobian(params: np.ndarray, u: np.ndarray, v: np.ndarray):
    """d, nx, ny (N,) of `_edge_geometry` and their derivatives (5, N) in (cu, cv, m11, m12, m22).

    With N = M^-1, e = x - c, y = N e, s = |y|, q = N y: d = s (s - 1) / |q|, (nx, ny) = |q| / |q|; each
    parameter moves y by dy = dN e + N de (de = -dc, dN = -N dM N) and q by dN y + N dy. Both are affine in e
    (dq = (dN N + N dN) e + N N de), so every derivative is one (10, 3) @ (3, N) product: at ~1000 pixels per
    disc the cost is numpy's per-call overhead, not the arithmetic."""
    cu, cv, m11, m12, m22 = params[:5]
    det = m11 * m22 - m12 * m12
    nm = np.array([[m22, -m12], [-m12, m11]]) / det
    e1, e2 = u - cu, v - cv
    y1, y2 = nm[0, 0] * e1 + nm[0, 1] * e2, nm[1, 0] * e1 + nm[1, 1] * e2
    s = np.sqrt(y1 * y1 + y2 * y2) + 1e-12
    q1, q2 = nm[0, 0] * y1 + nm[0, 1] * y2, nm[1, 0] * y1 + nm[1, 1] * y2
    qn = np.sqrt(q1 * q1 + q2 * q2)
    inv_qn = 1.0 / qn
    d = s * (s - 1.0) * inv_qn
    nx, ny = np.abs(q1) * inv_qn, np.abs(q2) * inv_qn
    # rows (dy1 of the 5 parameters, dy2 of them), columns the coefficients of (e1, e2, 1)
    a_y = np.zeros((10, 3))
    a_q = np.zeros((10, 3))
    for i in range(2):  # cu, cv: de = -unit, dN = 0
        a_y[[i, 5 + i], 2] = -nm[:, i]
        a_q[[i, 5 + i], 2] = -(nm @ nm)[:, i]
    for i in range(3):  # m11, m12, m22: de = 0
        dn = -nm @ _UNIT_M[i] @ nm
        a_y[[2 + i, 7 + i], :2] = dn
        a_q[[2 + i, 7 + i], :2] = dn @ nm + nm @ dn
    basis = np.stack([e1, e2, np.ones_like(e1)])
    dy = a_y @ basis
    dq = a_q @ basis
    dy1, dy2, dq1, dq2 = dy[:5], dy[5:], dq[:5], dq[5:]
    dqn = (q1 * dq1 + q2 * dq2) * inv_qn
    jd = ((2.0 * s - 1.0) / s * (y1 * dy1 + y2 * dy2) - d * dqn) * inv_qn
    jx = (np.sign(q1) * dq1 - nx * dqn) * inv_qn
    jy = (np.sign(q2) * dq2 - ny * dqn) * inv_qn
    return d, nx, ny, jd, jx, jy


def disc_model_jacobian(params: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """disc_model (N,) and its exact Jacobian (N, 8) in params. Analytic rather than finite differences: the
    fit's cost was 8 model evaluations per Jacobian, 90 % of the detection time."""
    d, nx, ny, jd, jx, jy = _edge_geometry_jacobian(params, u, v)
    w = params[7]
    sigma = math.sqrt(w * w + 1e-6)
    prof, (p_d, p_a, p_b, p_s) = _profile_terms(d, nx, ny, sigma, derivatives=True)
    jac = np.empty((8, len(u)))
    contrast = params[6]
    jac[:5] = contrast * (p_d * jd + p_a * jx + p_b * jy)
    jac[5] = 1.0
    jac[6] = prof
    jac[7] = contrast * p_s * (w / sigma)
    return params[5] + contrast * prof, jac.T


@dataclass(frozen=True)
class DiscFit:
    """One fitted disc. centre_px: (2,) fitted ellipse centre; cov_px2: (2, 2) its covariance; m_px: (2, 2)
    shape; residual_rms: RMS of the fit residual (image units); sector_rms: (S,) the same per angular sector."""

    params: np.ndarray
    centre_px: np.ndarray
    cov_px2: np.ndarray
    cov_params: np.ndarray  # (8, 8)
    residual_rms: float
    sector_rms: np.ndarray
    n_pixels: int
    converged: bool

    @property
    def m_px(self) -> np.ndarray:
        p = self.params
        return np.array([[p[2], p[3]], [p[3], p[4]]])


def _annulus(image: np.ndarray, centre: np.ndarray, m: np.ndarray, inner_px: float, outer_px: float):
    """Pixels (u, v, value) with signed predicted edge distance in [-inner_px, outer_px]; None when the
    window leaves the image."""
    h_px, w_px = image.shape
    half = np.abs(m).sum(axis=1) + outer_px + 1.0  # bounding half-extents of the ellipse plus band
    u0, v0 = np.floor(centre - half).astype(int)
    u1, v1 = np.ceil(centre + half).astype(int)
    if u0 < 0 or v0 < 0 or u1 >= w_px or v1 >= h_px:
        return None
    vv, uu = np.mgrid[v0 : v1 + 1, u0 : u1 + 1]
    u, v = uu.ravel().astype(np.float64), vv.ravel().astype(np.float64)
    p = np.array([centre[0], centre[1], m[0, 0], m[0, 1], m[1, 1]])
    d, _ = edge_distance_px(p, u, v)
    keep = (d >= -inner_px) & (d <= outer_px)
    return u[keep], v[keep], image[v0 : v1 + 1, u0 : u1 + 1].ravel()[keep].astype(np.float64)


class _CachedModel:
    """(Weighted) residual and Jacobian of disc_model for least_squares, computed together: LM asks for the
    Jacobian at the point whose residual it has just accepted, and most trial points are accepted."""

    def __init__(self, u: np.ndarray, v: np.ndarray, val: np.ndarray, weight: np.ndarray | None = None):
        self.u, self.v, self.val = u, v, val
        self.weight = np.ones_like(val) if weight is None else weight
        self._at: np.ndarray | None = None
        self._jac: np.ndarray | None = None

    def residual(self, params: np.ndarray) -> np.ndarray:
        f, jac = disc_model_jacobian(params, self.u, self.v)
        self._jac = jac * self.weight[:, None]
        self._at = params.copy()
        return (f - self.val) * self.weight

    def jacobian(self, params: np.ndarray) -> np.ndarray:
        if self._at is None or not np.array_equal(params, self._at):
            self.residual(params)
        return self._jac


def _lm(model: _CachedModel, params: np.ndarray):
    from scipy.optimize import least_squares

    # a fit that runs away (a bad candidate, rejected afterwards) overflows in the edge width: not worth a warning
    with np.errstate(over="ignore", invalid="ignore"):
        return least_squares(model.residual, params, jac=model.jacobian, method="lm", x_scale="jac",
                             xtol=1e-10, ftol=1e-10)  # fmt: skip


# Smallest variance allowed, as a fraction of the largest: photon noise on white against read noise on black
# is a ratio of ~200 for the default sensor (the fit must follow it: RMS / CRLB 1.30 unweighted, 1.08 weighted on
# 22-px analytic discs), and a floor keeps a poorly estimated level from handing a few pixels all the weight.
_NOISE_FLOOR = 1e-3
# the significance (in the fit's sigma) an ellipticity needs before its tilt is corrected (detect_image)
ANISOTROPY_SIGMAS = 6.0


def _noise_sd(params: np.ndarray, model: np.ndarray, val: np.ndarray) -> np.ndarray:
    """(N,) noise standard deviation of each pixel, from the fit's own residuals model - val (N,): the variance
    as a straight line in the pixel's level between background and disc, var = v0 + (v1 - v0) t (photon noise
    is linear in the signal, read noise constant), fitted to resid^2. No sensor model is assumed, so it holds
    for any camera."""
    resid = model - val
    t = np.clip((model - params[5]) / params[6], 0.0, 1.0)
    design = np.column_stack([1.0 - t, t])
    (v0, v1), *_ = np.linalg.lstsq(design, resid * resid, rcond=None)
    top = max(v0, v1, 1e-30)
    v0, v1 = max(v0, _NOISE_FLOOR * top), max(v1, _NOISE_FLOOR * top)
    return np.sqrt(v0 + (v1 - v0) * t)


def fit_disc(
    image: np.ndarray,
    centre0: np.ndarray,
    m0: np.ndarray,
    settings: DetectSettings,
    outer_limit_px: float,
    background0: float,
    contrast0: float,
) -> DiscFit | None:
    """Least-squares fit of `disc_model` to the linear image around a predicted ellipse (centre0 (2,),
    m0 (2, 2)). outer_limit_px: how far outside the edge pixels may be taken before other plate features start.
    Returns None when the pixel window leaves the image."""
    params = np.array([centre0[0], centre0[1], m0[0, 0], m0[0, 1], m0[1, 1], background0, contrast0, 0.5])
    placed = params.copy()  # the ellipse the pixel band is placed on
    band = settings.annulus_px
    widened = False
    for _attempt in range(5):
        outer = min(band, outer_limit_px)
        pix = _annulus(image, placed[:2], placed[2:5].take([0, 1, 1, 2]).reshape(2, 2), band, outer)
        if pix is None:
            return None
        u, v, val = pix
        if len(u) < 12:
            return None
        res = _lm(_CachedModel(u, v, val), params)
        params = res.x
        params[7] = abs(params[7])
        # a wider edge than the band assumed: widen the band to 3.5 edge widths and refit, once (a fit that
        # runs away in the edge width — a bad target — would otherwise grow the band, and the cost, each time)
        widen = not widened and 3.5 * params[7] + 1.0 > band
        # the band was placed on a prediction far from the fitted edge (a partly hidden marker gives a poor
        # homography: 5.5 px off in the paper renders), so one side of the edge was barely in it and the fit
        # was biased by 0.2 px: place the band on the fitted edge and refit
        # (once re-placed, until the band sits on its own fit to 0.05 px, so that no trace of the poor
        # prediction is left in the choice of pixels)
        moved = np.max(np.abs(edge_distance_px(params, u, v)[0] - edge_distance_px(placed, u, v)[0]))
        if not widen and moved <= (settings.reselect_px if _attempt == 0 else 0.05):
            break
        # a fit far from the predicted size is rejected below whatever its band: do not chase it
        size = math.sqrt(abs(params[2] * params[4] - params[3] ** 2) / abs(m0[0, 0] * m0[1, 1] - m0[0, 1] ** 2))
        if not 0.5 <= size <= 2.0:
            break
        if widen:
            band, widened = 3.5 * params[7] + 1.0, True
        placed = params.copy()
        # restart the edge width where the first fit started: near zero (unblurred renders) the model's
        # derivative in it vanishes and LM can stall in a shallow minimum (measured: 0.012 vs 0.007 px)
        params[7] = max(params[7], 0.5)
    weight = np.ones_like(val)
    if settings.weighted:
        weight = 1.0 / _noise_sd(params, disc_model(params, u, v), val)
        refit = _lm(_CachedModel(u, v, val, weight), params)
        if refit.success:
            params, res = refit.x, refit
            params[7] = abs(params[7])
    model, jac = disc_model_jacobian(params, u, v)
    resid = model - val
    dof = max(len(u) - len(params), 1)
    sigma2 = float(resid @ resid) / dof
    jac = jac * weight[:, None]
    wresid = resid * weight
    try:
        bread = np.linalg.inv(jac.T @ jac)
        # heteroscedasticity-consistent (sandwich, HC0 with the n / (n - p) correction) rather than
        # sigma^2 (J^T J)^-1: in renders the noise sits on the edge pixels (Monte Carlo sampling of the edge,
        # shot noise), where the information is, and the pooled sigma^2 of flat and edge pixels understated the
        # centre error by 2x on the 4-spp paper renders; for white noise the two agree. Valid whether or not
        # the weights are right: they set the efficiency, the sandwich the honesty of the covariance.
        meat = (jac * (wresid * wresid)[:, None]).T @ jac
        cov = bread @ meat @ bread * (len(u) / dof)
    except np.linalg.LinAlgError:
        cov = np.full((8, 8), np.nan)
    _, ang = edge_distance_px(params, u, v)
    sector = np.floor((ang + np.pi) / (2 * np.pi) * settings.sectors).astype(int) % settings.sectors
    counts = np.bincount(sector, minlength=settings.sectors)
    sums = np.bincount(sector, weights=resid * resid, minlength=settings.sectors)
    sector_rms = np.sqrt(np.where(counts >= 4, sums / np.maximum(counts, 1), 0.0))
    return DiscFit(
        params=params,
        centre_px=params[:2].copy(),
        cov_px2=cov[:2, :2],
        cov_params=cov,
        residual_rms=math.sqrt(sigma2),
        sector_rms=sector_rms,
        n_pixels=len(u),
        converged=bool(res.success),
    )


def _sample_bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    from scipy.ndimage import map_coordinates

    return map_coordinates(image, [uv[:, 1], uv[:, 0]], order=1, mode="nearest")


def marker_levels(image: np.ndarray, image_from_plate: np.ndarray, layout: PlateLayout) -> tuple[float, float]:
    """(black, white) linear levels of a marker: medians at the centres of its black border modules and of
    its white quiet-zone modules. The disc's contrast must match (same paint, same plate)."""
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
    vals = _sample_bilinear(image, uv).reshape(t, t)
    return float(np.median(vals[ring_black])), float(np.median(vals[ring_white]))


# ------------------------------------------------------------------------------------------------ detection


@dataclass
class Detection:
    """An accepted target: centre (u, v) px with covariance (2, 2), and quality figures (DETECTION_COLUMNS)."""

    target_id: int
    u_px: float
    v_px: float
    cov_px2: np.ndarray
    quality: dict[str, float] = field(default_factory=dict)


@dataclass
class Rejection:
    """A candidate that failed a test: id (-1 if none), where it was (px) and why."""

    target_id: int
    u_px: float
    v_px: float
    reason: str


@dataclass
class ImageDetections:
    """Everything detect_image found in one image. noise_sigma: the image's median fit residual RMS."""

    detections: list[Detection]
    rejections: list[Rejection]
    shape: tuple[int, int]
    noise_sigma: float
    n_markers: int


def aruco_detector(layout: PlateLayout, shape: tuple[int, int], settings: DetectSettings):
    import cv2

    params = cv2.aruco.DetectorParameters()
    # OpenCV measures perimeters relative to the larger image side; its default 0.03 would reject the small
    # markers of a large image (47 px in 11700 px) — set it from the smallest marker we want instead
    params.minMarkerPerimeterRate = max(1e-4, 4.0 * settings.min_marker_side_px / max(shape))
    params.maxMarkerPerimeterRate = 4.0
    if settings.corner_refine == "subpix":
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, layout.marker_dictionary))
    return cv2.aruco.ArucoDetector(dictionary, params)


def detect_image(
    image: np.ndarray,
    layout: PlateLayout,
    n_targets: int,
    settings: DetectSettings = DetectSettings(),
    intrinsics: Intrinsics | None = None,
    eccentricity: str = "auto",
) -> ImageDetections:
    """Detect, identify and locate every target plate in a linear image (H, W) float.

    n_targets: valid ids are 0..n_targets-1 (the test object). Uses nothing but the pixels, the plate design
    and (optionally) the camera's interior orientation. eccentricity: "pose" corrects the fitted ellipse
    centre with the rigid marker pose (needs `intrinsics`), "homography" with the free marker homography
    (noisier, docs/detect.md), "none" leaves the ellipse centre; "auto" = pose when intrinsics are given,
    else homography. Returns accepted detections and rejections with reasons.
    """
    if eccentricity == "auto":
        eccentricity = "pose" if intrinsics is not None else "homography"
    if eccentricity not in ("pose", "homography", "none"):
        raise DetectError(f"eccentricity: expected 'auto', 'pose', 'homography' or 'none', found {eccentricity!r}")
    if eccentricity == "pose" and intrinsics is None:
        raise DetectError("eccentricity 'pose': expected camera intrinsics, found none; fix: pass intrinsics")
    image = np.asarray(image)
    if image.ndim != 2:
        raise DetectError(f"image: expected a single-channel (H, W) array, found shape {image.shape}")
    image = image.astype(np.float32, copy=False)
    u8, _, _ = tone_map_u8(image)
    corners, ids, _ = aruco_detector(layout, image.shape, settings).detectMarkers(u8)
    ids = [] if ids is None else [int(i) for i in np.asarray(ids).ravel()]
    rejections: list[Rejection] = []
    counts: dict[int, int] = {}
    for i in ids:
        counts[i] = counts.get(i, 0) + 1

    candidates = []  # (id, H, fit, predicted centre, predicted M, marker contrast)
    disc_corners = np.array([[0.0, 0.0]])
    for i, c in zip(ids, corners):
        c = np.asarray(c, dtype=float).reshape(4, 2)
        centre_marker = c.mean(axis=0)
        if not 0 <= i < n_targets:
            rejections.append(Rejection(i, *centre_marker, f"id {i} outside the test object's 0..{n_targets - 1}"))
            continue
        if counts[i] > 1:
            rejections.append(Rejection(i, *centre_marker, f"id {i} decoded {counts[i]} times: ambiguous"))
            continue
        h = homography_image_from_plate(c, layout)
        try:
            centre0, m0 = ellipse_from_conic(circle_image_conic(h, layout.disc_radius_m))
        except (ValueError, np.linalg.LinAlgError):
            rejections.append(Rejection(i, *centre_marker, "marker homography gives no disc ellipse"))
            continue
        black_m, white_m = marker_levels(image, h, layout)
        rho0 = math.sqrt(abs(np.linalg.det(m0)))
        # black surround between the disc edge and the marker's quiet zone, in px along the plate's a axis
        gap_m = layout.quiet_min_m[0] - layout.disc_radius_m
        outer_limit = 0.8 * gap_m / layout.disc_radius_m * rho0
        fit = fit_disc(image, centre0, m0, settings, outer_limit, black_m, white_m - black_m)
        if fit is None:
            rejections.append(Rejection(i, *apply_h(h, disc_corners)[0], "disc window not inside the image (partial)"))
            continue
        h_ecc, decisive = h, False
        if eccentricity == "pose":
            pose = pose_homography(c, layout, intrinsics)
            if pose is not None:
                h_ecc, decisive = pose
        candidates.append((i, h_ecc, fit, centre0, m0, white_m - black_m, decisive))

    fits_ok = [c[2].residual_rms for c in candidates if c[2].converged and np.isfinite(c[2].residual_rms)]
    noise = float(np.median(fits_ok)) if fits_ok else float("nan")
    detections = []
    for i, h, fit, centre0, m0, contrast_m, decisive in candidates:
        p = fit.params
        rho0 = math.sqrt(abs(np.linalg.det(m0)))
        try:
            rho = math.sqrt(abs(np.linalg.det(fit.m_px)))
            eig = np.linalg.eigvalsh(fit.m_px)
            m11, m12, m22 = p[2], p[3], p[4]
            cp = fit.cov_params
            anisotropy = math.hypot(m11 - m22, 2 * m12)  # eigenvalue difference of M, px
            sigma_aniso = math.sqrt(max(0.5 * (cp[2, 2] + cp[4, 4] - 2 * cp[2, 4] + 4 * cp[3, 3]), 0.0))
            # a disc whose ellipticity is within its noise is taken as parallel to the image plane: its tilt
            # would be sqrt-noise (ellipticity ~ tilt^2) and correcting with it adds more error than it removes
            # (measured, docs/detect.md). 6 sigma, not 3.5: the reported sigma is ~10 % low (Rayleigh median of
            # 8043 fronto-parallel paper detections: 1.10), so 3.5 let 74 of them through where 18 were
            # expected, and two of those took the marker's mirror pose and moved by 0.06 and 0.11 px; at 6 sigma
            # a false alarm is ~3e-7 per disc (a real tilt left below it: < 1.1 deg, < 0.002 px, on those discs)
            # ... and one too small to matter is not corrected either: a tilt alpha gives an anisotropy of about
            # rho alpha^2 / 2 and a correction of about rho^2 alpha / c, so below 0.5 (tol c / rho^1.5)^2 the
            # skipped correction is under `eccentricity_tolerance_px` (noise-free images: the fit's own sigma is
            # tiny, and model error alone passed the 3.5-sigma test, costing 0.003 px on 22-px targets)
            floor_aniso = 0.0
            if intrinsics is not None:
                floor_aniso = 0.5 * (settings.eccentricity_tolerance_px * intrinsics.c_px / rho**1.5) ** 2
            significant = anisotropy > max(ANISOTROPY_SIGMAS * sigma_aniso, floor_aniso)
            if eccentricity == "pose" and not significant:
                centre = fit.centre_px.copy()
            elif eccentricity == "pose":
                # the plate normal from the fitted ellipse itself (precise: it is set by the whole edge), of
                # its two solutions the one nearer the marker pose's normal (which is noisy but unambiguous)
                conic = conic_from_ellipse(fit.centre_px, fit.m_px)
                n_marker = np.linalg.inv(intrinsics.k) @ h[:, 0]
                n_marker = np.cross(n_marker, np.linalg.inv(intrinsics.k) @ h[:, 1])
                normals = circle_normals(conic, intrinsics)
                if decisive:
                    n = normals[int(np.argmax(np.abs(normals @ n_marker) / np.linalg.norm(n_marker)))]
                else:
                    # the marker cannot tell the two apart: take the one nearer the optical axis (plates are
                    # set up to face the camera; the other solution is the mirror about the line of sight)
                    n = normals[int(np.argmax(np.abs(normals[:, 2])))]
                centre = centre_from_normal(conic, intrinsics, n)
            elif eccentricity == "homography":
                centre = fit.centre_px - eccentricity_px(h, layout.disc_radius_m)
            else:
                centre = fit.centre_px.copy()
        except np.linalg.LinAlgError:
            rejections.append(Rejection(i, *centre0, "fit gave a degenerate ellipse"))
            continue
        floor = settings.residual_floor * abs(p[6])
        limit = max(settings.max_residual_ratio * noise, floor)
        sector_limit = max(settings.max_sector_ratio * noise, 1.5 * floor)
        reason = None
        if not fit.converged or not np.all(np.isfinite(fit.cov_px2)) or eig.min() <= 0:
            reason = "fit did not converge"
        elif not settings.contrast_range[0] <= p[6] / contrast_m <= settings.contrast_range[1]:
            reason = f"disc contrast {p[6]:.3g} unlike the marker's {contrast_m:.3g}"
        elif abs(rho / rho0 - 1) > settings.max_radius_error:
            reason = f"radius {rho:.2f} px, predicted {rho0:.2f} px"
        elif np.hypot(*(fit.centre_px - centre0)) > settings.max_centre_shift * rho0 + 1.5:
            reason = f"centre {np.hypot(*(fit.centre_px - centre0)):.2f} px from the marker's prediction"
        elif fit.residual_rms > limit:
            reason = f"fit residual {fit.residual_rms:.3g} above {limit:.3g} (noise {noise:.3g})"
        elif fit.sector_rms.max() > sector_limit:
            reason = f"sector residual {fit.sector_rms.max():.3g} above {sector_limit:.3g}: occluded or partial"
        if reason is not None:
            rejections.append(Rejection(i, float(centre[0]), float(centre[1]), reason))
            continue
        quality = {
            "radius_px": rho,
            "axis_ratio": float(eig.min() / eig.max()),
            "edge_width_px": float(p[7]),
            "contrast": float(p[6]),
            "background": float(p[5]),
            "residual_rms": fit.residual_rms,
            "residual_snr": float(p[6] / max(fit.residual_rms, 1e-12)),
            "max_sector_rms": float(fit.sector_rms.max()),
            "anisotropy_px": anisotropy,
            "anisotropy_snr": anisotropy / max(sigma_aniso, 1e-15),
            "pose_decisive": float(decisive),
            "ecc_u_px": float(fit.centre_px[0] - centre[0]),
            "ecc_v_px": float(fit.centre_px[1] - centre[1]),
            "n_pixels": fit.n_pixels,
        }
        detections.append(Detection(i, float(centre[0]), float(centre[1]), fit.cov_px2, quality))
    detections.sort(key=lambda d: d.target_id)
    return ImageDetections(detections, rejections, image.shape, noise, len(ids))


def detection_rows(result: ImageDetections, film=None) -> list[dict[str, object]]:
    """detections.csv rows (DETECTION_COLUMNS). film: an object with film_from_pixel((N, 2)) → (N, 2) mm
    (render.FilmGeometry); without it x_mm, z_mm are left empty."""
    rows = []
    uv = np.array([[d.u_px, d.v_px] for d in result.detections]).reshape(-1, 2)
    xz = film.film_from_pixel(uv) if film is not None and len(uv) else np.full((len(uv), 2), np.nan)
    for d, (x_mm, z_mm) in zip(result.detections, xz):
        row: dict[str, object] = {
            "target_id": d.target_id,
            "u_px": d.u_px,
            "v_px": d.v_px,
            "sigma_u_px": float(np.sqrt(d.cov_px2[0, 0])),
            "sigma_v_px": float(np.sqrt(d.cov_px2[1, 1])),
            "cov_uv_px2": float(d.cov_px2[0, 1]),
            "x_mm": float(x_mm),
            "z_mm": float(z_mm),
        }
        row.update({k: (int(v) if k == "n_pixels" else float(v)) for k, v in d.quality.items()})
        rows.append(row)
    return rows


def rejection_rows(result: ImageDetections) -> list[dict[str, object]]:
    return [{"target_id": r.target_id, "u_px": float(r.u_px), "v_px": float(r.v_px), "reason": r.reason}
            for r in result.rejections]  # fmt: skip


# ------------------------------------------------------------------------------------------------ precision


def crlb_closed_form_px(radius_px: float, contrast: float, noise_sigma: float, blur_sigma_px: float) -> float:
    """DESIGN.md's Cramér–Rao bound per axis for a disc centre under white Gaussian noise:
    sigma >= (sigma_n / dI) / sqrt(pi rho J), J = 1 / (2 sqrt(pi) sqrt(sigma_b^2 + 1/12)) (the integral of the
    squared line-spread function of the pixel box convolved with the Gaussian blur, taken as a Gaussian)."""
    j = 1.0 / (2.0 * math.sqrt(math.pi) * math.sqrt(blur_sigma_px**2 + 1.0 / 12.0))
    return (noise_sigma / contrast) / math.sqrt(math.pi * radius_px * j)


def crlb_disc_px(radius_px: float, background: float, contrast: float, blur_sigma_px: float, variance) -> float:
    """The same bound for signal-dependent noise: sigma^2 >= 1 / (pi rho dI^2 J_eff) with
    J_eff = ∫ g(s)^2 / Var(b + dI G(s)) ds over the edge profile (g the line-spread function, G its integral).
    `variance(mu)` gives the pixel variance at mean mu. Equals crlb_closed_form_px for constant variance."""
    w = math.sqrt(blur_sigma_px**2 + 1.0 / 12.0)
    s = np.linspace(-8 * w, 8 * w, 4001)
    g = np.exp(-0.5 * (s / w) ** 2) / (math.sqrt(2 * math.pi) * w)
    mu = background + contrast * ndtr(-s / w)
    var = np.asarray(variance(mu), dtype=float)
    if np.any(var <= 0):
        return 0.0
    j_eff = float(np.trapezoid(g * g / var, s))
    return 1.0 / math.sqrt(math.pi * radius_px * contrast**2 * j_eff)


def crlb_numeric_px(
    layout: PlateLayout, radius_px: float, blur_sigma_px: float, variance, step_px: float = 0.01
) -> float:
    """Cramér–Rao bound on u from the rendering model itself: a fronto-parallel plate drawn by
    `synthetic` (pixel-area integral, Gaussian blur) shifted by ±step_px, I = Σ (∂μ/∂u)² / Var(μ) over pixels.
    Position only (the other parameters are nearly orthogonal to it for a symmetric disc)."""
    from . import synthetic

    px_per_m = radius_px / layout.disc_radius_m
    size = int(2 * radius_px + 12 * max(blur_sigma_px, 1.0) + 16)
    shape = (size, size)
    c = (size / 2 + 0.123, size / 2 + 0.377)

    def render(du: float) -> np.ndarray:
        plate = synthetic.PlateInstance(0, synthetic.fronto_parallel((c[0] + du, c[1]), px_per_m))
        # only the disc matters: crop the window around it (the marker lies outside)
        return synthetic.synthetic_image(shape, layout, [plate], blur_sigma_px=blur_sigma_px).astype(np.float64)

    mu = render(0.0)
    dmu = (render(step_px) - render(-step_px)) / (2 * step_px)
    var = np.asarray(variance(mu), dtype=float)
    info = float(np.sum(dmu * dmu / np.maximum(var, 1e-300)))
    return 1.0 / math.sqrt(info) if info > 0 else float("inf")


def evaluate(result: ImageDetections, truth: dict[str, np.ndarray], pitch_um: float, crlb_fn=None) -> dict:
    """Precision of one image's detections against its truth (truth.csv columns as arrays).

    A detection is *correct* when it lies within max(3 px, radius / 2) of its id's true centre,
    *misidentified* when it lies there for another target, *false* otherwise. Errors are statistics over correct
    detections of visible targets. crlb_fn(radius_px) → per-axis bound for that target (None: not computed).
    """
    tid = np.asarray(truth["target_id"], dtype=int)
    tuv = np.column_stack([truth["u_px"], truth["v_px"]]).astype(float)
    visible = np.asarray(truth["visible"]).astype(bool)
    in_image = np.asarray(truth.get("in_image", visible)).astype(bool)
    row_of = {int(t): k for k, t in enumerate(tid)}
    errors, radii, sig = [], [], []
    found = set()
    n_false = n_misid = n_hidden = 0
    for d in result.detections:
        tol = max(3.0, 0.5 * d.quality.get("radius_px", 0.0))
        k = row_of.get(d.target_id)
        dist_own = np.hypot(*(tuv[k] - (d.u_px, d.v_px))) if k is not None else np.inf
        if dist_own <= tol:
            if visible[k]:
                errors.append((d.u_px - tuv[k, 0], d.v_px - tuv[k, 1]))
                radii.append(d.quality.get("radius_px", np.nan))
                sig.append(np.sqrt(np.diag(d.cov_px2)))
                found.add(d.target_id)
            else:
                n_hidden += 1  # right place, but truth says part of it is hidden: counted, not an error
            continue
        cand = np.flatnonzero(in_image)
        near = cand[np.argmin(np.hypot(*(tuv[cand] - (d.u_px, d.v_px)).T))] if len(cand) else None
        if near is not None and np.hypot(*(tuv[near] - (d.u_px, d.v_px))) <= tol:
            n_misid += 1
        else:
            n_false += 1
    err = np.asarray(errors, dtype=float).reshape(-1, 2)
    n_vis = int(visible.sum())
    out = {
        "n_visible": n_vis,
        "n_detected": len(result.detections),
        "n_found": len(found),
        "found_fraction": len(found) / n_vis if n_vis else float("nan"),
        "n_misidentified": n_misid,
        "n_false": n_false,
        "n_hidden_accepted": n_hidden,
        "n_rejected": len(result.rejections),
        "noise_sigma": result.noise_sigma,
    }
    for ax, k in (("u", 0), ("v", 1)):
        e = err[:, k]
        mean = float(e.mean()) if len(e) else float("nan")
        rms = float(np.sqrt((e * e).mean())) if len(e) else float("nan")
        out[f"mean_{ax}_px"], out[f"rms_{ax}_px"] = mean, rms
        out[f"mean_{ax}_um"], out[f"rms_{ax}_um"] = mean * pitch_um, rms * pitch_um
        out[f"sigma_{ax}_px"] = float(np.sqrt(np.mean(np.asarray(sig)[:, k] ** 2))) if sig else float("nan")
    if crlb_fn is not None and radii:
        bounds = np.array([crlb_fn(r) for r in radii])
        out["crlb_px"] = float(np.sqrt(np.mean(bounds**2)))
        rms2 = math.sqrt(0.5 * (out["rms_u_px"] ** 2 + out["rms_v_px"] ** 2))
        out["rms_over_crlb"] = rms2 / out["crlb_px"] if out["crlb_px"] > 0 else float("nan")
    return out


# ------------------------------------------------------------------------------------------------ run folder


def read_truth(path: Path) -> dict[str, np.ndarray] | None:
    """truth.csv as arrays (None when absent: real photographs have no truth)."""
    import csv

    if not path.is_file():
        return None
    with path.open(encoding="utf-8", newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows or not {"target_id", "u_px", "v_px", "visible"} <= set(rows[0]):
        raise DetectError(
            f"{path}: expected truth.csv columns target_id, u_px, v_px, visible, found "
            f"{sorted(rows[0]) if rows else 'no rows'}; fix: re-render the exposure"
        )
    out = {}
    for key in rows[0]:
        vals = [r[key] for r in rows]
        try:
            out[key] = np.array([float(v) if v != "" else np.nan for v in vals])
        except ValueError:
            out[key] = np.array(vals)
    return out


def find_image(folder: Path) -> Path | None:
    """The exposure's image: image.exr (linear float, preferred), else the first image.* we can read."""
    for suffix in IMAGE_SUFFIXES:
        p = folder / f"image{suffix}"
        if p.is_file():
            return p
    return None


def noise_model(config):
    """(blur_sigma_px, variance(mu)) of the config's render sensor (sensor.noise_model); (0, None) for a
    config without a render section."""
    from .sensor import noise_model as of_sensor

    return of_sensor(getattr(getattr(config, "render", None), "sensor", None))


def crlb_of(config):
    """crlb_fn(radius_px) -> per-axis bound for a disc in this config's images (render sensor, scene radiance), or
    None when the config's sensor has no noise to bound."""
    from .targets import scene_description

    radiance = scene_description().get("radiance", {"white": 1.0, "black": 0.0})
    black = float(radiance["black"])
    contrast = float(radiance["white"]) - black
    blur, variance = noise_model(config)
    if variance is None:
        return None
    return lambda r: crlb_disc_px(r, black, contrast, blur, variance)


def main(
    config_path: str | Path,
    run_dir: str | Path,
    cases: list[str] | None = None,
    show_progress: bool = True,
    settings: DetectSettings = DetectSettings(),
) -> Path:
    """Detect targets in every rendered exposure of a run folder; write per exposure detections.csv and
    rejections.csv, and for the run detect_summary.csv and detect_report.md (precision against truth.csv
    where it exists). An image that cannot be read is reported and the others go on. Returns the folder."""
    import json
    import time

    from . import runfolder
    from .config import load_config
    from .geometry import build_test_object
    from .render import (
        film_geometry,  # the render stage's pixel ↔ film convention, not a second copy
    )
    from .targets import plate_layout

    config = load_config(config_path)
    run_dir = Path(run_dir)
    if not (run_dir / "cases").is_dir():
        raise DetectError(
            f"{run_dir}: expected a run folder holding renders (cases/<case>/<exposure>/image.exr), found "
            f"{'no folder' if not run_dir.is_dir() else 'no cases/ in it'}; fix: run "
            f"`python -m pipeline render {config_path} --out {run_dir}` first"
        )
    names = [c.name for c in config.cases]
    if cases is not None:
        unknown = sorted(set(cases) - set(names))
        if unknown:
            raise DetectError(f"--case: expected names from {config_path} ({', '.join(names)}), found {unknown}")
    layout = plate_layout(config.test_object)
    n_targets = len(build_test_object(config.test_object).target_id)
    blur, variance = noise_model(config)

    todo = []
    for case in config.cases:
        if cases is not None and case.name not in cases:
            continue
        case_dir = run_dir / "cases" / case.name
        for folder in sorted(p for p in case_dir.glob("*") if p.is_dir()) if case_dir.is_dir() else []:
            todo.append((case, folder))
    if not todo:
        raise DetectError(
            f"{run_dir}/cases: expected exposure folders of the config's cases, found none; fix: render first"
        )

    summary = []
    with runfolder.progress_bar("detect", total=len(todo), enabled=show_progress) as advance:
        for case, folder in todo:
            name = f"{case.name}/{folder.name}"
            row: dict[str, object] = {"case": case.name, "exposure": folder.name}
            try:
                image_path = find_image(folder)
                if image_path is None:
                    raise DetectError(f"{folder}: expected image.exr (or .png/.tif/.jpg), found none; fix: render it")
                camera = config.camera(case.camera)
                film = film_geometry(camera, case.coverage_mm)
                t0 = time.perf_counter()
                image = load_image(image_path)
                if image.shape != (film.height_px, film.width_px):
                    raise DetectError(
                        f"{image_path}: expected {film.width_px} x {film.height_px} px for camera {camera.name}, "
                        f"found {image.shape[1]} x {image.shape[0]}; fix: render with this config"
                    )
                intrinsics = Intrinsics.of(camera, film)
                result = detect_image(image, layout, n_targets, settings, intrinsics)
                seconds = time.perf_counter() - t0
                write_table(folder / "detections.csv", detection_rows(result, film), DETECTION_COLUMNS)
                write_table(folder / "rejections.csv", rejection_rows(result), REJECTION_COLUMNS)
                row.update({"image": image_path.name, "seconds": round(seconds, 3),
                            "megapixels_per_s": image.size / 1e6 / seconds})  # fmt: skip
                truth = read_truth(folder / "truth.csv")
                if truth is not None:
                    row.update(evaluate(result, truth, film.pitch_mm * 1e3, crlb_of(config)))
                else:
                    row.update({"n_detected": len(result.detections), "n_rejected": len(result.rejections)})
                row["error"] = ""
            except PipelineError as exc:
                row["error"] = str(exc).replace("\n", " ")
            summary.append(row)
            advance(name)
    runfolder.write_csv(run_dir / "detect_summary.csv", summary)
    runfolder.write_text(run_dir / "detect_report.md", report_markdown(config, summary, blur, variance is not None))
    runfolder.write_text(
        run_dir / "detect.json", json.dumps({"settings": settings.__dict__}, indent=2, default=list) + "\n"
    )
    return run_dir


def write_table(path: Path, rows: list[dict[str, object]], columns: tuple[str, ...]) -> None:
    """write_csv, but an image with no rows still gets the header (a reader can tell 'none' from 'missing')."""
    from . import runfolder

    if rows:
        runfolder.write_csv(path, rows)
    else:
        runfolder.write_text(path, ",".join(columns) + "\n")


def report_markdown(config, summary: list[dict[str, object]], blur_sigma_px: float, noisy: bool) -> str:
    """Precision per image against truth, and the stage's done-when figures for the whole run."""

    def f(v, fmt="{:.4f}"):
        return "" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)

    lines = [
        f"# Detection precision — {config.name}",
        "",
        (
            f"Sensor: blur σ {blur_sigma_px} px, {'noise as configured' if noisy else 'no noise configured (CRLB 0)'}. "
            "Errors are detected minus true centre over correctly identified, visible targets; the Cramér–Rao "
            "bound (CRLB) is the per-axis bound for each target's radius, RMS over the targets."
        ),
        "",
        (
            "| case | exposure | found / visible | misid. | false | hidden acc. | rejected | mean u, v px "
            "| RMS u, v px | RMS u, v µm | σ̂ fit px | CRLB px | RMS / CRLB | MP/s | error |"
        ),
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        lines.append(
            f"| {r['case']} | {r['exposure']} | {r.get('n_found', '')} / {r.get('n_visible', '')} | "
            f"{r.get('n_misidentified', '')} | {r.get('n_false', '')} | {r.get('n_hidden_accepted', '')} | "
            f"{r.get('n_rejected', '')} | {f(r.get('mean_u_px'))}, {f(r.get('mean_v_px'))} | "
            f"{f(r.get('rms_u_px'))}, {f(r.get('rms_v_px'))} | {f(r.get('rms_u_um'), '{:.3f}')}, "
            f"{f(r.get('rms_v_um'), '{:.3f}')} | {f(r.get('sigma_u_px'))} | {f(r.get('crlb_px'))} | "
            f"{f(r.get('rms_over_crlb'), '{:.2f}')} | {f(r.get('megapixels_per_s'), '{:.1f}')} | {r.get('error', '')} |"
        )
    ok = [r for r in summary if not r.get("error") and "n_visible" in r]
    if ok:
        vis = sum(int(r["n_visible"]) for r in ok)
        found = sum(int(r["n_found"]) for r in ok)
        lines += [
            "",
            "## Done-when figures",
            "",
            f"- exposures measured: {len(ok)} of {len(summary)}",
            f"- found / visible: {found} / {vis} ({100 * found / max(vis, 1):.2f} %)",
            f"- misidentified: {sum(int(r['n_misidentified']) for r in ok)}; "
            f"false: {sum(int(r['n_false']) for r in ok)}",
            (
                f"- worst |mean| per axis: {max(max(abs(r['mean_u_px']), abs(r['mean_v_px'])) for r in ok):.4f} px; "
                f"worst RMS per axis: {max(max(r['rms_u_px'], r['rms_v_px']) for r in ok):.4f} px"
            ),
        ]
        ratios = [r["rms_over_crlb"] for r in ok if isinstance(r.get("rms_over_crlb"), float)]
        if ratios:
            lines.append(f"- RMS / CRLB: worst {max(ratios):.2f}, median {float(np.median(ratios)):.2f}")
    return "\n".join(lines) + "\n"
