"""Cameras in OpenCV's FileStorage YAML (what cv2.FileStorage and OpenCV's calibration samples read and write):
camera_matrix, distortion_coefficients, image_width, image_height, and further scalars or matrices.

Writing goes through cv2.FileStorage itself (in memory), so the file is what OpenCV reads back (its YAML
header and !!opencv-matrix tags included); the caller writes the text atomically.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .model import CameraError

REQUIRED = ("camera_matrix", "distortion_coefficients", "image_width", "image_height")


def camera_yaml_text(k_matrix: np.ndarray, dist: np.ndarray, width_px: int, height_px: int, **extra) -> str:
    """FileStorage YAML of a camera: K (3, 3), dist (n,) as a 1 x n matrix, the image size, and each extra entry
    (a float, int, str or array) under its own name."""
    fs = cv2.FileStorage("camera.yaml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    fs.write("image_width", int(width_px))
    fs.write("image_height", int(height_px))
    fs.write("camera_matrix", np.asarray(k_matrix, dtype=np.float64))
    fs.write("distortion_coefficients", np.asarray(dist, dtype=np.float64).reshape(1, -1))
    for name, value in extra.items():
        if isinstance(value, np.ndarray):
            fs.write(name, np.asarray(value, dtype=np.float64))
        elif isinstance(value, bool | int | np.integer):
            fs.write(name, int(value))
        elif isinstance(value, str):
            fs.write(name, value)
        else:
            fs.write(name, float(value))
    return fs.releaseAndGetString()


def rig_yaml_text(reference: str, camera: str, rotation: np.ndarray, translation: np.ndarray) -> str:
    """FileStorage YAML of a rig member's pose relative to its reference camera: R (3, 3) and T (3, 1), x_camera =
    R x_reference + T (what cv2.stereoCalibrate returns), with both cameras' names."""
    fs = cv2.FileStorage("rig.yaml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    fs.write("reference", reference)
    fs.write("camera", camera)
    fs.write("R", np.asarray(rotation, dtype=np.float64))
    fs.write("T", np.asarray(translation, dtype=np.float64).reshape(3, 1))
    return fs.releaseAndGetString()


def read_camera_file(path: Path) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """(K (3, 3), dist (n,), (width, height)) from an OpenCV FileStorage file (YAML, XML or JSON). Raises
    CameraError naming a missing entry or a file OpenCV cannot parse."""
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise CameraError(
            f"{path}: expected an OpenCV FileStorage camera file, found one OpenCV cannot parse "
            f"({str(exc).strip().splitlines()[-1]}); fix: write it with cv2.FileStorage"
        ) from None
    try:
        if not fs.isOpened():
            raise CameraError(f"{path}: expected a readable OpenCV FileStorage file, found it cannot be opened")
        missing = [n for n in REQUIRED if fs.getNode(n).empty()]
        if missing:
            raise CameraError(
                f"{path}: expected the entries {', '.join(REQUIRED)}, found none for {', '.join(missing)}; fix: "
                "add them (OpenCV's calibration sample writes all four)"
            )
        k = fs.getNode("camera_matrix").mat()
        dist = fs.getNode("distortion_coefficients").mat()
        size = (int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real()))
    finally:
        fs.release()
    if k is None or k.shape != (3, 3) or dist is None or not np.all(np.isfinite(k)) or not np.all(np.isfinite(dist)):
        raise CameraError(
            f"{path}: expected a finite 3 x 3 camera_matrix and distortion_coefficients, found "
            f"{None if k is None else k.shape} and {None if dist is None else dist.shape}"
        )
    if min(size) < 1:
        raise CameraError(f"{path}: expected image_width and image_height >= 1, found {size}")
    return k.astype(float), dist.astype(float).ravel(), size
