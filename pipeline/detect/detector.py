"""detect_image: every target plate of one image, from the pixels, the plate design and the interior
orientation alone (no truth, no exterior orientation).

Per image (docs/detect.md gives the measured reasons for each choice):
1. tone-map the linear image to 8 bit and run cv2.aruco (DICT of the layout) → ids and 4 outer marker corners;
2. homography `image_from_plate` from those corners to their plate coordinates (metres, a along +X, b along +Z
   from the disc centre) → the predicted disc ellipse;
3. least-squares fit on the *linear* float image of an edge-blurred ellipse (disc_fit.py); covariance from the
   fit;
4. eccentricity: the image of the circle's centre is the pole of the plate's vanishing line with respect to
   the fitted ellipse (conics.py), the plate normal chosen with the marker's pose;
5. rejection tests, each with its reason recorded (rejection.py).

Pixels: OpenCV convention (centres at integers, u right, v down), as the render stage's truth.csv.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..camera.model import CameraModel
from ..errors import DetectError
from ..testfield.plates import PlateLayout
from .conics import (
    centre_from_normal,
    circle_image_conic,
    circle_normals,
    conic_from_ellipse,
    eccentricity_px,
    ellipse_from_conic,
)
from .disc_fit import ANISOTROPY_SIGMAS, DiscFit, fit_disc, refit_weighted
from .images import tone_map_u8
from .markers import (
    apply_h,
    decode_markers,
    homography_image_from_plate,
    leave_one_out_discs,
    marker_levels,
    pose_homography,
    sym_sqrt,
)
from .normals import consensus_choice, oriented
from .rejection import PREDICTION_TESTS, rejection_reason
from .settings import DEFAULT_SETTINGS, DetectSettings


@dataclass
class Detection:
    """An accepted target: centre (u, v) in the image's pixels with covariance cov_px2 (2, 2); ideal_px (2,)
    the same centre in ideal (distortion-free, pinhole) pixels of the camera, cov_ideal_px2 (2, 2) its
    covariance (equal to u, v without a distorted camera); m_px the fitted disc's shape in the image's pixels
    (what its Cramér–Rao bound is taken for); quality figures (DETECTION_COLUMNS)."""

    target_id: int
    u_px: float
    v_px: float
    cov_px2: np.ndarray
    quality: dict[str, float] = field(default_factory=dict)
    ideal_px: np.ndarray | None = None
    cov_ideal_px2: np.ndarray | None = None
    m_px: np.ndarray | None = None  # (2, 2) the fitted disc ellipse {c + M n : |n| = 1} in the image's pixels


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


@dataclass
class _Candidate:
    target_id: int
    h: np.ndarray  # image_from_plate used for the eccentricity (the marker pose when decisive), ideal pixels
    fit: DiscFit
    centre0: np.ndarray
    m0: np.ndarray
    marker_contrast: float
    decisive: bool
    corners: np.ndarray  # (4, 2) the marker's corners, ideal pixels


def pooled_edge_width_px(fits: list[DiscFit], settings: DetectSettings) -> float | None:
    """The edge width (px) the image's discs share, to hold in their weighted refits: the median of their
    first fits' widths when at least five converged and they agree (robust spread 1.4826 MAD at most
    settings.pooled_edge_spread_px), else None (each disc fits its own). Why: the edge width is the lens's and the
    pixel's, not the disc's, and a free one per disc costs efficiency. Measured on 300 analytic 22-px discs under
    the default sensor (no blur): RMS / exact CRLB 1.18 with the width free, 1.06 with it held."""
    widths = np.array([abs(f.params[7]) for f in fits if f.converged and np.isfinite(f.params[7])])
    if len(widths) < 5:
        return None
    median = float(np.median(widths))
    spread = 1.4826 * float(np.median(np.abs(widths - median)))
    return median if spread <= settings.pooled_edge_spread_px else None


def _anisotropy(fit: DiscFit, camera: CameraModel | None, settings: DetectSettings) -> tuple[float, float, bool]:
    """(anisotropy px, its sigma, significant): whether the disc's ellipticity is worth correcting for.

    A disc whose ellipticity is within its noise is taken as parallel to the image plane: its tilt would be
    sqrt-noise (ellipticity ~ tilt^2) and correcting with it adds more error than it removes (docs/detect.md).
    6 sigma, not 3.5: the reported sigma is ~10 % low (Rayleigh median of 8043 fronto-parallel paper detections:
    1.10), so 3.5 let 74 of them through where 18 were expected, and two took the marker's mirror pose and moved
    by 0.06 and 0.11 px. One too small to matter is not corrected either: a tilt alpha gives an anisotropy of
    about rho alpha^2 / 2 and a correction of about rho^2 alpha / c, so below 0.5 (tol c / rho^1.5)^2 the skipped
    correction is under `eccentricity_tolerance_px`."""
    p, cp = fit.params, fit.cov_params
    rho = math.sqrt(abs(np.linalg.det(fit.m_px)))
    anisotropy = math.hypot(p[2] - p[4], 2 * p[3])  # eigenvalue difference of M, px
    sigma_aniso = math.sqrt(max(0.5 * (cp[2, 2] + cp[4, 4] - 2 * cp[2, 4] + 4 * cp[3, 3]), 0.0))
    floor_aniso = 0.0 if camera is None else 0.5 * (settings.eccentricity_tolerance_px * camera.c_px / rho**1.5) ** 2
    return anisotropy, sigma_aniso, anisotropy > max(ANISOTROPY_SIGMAS * sigma_aniso, floor_aniso)


def _disc_normals(conic: np.ndarray, centre_px: np.ndarray, k_matrix: np.ndarray) -> np.ndarray:
    """(2, 3) the two plate normals the fitted ellipse's conic (3, 3) allows, pointing away from the camera."""
    ray = np.linalg.solve(k_matrix, np.array([centre_px[0], centre_px[1], 1.0]))
    return oriented(circle_normals(conic, k_matrix), ray)


def _pick_normal(normals: np.ndarray, consensus: int | None, cand: _Candidate, k_matrix: np.ndarray) -> np.ndarray:
    """The plate normal (3,) among a disc's two: the one its parallel neighbours agree on (normals.py); without a
    cluster, the one nearer the marker pose's normal when that pose is decisive; else the one nearer the optical
    axis (a plate set up to face the camera; the other is the mirror about the line of sight)."""
    if consensus is not None:
        return normals[consensus]
    if cand.decisive:
        k_inv = np.linalg.inv(k_matrix)
        n_marker = np.cross(k_inv @ cand.h[:, 0], k_inv @ cand.h[:, 1])
        return normals[int(np.argmax(np.abs(normals @ n_marker)))]
    return normals[int(np.argmax(np.abs(normals[:, 2])))]


def detect_image(
    image: np.ndarray,
    layout: PlateLayout,
    n_targets: int,
    settings: DetectSettings = DEFAULT_SETTINGS,
    camera: CameraModel | None = None,
    eccentricity: str = "auto",
) -> ImageDetections:
    """Detect, identify and locate every target plate in a linear image (H, W) float.

    n_targets: valid ids are 0..n_targets-1 (the test object). Uses nothing but the pixels, the plate design
    and (optionally) the camera's interior orientation. With a camera that has lens distortion, markers and
    discs are modelled in its ideal (pinhole) pixels, where a circle images to an exact ellipse, and each pixel
    is still a unit square of the sensor (disc_fit.py); the centre is reported in both. eccentricity: "pose"
    corrects the fitted ellipse centre with the rigid marker pose (needs `camera`), "homography" with the free
    marker homography (noisier, docs/detect.md), "none" leaves the ellipse centre; "auto" = pose when a camera
    is given, else homography. Returns accepted detections and rejections with reasons.
    """
    if eccentricity == "auto":
        eccentricity = "pose" if camera is not None else "homography"
    if eccentricity not in ("pose", "homography", "none"):
        raise DetectError(f"eccentricity: expected 'auto', 'pose', 'homography' or 'none', found {eccentricity!r}")
    if eccentricity == "pose" and camera is None:
        raise DetectError("eccentricity 'pose': expected a camera model, found none; fix: pass camera=")
    image = np.asarray(image)
    if image.ndim != 2:
        raise DetectError(f"image: expected a single-channel (H, W) array, found shape {image.shape}")
    if camera is not None and image.shape != (camera.height_px, camera.width_px):
        raise DetectError(
            f"image: expected {camera.width_px} x {camera.height_px} px for camera {camera.name!r}, found "
            f"{image.shape[1]} x {image.shape[0]}; fix: pass the camera the image was taken with"
        )
    distorted = camera if camera is not None and camera.has_distortion else None
    image = image.astype(np.float32, copy=False)
    u8, _, _ = tone_map_u8(image)
    corners, ids = decode_markers(u8, layout, settings)
    rejections: list[Rejection] = []
    counts: dict[int, int] = {}
    for i in ids:
        counts[i] = counts.get(i, 0) + 1

    def to_image(uv: np.ndarray) -> np.ndarray:  # (N, 2) ideal pixels -> image pixels
        return uv if distorted is None else distorted.pixel_from_ideal_pixel(uv)

    candidates: list[_Candidate] = []
    for i, c in zip(ids, corners):
        c = np.asarray(c, dtype=float).reshape(4, 2)
        centre_marker = c.mean(axis=0)
        if not 0 <= i < n_targets:
            rejections.append(Rejection(i, *centre_marker, f"id {i} outside the test object's 0..{n_targets - 1}"))
            continue
        if counts[i] > 1:
            rejections.append(Rejection(i, *centre_marker, f"id {i} decoded {counts[i]} times: ambiguous"))
            continue
        c_ideal = c if distorted is None else distorted.ideal_pixel_from_pixel(c)
        h = homography_image_from_plate(c_ideal, layout)
        try:
            centre0, m0 = ellipse_from_conic(circle_image_conic(h, layout.disc_radius_m))
        except (ValueError, np.linalg.LinAlgError):
            rejections.append(Rejection(i, *centre_marker, "marker homography gives no disc ellipse"))
            continue
        black_m, white_m = marker_levels(image, h, layout, distorted)
        rho0 = math.sqrt(abs(np.linalg.det(m0)))
        # black surround between the disc edge and the marker's quiet zone, in px along the plate's a axis
        gap_m = layout.quiet_min_m[0] - layout.disc_radius_m
        outer_limit = 0.8 * gap_m / layout.disc_radius_m * rho0
        fit = fit_disc(image, centre0, m0, settings, outer_limit, black_m, white_m - black_m, distorted, refit=False)
        if fit is None:
            at = to_image(apply_h(h, np.zeros((1, 2))))[0]
            rejections.append(Rejection(i, *at, "disc window not inside the image (partial)"))
            continue
        h_ecc, decisive = h, False
        if eccentricity == "pose":
            pose = pose_homography(c_ideal, layout, camera.k_matrix)
            if pose is not None:
                h_ecc, decisive = pose
        candidates.append(_Candidate(i, h_ecc, fit, centre0, m0, white_m - black_m, decisive, c_ideal))

    if settings.weighted:
        width = pooled_edge_width_px([c.fit for c in candidates], settings)
        for cand in candidates:
            cand.fit = refit_weighted(cand.fit, settings, width)
    fits_ok = [c.fit.residual_rms for c in candidates if c.fit.converged and np.isfinite(c.fit.residual_rms)]
    noise = float(np.median(fits_ok)) if fits_ok else float("nan")
    # the eccentricity: for a tilted disc, which plate normal (consensus over the image's tilted discs), and the
    # image of the circle's centre as the pole of that plane's vanishing line
    tilt: dict[int, tuple[float, float, np.ndarray | None, np.ndarray | None]] = {}  # + normals, conic
    for k, cand in enumerate(candidates):
        try:
            anisotropy, sigma_aniso, significant = _anisotropy(cand.fit, camera, settings)
            conic = normals = None
            if eccentricity == "pose" and significant:
                conic = conic_from_ellipse(cand.fit.centre_px, cand.fit.m_px)
                normals = _disc_normals(conic, cand.fit.centre_px, camera.k_matrix)
        except (np.linalg.LinAlgError, ValueError):
            continue
        tilt[k] = (anisotropy, sigma_aniso, normals, conic)
    tilted_ids = [k for k, t in tilt.items() if t[2] is not None]
    chosen = dict(zip(tilted_ids, consensus_choice([tilt[k][2] for k in tilted_ids])))
    detections = []
    for k, cand in enumerate(candidates):
        fit, p = cand.fit, cand.fit.params
        try:
            if k not in tilt:
                raise np.linalg.LinAlgError
            anisotropy, sigma_aniso, normals, conic = tilt[k]
            if eccentricity == "homography":
                centre = fit.centre_px - eccentricity_px(cand.h, layout.disc_radius_m)
            elif normals is None:
                centre = fit.centre_px.copy()
            else:
                n = _pick_normal(normals, chosen.get(k), cand, camera.k_matrix)
                centre = centre_from_normal(conic, camera.k_matrix, n)
            eig = np.linalg.eigvalsh(fit.m_px)
        except np.linalg.LinAlgError:
            rejections.append(
                Rejection(cand.target_id, *to_image(cand.centre0[None])[0], "fit gave a degenerate ellipse")
            )
            continue
        uv = to_image(centre[None])[0]
        reason = rejection_reason(fit, cand.centre0, cand.m0, cand.marker_contrast, noise, settings)
        if reason is not None and reason.test in PREDICTION_TESTS:
            # the fit disagrees with the marker's prediction: a corner moved by a partly covered quiet ring
            # misplaces the whole homography, so judge the fit against each three-corner prediction as well
            for centre_alt, m_alt in leave_one_out_discs(cand.corners, layout):
                if rejection_reason(fit, centre_alt, m_alt, cand.marker_contrast, noise, settings) is None:
                    reason = None
                    break
        if reason is not None:
            rejections.append(Rejection(cand.target_id, float(uv[0]), float(uv[1]), reason.text))
            continue
        cov_px2, m_px = fit.cov_px2, fit.m_px
        if distorted is not None:  # the covariance in image pixels: through d(image px) / d(ideal px)
            back = np.linalg.inv(distorted.ideal_pixel_jacobian(uv[None])[0])
            cov_px2 = back @ fit.cov_px2 @ back.T
            # the ellipse {c + back M n} is {c + S n} with S the symmetric square root of (back M)(back M)^T
            m_px = sym_sqrt(back @ m_px @ m_px.T @ back.T)
        quality = {
            "radius_px": math.sqrt(abs(np.linalg.det(fit.m_px))),
            "axis_ratio": float(eig.min() / eig.max()),
            "edge_width_px": float(p[7]),
            "contrast": float(p[6]),
            "background": float(p[5]),
            "residual_rms": fit.residual_rms,
            "residual_snr": float(p[6] / max(fit.residual_rms, 1e-12)),
            "max_sector_rms": float(fit.sector_rms.max()),
            "anisotropy_px": anisotropy,
            "anisotropy_snr": anisotropy / max(sigma_aniso, 1e-15),
            "pose_decisive": float(cand.decisive),
            "normal_by_consensus": float(chosen.get(k) is not None),
            "ecc_u_px": float(fit.centre_px[0] - centre[0]),
            "ecc_v_px": float(fit.centre_px[1] - centre[1]),
            "n_pixels": fit.n_pixels,
        }
        detections.append(Detection(cand.target_id, float(uv[0]), float(uv[1]), cov_px2, quality,
                                    ideal_px=np.asarray(centre, dtype=float), cov_ideal_px2=fit.cov_px2,
                                    m_px=m_px))  # fmt: skip
    detections.sort(key=lambda d: d.target_id)
    return ImageDetections(detections, rejections, image.shape, noise, len(ids))
