"""The cameras of a config (pipeline/config.py reads them): interior orientation, distortion, sensor sampling, the
presets C-120 and P-31, and the bounds on all of it. Validated at the boundary like the rest of the config;
docs/config.md gives the ranges."""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field, field_validator, model_validator

from .camera.model import CameraModel
from .config_model import ConfigModel

# A principal distance beyond 10 m, a film side beyond 1 m or a pixel beyond 1 mm is a unit mistake (m for mm,
# mm for um), not a camera.
MAX_PRINCIPAL_DISTANCE_MM = 10_000.0
MAX_FORMAT_MM = 1_000.0
MAX_PIXEL_PITCH_UM = 1_000.0
# Pixels of one image (the covered film area at the camera's pitch): the paper's largest frame, 11,700 x 11,700 =
# 137 Mpx, takes 1.6 GB to render full frame (docs/render.md); 1,000 Mpx stays below the 2^31 elements that OpenCV
# indexes with 32-bit integers. More is a pitch or unit mistake.
MAX_IMAGE_PIXELS = 1_000_000_000


class Distortion(ConfigModel):
    """Brown–Conrady lens distortion on film coordinates in mm from the principal point (radial k1 mm^-2, k2
    mm^-4, k3 mm^-6; decentring p1, p2 mm^-1) and the affinity b1, b2 (camera/model.py gives the equations).

    The render stage images through it; the detector removes it, so adjustments and predictions work in ideal
    (pinhole) film coordinates.
    """

    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    b1: float = Field(default=0.0, gt=-1, description="x scale 1 + b1 of the affinity, which must stay positive")
    b2: float = 0.0


def image_size_px(film_mm: tuple[float, float], pixel_pitch_um: float) -> tuple[int, int]:
    """(width, height) in pixels of a film area at a pitch, rounded as camera.model.CameraModel.of does."""
    pitch_mm = pixel_pitch_um * 1e-3
    return int(round(film_mm[0] / pitch_mm)), int(round(film_mm[1] / pitch_mm))


def check_image_size(film_mm: tuple[float, float], pixel_pitch_um: float, what: str) -> None:
    """Raise ValueError unless the film area `what` images to at least 1 x 1 and at most MAX_IMAGE_PIXELS pixels."""
    w, h = image_size_px(film_mm, pixel_pitch_um)
    if min(w, h) < 1 or w * h > MAX_IMAGE_PIXELS:
        raise ValueError(
            f"expected {what} of 1 to {MAX_IMAGE_PIXELS / 1e6:g} Mpx, found {w} x {h} px ({film_mm[0]:g} x "
            f"{film_mm[1]:g} mm at {pixel_pitch_um:g} um); fix: check pixel_pitch_um (micrometres) and the film "
            "size (millimetres)"
        )


def check_distortion(camera: CameraConfig, film_mm: tuple[float, float], what: str, n: int = 33) -> None:
    """Raise ValueError unless the lens distortion maps the film area `what` (w, h mm about the format centre) one
    to one: the determinant of d(image film)/d(ideal film) (camera/model.py) finite and positive on an n x n grid
    over it. A lens whose distortion folds the image over (barrel k1 < -1 / (3 r^2) inside the format) or
    overflows has no inverse, and the detector could not remove it."""
    w, h = film_mm
    x, z = np.meshgrid(np.linspace(-w / 2, w / 2, n), np.linspace(-h / 2, h / 2, n))
    film = np.column_stack([x.ravel(), z.ravel()]) - np.asarray(camera.principal_point_mm)
    with np.errstate(all="ignore"):
        det = np.linalg.det(CameraModel.of(camera, film_mm).distortion_jacobian(film))
    bad = ~(np.isfinite(det) & (det > 0))
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(
            f"expected {what} whose distortion maps the film one to one (Jacobian determinant finite and > 0), "
            f"found {det[k]:.3g} at film ({film[k, 0]:.3g}, {film[k, 1]:.3g}) mm from the principal point; fix: "
            "check the coefficients and their units (k1 mm^-2, k2 mm^-4, k3 mm^-6, p1 p2 mm^-1)"
        )


class CameraConfig(ConfigModel):
    """A metric camera: interior orientation and sensor sampling."""

    name: str
    principal_distance_mm: float = Field(gt=0, le=MAX_PRINCIPAL_DISTANCE_MM)
    format_mm: tuple[float, float]
    pixel_pitch_um: float = Field(default=10.0, gt=0, le=MAX_PIXEL_PITCH_UM)
    principal_point_mm: tuple[float, float] = (0.0, 0.0)
    distortion: Distortion = Distortion()

    @field_validator("format_mm")
    @classmethod
    def _positive_format(cls, v: tuple[float, float]) -> tuple[float, float]:
        if min(v) <= 0 or max(v) > MAX_FORMAT_MM:
            raise ValueError(
                f"expected a positive width and height in mm (at most {MAX_FORMAT_MM:g} each), e.g. [80, 60]"
            )
        return v

    @model_validator(mode="after")
    def _inside_the_format(self) -> CameraConfig:
        (w, h), (x, z) = self.format_mm, self.principal_point_mm
        if abs(x) > w / 2 or abs(z) > h / 2:
            raise ValueError(
                f"camera {self.name!r}: expected principal_point_mm inside the format (|x| <= {w / 2:g}, |z| <= "
                f"{h / 2:g} mm: the offset from the format centre), found {list(self.principal_point_mm)}; fix: "
                "give the offset in mm from the format centre"
            )
        check_image_size(self.format_mm, self.pixel_pitch_um, f"camera {self.name!r}: an image")
        check_distortion(self, self.format_mm, f"camera {self.name!r}: a lens")
        return self


CAMERA_PRESETS: dict[str, dict[str, Any]] = {
    # Wild C-120 stereometric camera (fixed 1.2 m base), as described in the source paper.
    "C-120": {"principal_distance_mm": 64.0, "format_mm": (80.0, 60.0)},
    # Wild P-31 metric camera.
    "P-31": {"principal_distance_mm": 100.0, "format_mm": (117.0, 90.0)},
}


def expand_presets(cameras: Any) -> Any:
    """`cameras:` with every `preset: NAME` replaced by the preset's fields under the camera's own, and each camera
    named by its key (the mapping as pydantic then validates it; anything else is left to it)."""
    if not isinstance(cameras, dict):
        return cameras
    out: dict[str, Any] = {}
    for key, spec in cameras.items():
        if isinstance(spec, dict):
            spec = dict(spec)
            preset = spec.pop("preset", None)
            if preset is not None:
                if not isinstance(preset, str) or preset not in CAMERA_PRESETS:
                    shown = repr(preset) if len(repr(preset)) <= 80 else repr(preset)[:77] + "..."
                    raise ValueError(
                        f"camera {key!r}: expected preset one of {sorted(CAMERA_PRESETS)}, found {shown}; fix: "
                        "name a preset, or give every field"
                    )
                spec = {**CAMERA_PRESETS[preset], **spec}
            spec.setdefault("name", str(key))
        out[str(key)] = spec
    return out
