"""Reading images for detection: any EXR / PNG / TIFF / JPEG as one linear float channel, and the 8-bit
tone-mapped copy that ArUco needs (it wants 8-bit single channel; the fit uses the linear image)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import OpenEXR

from ..errors import DetectError

IMAGE_SUFFIXES = (".exr", ".png", ".tif", ".tiff", ".jpg", ".jpeg")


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
        try:
            raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        except cv2.error as exc:  # e.g. a header claiming more than OpenCV's 2^30-pixel limit (a decompression bomb)
            raise DetectError(
                f"{path}: expected a {suffix[1:].upper()} image OpenCV can read, found it refused: "
                f"{str(exc).strip().splitlines()[-1]}; fix: check the file (its header may claim a huge size)"
            ) from None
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
    the median is the background level and its noise is clipped symmetrically; in a mostly light image the median
    of its dark pixels), white at the 90th percentile of the bright pixels (robust to hot pixels and to images
    that are mostly background, as ROI renders).
    Returns (u8, black, white) in the image's units."""
    sub = image[::4, ::4] if image.size > 4_000_000 else image
    black = float(np.median(sub))
    top = float(np.percentile(sub, 99.99))
    floor = float(np.percentile(sub, 0.01))
    if black > floor + 0.5 * (top - floor):
        # A mostly light image (plates on a white wall, a printed sheet): its median is the wall, not the black of
        # the plates, and would clip every marker to black. The dark pixels' own level takes its place. Rendered
        # fields are mostly black background and never come here.
        black = float(np.percentile(sub[sub < floor + 0.5 * (top - floor)], 50.0))
    bright = sub[sub > black + 0.25 * (top - black)]
    white = float(np.percentile(bright, 90.0)) if bright.size else top
    if not white > black:
        white = black + 1.0
    scaled = (image - black) * (255.0 / (white - black))
    return np.clip(scaled + 0.5, 0, 255).astype(np.uint8), black, white
