"""Run configuration: YAML in, validated typed objects out.

The YAML is read once at the edge (`load_config`, through config_file.py's bounded safe loader) and validated
into frozen pydantic models; everything downstream trusts those objects. A bad file fails with a `ConfigError`
that names the key path, what was expected, what was found and the likely fix.

Frames and units (see docs/dataflow.md): object coordinates in metres in the paper's frame (X along the base,
Y the depth axis with the stations at Y0 > 0, Z up); film coordinates in millimetres from the principal point.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, ValidationError, field_validator, model_validator

from .camera.frames import cam_from_object
from .config_adjustment import MAX_PHOTOS, AdjustmentConfig, check_block_case
from .config_camera import (
    CAMERA_PRESETS,
    MAX_FORMAT_MM,
    CameraConfig,
    check_distortion,
    check_image_size,
    expand_presets,
)
from .config_camera import Distortion as Distortion  # re-exported: the config's names stay importable from here
from .config_file import read_config_yaml
from .config_geometry import check_bases, check_planes_in_front
from .config_model import ConfigModel
from .config_orientation import OrientationConfig, check_control
from .errors import ConfigError

AXES = ("X", "Y", "Z")
# Targets along one grid axis: 24 m at 1 cm spacing is 2,401; more is a mistake in stop or step, and would build
# millions of targets before anything else failed.
MAX_GRID_VALUES = 10_000
# Targets of the whole test object: each carries its own ArUco code, and the dictionary of scenes/three_plane.yaml
# (DICT_5X5_1000) has 1,000, so a larger object could be neither rendered nor identified; predict's occlusion test
# (every target against every plate of the other planes) would also grow with its square.
MAX_TARGETS = 1_000
# Target planes: the paper has 3; occlusion is tested plane against plane.
MAX_PLANES = 20
# Object coordinates (m): 10,000 km is no close-range layout, and keeps every product of coordinates finite.
MAX_COORDINATE_M = 1e7
# An image sigma (um) beyond 1 mm is a unit mistake.
MAX_SIGMA_UM = 1_000.0
Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)]
Angle = Annotated[float, Field(ge=-360, le=360)]
Count = Annotated[int, Field(ge=0)]
Sigma = Annotated[float, Field(gt=0, le=1e6)]  # a published standard deviation (mm): > 0 (ratios divide by it)
# The shortest base between two stations of a case (1 mm): shorter is a repeated station, not a stereo pair.
MIN_BASE_M = 1e-3
# A case name is one folder name (cases/<name>): no separators, no "." or "..", not hidden, not too long.
CASE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


def _safe_name(name: str) -> str:
    """`name` with every character a case name may not hold replaced by "-" (for the error's suggestion)."""
    safe = re.sub(r"[^A-Za-z0-9._-]+", "-", name).strip("-._")[:64]
    return safe or "case1"


class AxisRange(ConfigModel):
    """An inclusive, evenly spaced coordinate range in metres."""

    start: Coordinate
    stop: Coordinate
    step: float = Field(gt=0)

    @model_validator(mode="after")
    def _ordered(self) -> AxisRange:
        if self.stop < self.start:
            raise ValueError(f"expected stop >= start, found start={self.start}, stop={self.stop}")
        steps = (self.stop - self.start) / self.step  # in floats first: a step of 1e-320 makes it inf
        if not steps + 1e-9 < MAX_GRID_VALUES:  # count() > MAX_GRID_VALUES, without int() of an inf
            shown = str(self.count()) if steps < 1e15 else f"{steps:.3g}" if math.isfinite(steps) else "more than 1e308"
            raise ValueError(
                f"expected at most {MAX_GRID_VALUES} grid values along an axis, found {shown} (start {self.start}, "
                f"stop {self.stop}, step {self.step}); fix: check stop and step"
            )
        return self

    def count(self) -> int:
        """How many grid values the range holds (stop included when it falls on the grid, to 1e-9 steps)."""
        return int(math.floor((self.stop - self.start) / self.step + 1e-9)) + 1

    def values(self) -> np.ndarray:
        """(n,) the grid values start, start + step, ..., up to and including stop."""
        return self.start + self.step * np.arange(self.count())


class TestObjectConfig(ConfigModel):
    """Parallel target planes Y = const, each carrying a regular X × Z grid of circular targets."""

    planes_y_m: tuple[Coordinate, ...] = (0.0, 2.0, 3.0)
    x_m: AxisRange = AxisRange(start=0.0, stop=24.0, step=1.0)
    z_m: AxisRange = AxisRange(start=0.0, stop=14.0, step=2.0)
    target_diameter_m: float = Field(default=0.2, gt=0)

    @field_validator("planes_y_m", mode="before")
    @classmethod
    def _few_planes(cls, v: Any) -> Any:
        if isinstance(v, list | tuple) and len(v) > MAX_PLANES:
            raise ValueError(f"expected at most {MAX_PLANES} planes, found {len(v)}; fix: check the list")
        return v

    @field_validator("planes_y_m")
    @classmethod
    def _planes(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if len(v) == 0:
            raise ValueError("expected at least one plane, e.g. [0, 2, 3]")
        if len(set(v)) != len(v):
            raise ValueError(f"expected distinct plane positions, found duplicates in {list(v)}")
        return v

    @model_validator(mode="after")
    def _few_targets(self) -> TestObjectConfig:
        n = len(self.planes_y_m) * self.x_m.count() * self.z_m.count()
        if n > MAX_TARGETS:
            raise ValueError(
                f"expected at most {MAX_TARGETS} targets (each carries its own code of the marker dictionary's "
                f"{MAX_TARGETS}), found {len(self.planes_y_m)} planes x {self.x_m.count()} x {self.z_m.count()} = {n}; "
                "fix: a coarser grid (x_m.step, z_m.step) or fewer planes"
            )
        return self

    def target_points_m(self) -> np.ndarray:
        """(N, 3) object coordinates of the targets by id: plane by plane, then by Z row (bottom first), then by X
        column (left first). testfield/grid.build_test_object takes them from here, so that the control ids the
        config checks at the boundary are the targets' ids."""
        xs, zs = self.x_m.values(), self.z_m.values()
        zz, xx = np.meshgrid(zs, xs, indexing="ij")
        return np.concatenate([np.column_stack([xx.ravel(), np.full(xx.size, y), zz.ravel()]) for y in self.planes_y_m])


class SensorConfig(ConfigModel):
    """Sensor model applied to the linear rendered image (radiance 1.0 = white target), in this order:
    Gaussian blur, photon shot noise, read noise, saturation, quantisation (pipeline/sensor.py).

    The default is a plain digital sensor at a normal exposure: the white target collects 20,000 electrons, two
    thirds of a 10 µm pixel's 30,000 e- well (so nothing saturates), 10 e- read noise, 12-bit output over the
    well, no blur beyond the pixel's own area (a lens at f/8 blurs by sigma ~0.2 px at 10 µm, under the pixel
    box's 0.29 px). Its photon noise is what the detector's precision is judged against (the Cramér–Rao bound,
    docs/detect.md). A noise-free image: `white_e: null, read_noise_e: 0, bits: null`."""

    blur_sigma_px: float = Field(default=0.0, ge=0, description="optical blur, Gaussian sigma in pixels")
    white_e: float | None = Field(
        default=20000.0, gt=0, description="electrons collected for radiance 1.0 (white); enables shot noise"
    )
    full_well_e: float | None = Field(
        default=30000.0, gt=0, description="saturation and the ADC's full scale, electrons; null: no clipping"
    )
    read_noise_e: float = Field(default=10.0, ge=0, description="Gaussian read noise sigma in electrons")
    bits: int | None = Field(default=12, ge=1, le=24, description="quantise the full scale to 2^bits - 1 steps")

    @model_validator(mode="before")
    @classmethod
    def _full_well_is_saturation(cls, data):
        # full_well_e once meant the electrons for white; a config from then would silently clip at white
        if isinstance(data, dict) and "full_well_e" in data and "white_e" not in data:
            raise ValueError(
                f"full_well_e ({data['full_well_e']}) is the saturation level and needs white_e, the electrons "
                "collected for radiance 1.0 (white); fix: set both, e.g. white_e: 20000, full_well_e: 30000 "
                "(white_e: null for a noise-free sensor)"
            )
        return data

    @model_validator(mode="after")
    def _read_noise_needs_gain(self) -> SensorConfig:
        if self.read_noise_e > 0 and self.white_e is None:
            raise ValueError(
                "read_noise_e is in electrons and needs white_e (electrons per unit radiance); "
                "fix: set render.sensor.white_e, e.g. 20000"
            )
        return self

    @property
    def is_identity(self) -> bool:
        return self.blur_sigma_px == 0 and self.white_e is None and self.read_noise_e == 0 and self.bits is None


class RenderConfig(ConfigModel):
    """How the render stage turns the test object and the stations into images (docs/render.md)."""

    spp: int = Field(default=4, ge=1, le=1024, description="samples per pixel, a power of two")
    edge_spp: int = Field(
        default=4096,
        ge=0,
        le=16384,
        description="samples per pixel on the traced rim pixels (a power of two; 0 or <= spp: off): all of them "
        "with rim: traced, only those next to other features with rim: exact. Only they carry the render's "
        "sampling noise and the centre information (docs/render.md)",
    )
    rim: Literal["exact", "traced"] = Field(
        default="exact",
        description="exact: the pixels a disc rim crosses get the disc's exact covered area (Green's theorem along "
        "the rim's image, distortion included), free of sampling noise; traced: they are traced at edge_spp. "
        "Rim pixels that may hold anything else (an occluded disc, a plate outline nearby) are traced either way "
        "(docs/render.md)",
    )
    sampler: Literal["net", "independent"] = Field(
        default="net",
        description="net: per-pixel scrambled jittered Hammersley (0,m,2)-net, edge error ~1/spp; "
        "independent: uniform random, ~1/sqrt(spp)",
    )
    rfilter: Literal["box"] = Field(
        default="box", description="pixel filter: box = exact pixel-area integral (blur is the sensor model's job)"
    )
    roi: bool = Field(default=False, description="render only windows around the targets instead of full frames")
    roi_margin_px: int = Field(default=8, ge=0, description="extra pixels around each target plate in ROI mode")
    variant: Literal["auto", "cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb"] = "auto"
    seed: int = Field(default=0, ge=0)
    sensor: SensorConfig = SensorConfig()

    @field_validator("spp", "edge_spp")
    @classmethod
    def _power_of_two(cls, v: int) -> int:
        if v and v & (v - 1):
            lower = 1 << (v.bit_length() - 1)
            raise ValueError(f"expected a power of two (the sample net needs it), e.g. {lower} or {2 * lower}")
        return v


class StationConfig(ConfigModel):
    """An exposure station: projection centre and attitude.

    `rotation_deg` = (omega, phi, kappa) in degrees about the object X, Z and Y axes, applied in that order
    (see `cam_from_object`). All zero is the normal case: optical axis along -Y, film x along X, film z along Z.
    """

    position_m: tuple[Coordinate, Coordinate, Coordinate]
    rotation_deg: tuple[Angle, Angle, Angle] = (0.0, 0.0, 0.0)

    @property
    def cam_from_object(self) -> np.ndarray:
        """(3, 3) rotation taking object-frame vectors to camera-frame vectors (camera.frames.cam_from_object)."""
        return cam_from_object(self.rotation_deg)

    @property
    def is_level(self) -> bool:
        return all(abs(a) < 1e-12 for a in self.rotation_deg)


class PublishedCoverage(ConfigModel):
    """Stereo coverage on the farthest plane as printed (m, relative to station 1); null where illegible."""

    H1B: Coordinate | None = None
    H2B: Coordinate | None = None
    V1B: Coordinate | None = None
    V2B: Coordinate | None = None


class PublishedCase(ConfigModel):
    """Figures printed in a source paper for a case; compared with, never used as results."""

    source: str = ""
    n_points: tuple[Count, ...] | None = None
    coverage_m: PublishedCoverage | None = None
    sim_mm: tuple[Sigma, Sigma, Sigma] | None = None
    pro_mm: tuple[Sigma, Sigma, Sigma] | None = None
    pre_mm: tuple[Sigma, Sigma, Sigma] | None = None
    note: str = ""


class CaseConfig(ConfigModel):
    """A layout to photograph: two stations to predict, render, detect and triangulate (a stereo case), or 2 to
    MAX_PHOTOS with an `adjustment:` block, rendered, detected and adjusted as a strip or ring."""

    name: str
    camera: str
    stations: tuple[StationConfig, ...]
    coverage_mm: tuple[float, float] | None = Field(
        default=None, description="film area counted as covered, centred on the principal point; default: the format"
    )
    published: PublishedCase | None = None
    orientation: OrientationConfig = Field(
        default=OrientationConfig(), description="known (the stations) or from the photos with control points"
    )
    adjustment: AdjustmentConfig | None = Field(
        default=None, description="N >= 2 photos adjusted as a strip or ring (seed 002; docs/adjustment.md)"
    )

    @field_validator("name", mode="before")
    @classmethod
    def _name_as_text(cls, v: Any) -> Any:
        return str(v) if isinstance(v, int) else v

    @field_validator("name")
    @classmethod
    def _name_is_a_folder_name(cls, v: str) -> str:
        # the case's folder is cases/<name>: a name with "/" or "..", or an absolute one, would write elsewhere
        if not CASE_NAME.fullmatch(v):
            raise ValueError(
                "expected a case name of 1-64 letters, digits, '.', '_' or '-', starting with a letter or digit "
                f"(it names the case's folder, cases/<name>); fix: rename the case, e.g. {_safe_name(v)!r}"
            )
        return v

    @field_validator("stations", mode="before")
    @classmethod
    def _station_count(cls, v: Any) -> Any:
        if isinstance(v, (list, tuple)) and not 2 <= len(v) <= MAX_PHOTOS:
            raise ValueError(
                f"expected 2 stations (a stereo pair), or 2 to {MAX_PHOTOS} with an `adjustment:` block (a strip or "
                f"ring), found {len(v)}; fix: give two stations, or up to {MAX_PHOTOS} with an `adjustment:` block"
            )
        return v

    @model_validator(mode="after")
    def _stations_fit_the_case(self) -> CaseConfig:
        check_block_case(len(self.stations), self.adjustment, self.coverage_mm, self.published, self.orientation)
        check_bases([s.position_m for s in self.stations], MIN_BASE_M)
        return self

    @field_validator("coverage_mm")
    @classmethod
    def _positive_coverage(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        if v is not None and (min(v) <= 0 or max(v) > MAX_FORMAT_MM):
            raise ValueError(
                f"expected a positive width and height in mm (at most {MAX_FORMAT_MM:g} each), e.g. [117, 117]"
            )
        return v


class SimulationConfig(ConfigModel):
    # bounded so that a typo (1e12) is refused instead of filling memory: 10^7 trials of a few hundred points
    # is already hours and gigabytes
    trials: int = Field(default=10_000, ge=2, le=10_000_000)
    seed: int = Field(default=0, ge=0)


class CompareConfig(ConfigModel):
    """How measured accuracy is obtained from the detections (docs/dataflow.md, compare stage)."""

    comparator_sigma_um: float = Field(
        default=5.0, gt=0, le=MAX_SIGMA_UM, description="N(0, sigma) added in comparator mode"
    )
    comparator_repetitions: int = Field(default=20, ge=1, description="seeded repetitions in comparator mode")
    image_repetitions: int | Literal["auto"] = Field(
        default="auto",
        description="sensor-noise realisations in image mode; auto: enough points for a 95 % "
        "interval of measured / predicted within +-target_halfwidth",
    )
    target_halfwidth: float = Field(default=0.075, gt=0, lt=1)
    max_image_repetitions: int = Field(default=50, ge=1)
    seed: int = Field(default=0, ge=0)


class Config(ConfigModel):
    """A whole run."""

    name: str = "run"
    image_sigma_um: float = Field(default=5.0, gt=0, le=MAX_SIGMA_UM)
    simulation: SimulationConfig = SimulationConfig()
    compare: CompareConfig = CompareConfig()
    test_object: TestObjectConfig = TestObjectConfig()
    cameras: dict[str, CameraConfig] = Field(default_factory=dict)
    render: RenderConfig = RenderConfig()
    cases: tuple[CaseConfig, ...]

    @field_validator("cameras", mode="before")
    @classmethod
    def _expand_cameras(cls, v: Any) -> Any:
        """Custom cameras may start from a preset (`preset: P-31`) and override any field."""
        return expand_presets(v)

    @model_validator(mode="after")
    def _resolve(self) -> Config:
        names = [c.name for c in self.cases]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"expected unique case names, found duplicates {dupes}; fix: rename them")
        if not self.cases:
            raise ValueError("expected at least one case under `cases:`")
        known = set(CAMERA_PRESETS) | set(self.cameras)
        targets_m = self.test_object.target_points_m()
        n_planes = len(self.test_object.planes_y_m)
        plane = np.repeat(np.arange(n_planes), len(targets_m) // n_planes)  # target_points_m: plane by plane
        for i, case in enumerate(self.cases):
            if case.camera not in known:
                raise ValueError(
                    f"cases[{i}].camera: expected one of {sorted(known)} (a preset or a camera defined under "
                    f"`cameras:`), found {case.camera!r}; fix: correct the name or define the camera"
                )
            where = f"cases[{i}] ({case.name!r})"
            camera = self.camera(case.camera)
            if case.coverage_mm is not None:
                check_image_size(case.coverage_mm, camera.pixel_pitch_um, f"{where}: an image (coverage_mm)")
                check_distortion(camera, case.coverage_mm, f"{where}: over coverage_mm a lens")
            check_planes_in_front(case.stations, targets_m, plane, self.test_object.planes_y_m, where)
            if case.orientation.from_photos:
                check_control(case.orientation.control, targets_m, f"cases[{i}].orientation.control")
            if case.adjustment is not None:
                check_control(case.adjustment.control, targets_m, f"cases[{i}].adjustment.control")
            pub = case.published
            if pub is not None and pub.n_points is not None and len(pub.n_points) != n_planes:
                raise ValueError(
                    f"cases[{i}].published.n_points: expected {n_planes} counts (one per plane), "
                    f"found {len(pub.n_points)}"
                )
        return self

    def camera(self, name: str) -> CameraConfig:
        """The resolved camera for a case's `camera` name (custom cameras shadow presets)."""
        if name in self.cameras:
            return self.cameras[name]
        return CameraConfig(name=name, **CAMERA_PRESETS[name])

    @property
    def image_sigma_mm(self) -> float:
        return self.image_sigma_um * 1e-3

    def resolved(self) -> dict[str, Any]:
        """The config after defaults, with every camera the cases use spelled out (for config.resolved.yaml)."""
        data = self.model_dump(mode="json")
        for case in data["cases"]:
            if case["orientation"]["method"] == "known":  # the default stays implicit: resolved files as before
                del case["orientation"]
            if case["adjustment"] is None:
                del case["adjustment"]
        used = {c.camera for c in self.cases}
        data["cameras"] = {n: self.camera(n).model_dump(mode="json") for n in sorted(used | set(self.cameras))}
        return data


def _format_loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "<top level>"


def _describe(err: dict[str, Any]) -> str:
    loc = _format_loc(tuple(p for p in err["loc"] if not str(p).startswith("function-")))
    kind = err["type"]
    found = err.get("input")
    if kind == "extra_forbidden":
        return f"{loc}: unknown key (found {_shown(found)}); fix: check its spelling against docs/config.md"
    if kind == "missing" and err["loc"] and isinstance(err["loc"][-1], int):
        parent = _format_loc(tuple(err["loc"][:-1]))
        return f"{parent}: too few values (no item [{err['loc'][-1]}]); fix: give every value, e.g. [X, Y, Z]"
    if kind == "missing":
        return f"{loc}: required key is missing; fix: add it (see configs/paper_table1.yaml)"
    if kind == "finite_number":
        return f"{loc}: expected a finite number, found {found!r}; fix: give a number (.inf and .nan are not values)"
    msg = err["msg"].removeprefix("Value error, ")
    if loc == "<top level>" and kind == "value_error":
        return msg  # a whole-config check: its message names the key path and what it found
    return f"{loc}: {msg}; found {_shown(found)}"


def _shown(value: Any) -> str:
    """repr of a value, cut to 80 characters (an unknown key's value can be a whole subtree)."""
    shown = repr(value)
    return shown if len(shown) <= 80 else shown[:77] + "..."


def parse_config(data: Any, source: str = "<config>") -> Config:
    """Validate already-parsed YAML data. Raises ConfigError listing every problem with its key path."""
    if not isinstance(data, dict):
        raise ConfigError(
            f"{source}: expected a mapping at the top level (keys such as `cases:`), found {type(data).__name__}"
        )
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        lines = [_describe(e) for e in exc.errors()]
        raise ConfigError(f"{source}: invalid configuration\n  " + "\n  ".join(lines)) from None


def load_config(path: str | Path) -> Config:
    """Read and validate a YAML config file (with its `base:` config, if it names one)."""
    path = Path(path)
    return parse_config(read_config_yaml(path), source=str(path))
