"""The config of `python -m pipeline photos`: real (or rendered) photographs of a test field, the camera(s) that took
them, the field's known geometry, and what to hold out as check points. Validated at the boundary like the
project's own config (config.py); docs/photos.md gives every key. Paths are relative to the config file and are
checked here: each must name an existing image file (the stage never builds a path from text it did not check).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from .config_camera import CameraConfig
from .config_file import read_config_yaml
from .config_model import ConfigModel
from .errors import ConfigError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr", ".bmp")
MAX_PHOTOS = 2000
# The parameters a self-calibration may free, by the names a user writes; each maps to INTRINSICS of
# adjustment/self_calibration.py.
FREE_NAMES = ("c", "pp", "k1", "k2", "k3", "p1", "p2", "b1", "k4", "k5", "k6")
DEFAULT_FREE = ("c", "pp", "k1", "k2", "k3", "p1", "p2")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


class PhotoEntry(ConfigModel):
    """One photo (`path`) or every file a pattern matches (`glob`, sorted by name), relative to the config file;
    `camera` names the camera that took it (default: the only one); `station` pairs the photos of a rig (default:
    the digits of the file name, so left07.jpg and right07.jpg are one station)."""

    path: str | None = None
    glob: str | None = None
    camera: str | None = None
    station: str | None = None

    @model_validator(mode="after")
    def _one_of(self) -> PhotoEntry:
        if (self.path is None) == (self.glob is None):
            raise ValueError("expected exactly one of `path` or `glob` per photo entry; fix: write {path: a.jpg}")
        if self.glob is not None and self.station is not None:
            raise ValueError("a `glob` entry cannot name one `station` for several photos; fix: list them by path")
        return self


class PhotoCamera(ConfigModel):
    """A camera of the photos: `calibrate: true` adjusts the parameters in `free` (start values from `file` or
    `block` when given, else from the images); `file` is an OpenCV FileStorage (camera_matrix,
    distortion_coefficients, image_width, image_height); `block` is this project's camera block (config.md)."""

    calibrate: bool = False
    free: tuple[Literal["c", "pp", "k1", "k2", "k3", "p1", "p2", "b1", "k4", "k5", "k6"], ...] = DEFAULT_FREE
    file: str | None = None
    block: CameraConfig | None = None
    pixel_pitch_um: float | None = Field(default=None, gt=0, le=1000)

    @model_validator(mode="after")
    def _source(self) -> PhotoCamera:
        if self.file is not None and self.block is not None:
            raise ValueError("expected at most one of `file` and `block`; fix: keep the one that holds the camera")
        if not self.calibrate and self.file is None and self.block is None:
            raise ValueError(
                "expected `calibrate: true`, a `file` or a `block`; fix: write {calibrate: true} to calibrate from "
                "the photos"
            )
        if len(set(self.free)) != len(self.free):
            raise ValueError(f"free: expected each parameter once, found {list(self.free)}")
        return self


class BoardConfig(ConfigModel):
    """An OpenCV calibration board. squares: (W, H) squares across and down (a chessboard of W x H squares has
    (W - 1) x (H - 1) inner corners); for circles the circles across and down; square_m the square side (circles:
    their spacing), marker_m the ArUco side (charuco)."""

    type: Literal["chessboard", "charuco", "circles"]
    squares: tuple[int, int]
    square_m: float = Field(gt=0, le=100)
    marker_m: float = Field(default=0.0, ge=0)
    dictionary: str = "DICT_4X4_50"
    asymmetric: bool = False
    legacy: bool = False

    @field_validator("squares")
    @classmethod
    def _squares(cls, v: tuple[int, int]) -> tuple[int, int]:
        if min(v) < 2 or max(v) > 200:
            raise ValueError(f"expected 2 to 200 squares (or circles) per side, found {list(v)}")
        return v

    @model_validator(mode="after")
    def _marker(self) -> BoardConfig:
        if self.type == "charuco" and not 0 < self.marker_m < self.square_m:
            raise ValueError(
                f"charuco: expected 0 < marker_m < square_m = {self.square_m}, found marker_m = {self.marker_m}; "
                "fix: give the printed marker side"
            )
        return self


class PlatesConfig(ConfigModel):
    """This project's target plates (a disc with an ArUco marker), of disc diameter target_diameter_m."""

    target_diameter_m: float = Field(gt=0, le=10)


class TestFieldConfig(ConfigModel):
    """The field's known geometry: a board, or a CSV of surveyed targets (`points_csv`, columns id, X_m, Y_m, Z_m,
    sigma_m, role) imaged as this project's `plates`."""

    board: BoardConfig | None = None
    points_csv: str | None = None
    plates: PlatesConfig | None = None

    @model_validator(mode="after")
    def _one(self) -> TestFieldConfig:
        if (self.board is None) == (self.points_csv is None):
            raise ValueError("expected exactly one of `board` or `points_csv`; fix: describe the field one way")
        if self.points_csv is not None and self.plates is None:
            raise ValueError(
                "points_csv: expected `plates: {target_diameter_m: ...}`, the size of the printed plates, found "
                "none; fix: give the disc diameter the plates were printed with"
            )
        return self


class CheckPointsConfig(ConfigModel):
    """Check points held out of the control: `ids` by name, or a `share` of the points spread over the field.
    A points_csv with role `check` rows uses those instead."""

    share: float = Field(default=0.1, ge=0, lt=1)
    ids: tuple[int, ...] | None = None


class RigConfig(ConfigModel):
    """Photos taken in pairs (or more) by one rigid rig: the cameras in it, the first the rig's reference."""

    cameras: tuple[str, ...] = Field(min_length=2)


class TwinConfig(ConfigModel):
    """The synthetic twin: the estimated network rendered (Mitsuba) and measured and adjusted again. spp: samples
    per pixel (a power of two); blur_sigma_px: the optics' Gaussian blur; the sensor is the project's default
    (docs/render.md); seed: the noise's."""

    spp: int = Field(default=16, ge=1, le=1024)
    blur_sigma_px: float = Field(default=0.7, ge=0, le=20)
    seed: int = Field(default=0, ge=0)

    @field_validator("spp")
    @classmethod
    def _power_of_two(cls, v: int) -> int:
        if v & (v - 1):
            raise ValueError(f"expected a power of two, found {v}")
        return v


class PhotosConfig(ConfigModel):
    """The whole config of the photos command; `base_dir` (not a key) is the config file's folder."""

    name: str = "photos"
    photos: tuple[PhotoEntry, ...] = Field(min_length=1)
    cameras: dict[str, PhotoCamera]
    test_field: TestFieldConfig
    check_points: CheckPointsConfig = CheckPointsConfig()
    rig: RigConfig | None = None
    image_sigma_px: float | None = Field(default=None, gt=0, le=100)
    rejection_k: float = Field(default=4.0, ge=2.5, le=100)
    min_points: int = Field(default=8, ge=4)
    twin: TwinConfig | None = None

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not _NAME.match(v):
            raise ValueError(f"expected a name of letters, digits, '_', '.' or '-', found {v!r}")
        return v

    @field_validator("cameras")
    @classmethod
    def _cameras(cls, v: dict[str, PhotoCamera]) -> dict[str, PhotoCamera]:
        if not v:
            raise ValueError("expected at least one camera")
        for name in v:
            if not _NAME.match(name):
                raise ValueError(f"camera name: expected letters, digits, '_', '.' or '-', found {name!r}")
        return v

    @model_validator(mode="after")
    def _references(self) -> PhotosConfig:
        for entry in self.photos:
            if entry.camera is None and len(self.cameras) > 1:
                raise ValueError(
                    f"photo {entry.path or entry.glob}: expected `camera:` (there are {len(self.cameras)} cameras: "
                    f"{sorted(self.cameras)}), found none"
                )
            if entry.camera is not None and entry.camera not in self.cameras:
                raise ValueError(
                    f"photo {entry.path or entry.glob}: expected a camera of {sorted(self.cameras)}, found "
                    f"{entry.camera!r}"
                )
        if self.rig is not None:
            unknown = [c for c in self.rig.cameras if c not in self.cameras]
            if unknown or len(set(self.rig.cameras)) != len(self.rig.cameras):
                raise ValueError(
                    f"rig.cameras: expected distinct cameras of {sorted(self.cameras)}, found {list(self.rig.cameras)}"
                )
        return self


def _resolve(base: Path, text: str, what: str) -> Path:
    path = (base / text).resolve()
    if not path.is_file():
        raise ConfigError(f"{what}: expected a file at {text!r} (relative to {base}), found nothing; fix: check it")
    return path


def photo_paths(config: PhotosConfig, base: Path) -> list[tuple[Path, str, str]]:
    """(path, camera, station) of every photo, in the config's order, each path checked to be an image file.
    station defaults to the digits of the file's stem (the photo's own name when it has none)."""
    out: list[tuple[Path, str, str]] = []
    only = next(iter(config.cameras))
    for entry in config.photos:
        if entry.path is not None:
            paths = [_resolve(base, entry.path, "photos")]
        else:
            paths = sorted(p.resolve() for p in base.glob(entry.glob) if p.is_file())
            if not paths:
                raise ConfigError(
                    f"photos: glob {entry.glob!r} (relative to {base}) matched no file; fix: check the pattern"
                )
        for p in paths:
            if p.suffix.lower() not in IMAGE_SUFFIXES:
                raise ConfigError(
                    f"photos: expected an image ({', '.join(IMAGE_SUFFIXES)}), found {p.name}; fix: list images only"
                )
            digits = "".join(re.findall(r"\d+", p.stem))
            station = entry.station if entry.station is not None else (digits or p.stem)
            out.append((p, entry.camera or only, station))
    if len(out) > MAX_PHOTOS:
        raise ConfigError(f"photos: expected at most {MAX_PHOTOS} photos, found {len(out)}; fix: split the job")
    seen = set()
    for p, _, _ in out:
        if p in seen:
            raise ConfigError(f"photos: expected each photo once, found {p.name} twice; fix: remove the repeat")
        seen.add(p)
    return out


def side_file(config_base: Path, text: str, what: str) -> Path:
    """A file the config names (camera file, points_csv), resolved against the config's folder and checked."""
    return _resolve(config_base, text, what)


def load_photos_config(path: str | Path) -> tuple[PhotosConfig, Path]:
    """Read and validate a photos config; returns it with the folder its paths are relative to."""
    path = Path(path)
    data = read_config_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of keys (photos, cameras, test_field, ...), found {data!r}")
    if "camera" in data:
        if "cameras" in data:
            raise ConfigError(f"{path}: expected `camera` or `cameras`, found both; fix: keep one")
        data = dict(data)
        data["cameras"] = {"camera": data.pop("camera")}
    try:
        config = PhotosConfig.model_validate(data)
    except ValidationError as exc:
        lines = []
        for err in exc.errors()[:10]:
            where = ".".join(str(p) for p in err["loc"]) or "(top level)"
            lines.append(f"  {where}: {err['msg']}")
        raise ConfigError(f"{path}: not a valid photos config:\n" + "\n".join(lines)) from None
    return config, path.resolve().parent


__all__ = [
    "BoardConfig",
    "DEFAULT_FREE",
    "FREE_NAMES",
    "PhotosConfig",
    "load_photos_config",
    "photo_paths",
    "side_file",
]
