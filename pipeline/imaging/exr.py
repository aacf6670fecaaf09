"""Linear float32 images on disk: single-channel EXR written and read bitwise, and the sRGB PNG view."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import OpenEXR

from ..errors import RenderError
from ..runfolder import atomic_path


def write_exr(path: Path, image: np.ndarray) -> None:
    """float32 single-channel ("Y") EXR, ZIP-compressed (lossless), written atomically."""
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path) as tmp:
        with OpenEXR.File(header, {"Y": np.ascontiguousarray(image, dtype=np.float32)}) as f:
            f.write(str(tmp))


def read_exr(path: str | Path) -> np.ndarray:
    """(H, W) float32 from an image.exr written by this stage."""
    path = Path(path)
    if not path.is_file():
        raise RenderError(f"{path}: expected an EXR image, found nothing; fix: run `python -m pipeline render`")
    with OpenEXR.File(str(path)) as f:
        channels = f.channels()
        if "Y" not in channels:
            raise RenderError(f"{path}: expected a 'Y' channel, found {sorted(channels)}; fix: re-render it")
        return np.array(channels["Y"].pixels, dtype=np.float32)


def display_png(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 sRGB-encoded view of a linear image clipped to [0, 1] (for eyes, not for measurement).
    A 16-bit lookup table keeps this fast on 137-Mpixel frames."""
    x = np.linspace(0.0, 1.0, 65536)
    lut = np.round(255 * np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)).astype(np.uint8)
    idx = np.empty(image.shape, dtype=np.uint16)
    np.multiply(np.clip(image, 0.0, 1.0), 65535.0, out=idx, casting="unsafe")
    return lut[idx]


def write_png(path: Path, image: np.ndarray) -> None:
    with atomic_path(path, suffix=".png") as tmp:
        if not cv2.imwrite(str(tmp), display_png(image), [cv2.IMWRITE_PNG_COMPRESSION, 1]):
            raise RenderError(f"{path}: could not write the PNG view; fix: check the disk and permissions")
