"""detections.csv / rejections.csv rows of an image's detections, and truth.csv read back for evaluation."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..camera.model import CameraModel
from ..errors import DetectError
from .detector import ImageDetections
from .images import IMAGE_SUFFIXES

# x_mm, z_mm: ideal (distortion-free) film coordinates from the principal point, what adjustments use;
# sigma_x_um, sigma_z_um, rho_xz: their covariance (µm and a correlation, so that 6 decimals keep 4-6 significant
# digits where mm would keep 2); u_px, v_px: where the centre lies in the image itself
DETECTION_COLUMNS = (
    "target_id", "u_px", "v_px", "sigma_u_px", "sigma_v_px", "cov_uv_px2", "x_mm", "z_mm",
    "radius_px", "axis_ratio", "edge_width_px", "contrast", "background", "residual_rms", "residual_snr",
    "max_sector_rms", "anisotropy_px", "anisotropy_snr", "pose_decisive", "normal_by_consensus", "ecc_u_px",
    "ecc_v_px", "n_pixels",
    "sigma_x_um", "sigma_z_um", "rho_xz",
)  # fmt: skip
REJECTION_COLUMNS = ("target_id", "u_px", "v_px", "reason")


def detection_rows(result: ImageDetections, camera: CameraModel | None = None) -> list[dict[str, object]]:
    """detections.csv rows (DETECTION_COLUMNS). camera: the model the image was detected with (its ideal film
    coordinates); without it x_mm, z_mm and their covariance are left empty."""
    rows = []
    for d in result.detections:
        ideal = d.ideal_px if d.ideal_px is not None else np.array([d.u_px, d.v_px])
        cov_i = d.cov_ideal_px2 if d.cov_ideal_px2 is not None else d.cov_px2
        if camera is not None:
            x_mm, z_mm = camera.film_from_pixel(ideal[None])[0]
            pitch = camera.pixel_pitch_mm
            film_cov = np.array([[cov_i[0, 0], -cov_i[0, 1]], [-cov_i[0, 1], cov_i[1, 1]]]) * pitch**2  # z = -v
        else:
            x_mm = z_mm = float("nan")
            film_cov = np.full((2, 2), np.nan)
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
        sx, sz = np.sqrt(film_cov[0, 0]), np.sqrt(film_cov[1, 1])
        row.update({"sigma_x_um": float(sx * 1e3), "sigma_z_um": float(sz * 1e3),
                    "rho_xz": float(film_cov[0, 1] / (sx * sz))})  # fmt: skip
        rows.append(row)
    return rows


def rejection_rows(result: ImageDetections) -> list[dict[str, object]]:
    return [{"target_id": r.target_id, "u_px": float(r.u_px), "v_px": float(r.v_px), "reason": r.reason}
            for r in result.rejections]  # fmt: skip


def read_truth(path: Path) -> dict[str, np.ndarray] | None:
    """truth.csv as arrays (None when absent: real photographs have no truth)."""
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
    for key in ("target_id", "u_px", "v_px", "visible"):
        if out[key].dtype.kind != "f" or (key in ("target_id", "visible") and not np.isfinite(out[key]).all()):
            bad = next(v for v in out[key] if not _is_number(v))
            raise DetectError(
                f"{path}: expected numbers in column {key}, found {str(bad)[:40]!r}; fix: re-render the exposure"
            )
    return out


def _is_number(value) -> bool:
    try:
        return np.isfinite(float(value))
    except ValueError:
        return False


def find_image(folder: Path) -> Path | None:
    """The exposure's image: image.exr (linear float, preferred), else the first image.* we can read."""
    for suffix in IMAGE_SUFFIXES:
        p = folder / f"image{suffix}"
        if p.is_file():
            return p
    return None
