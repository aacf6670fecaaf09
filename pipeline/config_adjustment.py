"""The `adjustment:` block of a case (pipeline/config.py reads it): a strip or ring of N >= 2 photos joined by seed
002's simultaneous adjustment of independent models and by a bundle adjustment, judged at check points
(docs/adjustment.md, "The adjust stage"). Validated at the boundary like the rest of the config.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from .config_model import ConfigModel
from .config_orientation import ControlConfig

APPROACH_NAMES = ("A", "C", "D", "E", "F")
WEIGHTING_CASES = (1, 2, 3, 4, 5, 6, 7)
# A strip's photos: 50 is a long strip already; more would be a mistake in the list (and each repetition forms
# N - 1 models and adjusts them in every approach and weighting).
MAX_PHOTOS = 50
# Comparator repetitions: each adjusts every approach x weighting again (~0.1-1 s); 10,000 is hours.
MAX_REPETITIONS = 10_000


class GrossErrorsConfig(ConfigModel):
    """Gross errors injected into the film coordinates before the adjustments (seeded), to measure what the
    4 sigma0_hat rule and Baarda's data snooping find (the Table 6-like columns of adjustment.csv)."""

    count: int = Field(default=0, ge=0, le=1000, description="observations (film coordinates) made gross")
    size_sigma: float = Field(default=6.0, gt=0, le=1000, description="each error, in its coordinate's sigma")
    min_redundancy: float = Field(
        default=0.0, ge=0, lt=1, description="inject only where the bundle's redundancy number r_i is at least this"
    )
    seed: int = Field(default=0, ge=0)


class AdjustmentConfig(ConfigModel):
    """A case of N >= 2 photos adjusted as a block: each model (consecutive pair; for a ring also the last with the
    first) relatively oriented from its photos' detections, its derived image coordinates (eq. 1A, 1B), the
    simultaneous adjustment in each approach and weighting case, and a bundle on the original coordinates; control
    points fixed (control_sigma_mm 0) or weighted, every other target measured on two photos or more a check point."""

    models: Literal["strip", "ring"] = Field(
        default="strip", description="strip: photos (k, k+1); ring: also (last, first)"
    )
    control: ControlConfig
    control_sigma_mm: float = Field(
        default=0.0, ge=0, le=1e4, description="0: control fixed; > 0: weighted, with seeded N(0, sigma) noise"
    )
    control_noise_seed: int = Field(default=0, ge=0)
    approaches: tuple[Literal["A", "C", "D", "E", "F"], ...] = Field(default=("A", "C", "D"), min_length=1)
    weightings: tuple[int, ...] = Field(default=(7, 3, 1), min_length=1, description="Table 2's cases 1-7")
    bundle: bool = True
    projector_sigma_mrad: float = Field(
        default=0.0,
        ge=0,
        le=100,
        description="seeded rotation error of each model's projectors when its derived coordinates are formed (a "
        "stereoplotter's setting error); 0: the models' own relative orientations",
    )
    model_measurements: Literal["shared", "independent"] = Field(
        default="shared",
        description="shared: a photo's detections serve every model it is in; independent: in comparator mode each "
        "model is measured on its own (its own draw on both its photos, as a stereoplotter measures each model), "
        "and the bundle takes every model's measurements",
    )
    repetitions: int = Field(
        default=50, ge=0, le=MAX_REPETITIONS, description="comparator-mode draws (compare.comparator_sigma_um)"
    )
    alpha: float = Field(default=0.05, gt=0, lt=0.5, description="level of the chi-square test (eq. 12A)")
    w_test_alpha: float = Field(default=0.001, gt=0, lt=0.5, description="alpha0 of Baarda's w-test")
    power_variance_ratio: float = Field(
        default=1.5, gt=1, le=100, description="the alternative sigma1^2 / sigma0^2 of the chi-square test's power"
    )
    gross_errors: GrossErrorsConfig = GrossErrorsConfig()

    @field_validator("weightings")
    @classmethod
    def _known_weightings(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        bad = [w for w in v if w not in WEIGHTING_CASES]
        if bad or len(set(v)) != len(v):
            raise ValueError(
                f"expected distinct weighting cases among {list(WEIGHTING_CASES)} (Table 2), found {list(v)}; "
                "fix: e.g. weightings: [7, 3, 1]"
            )
        return v

    @model_validator(mode="after")
    def _table6_needs_one_measurement(self) -> AdjustmentConfig:
        if self.model_measurements == "independent" and self.gross_errors.count > 0:
            raise ValueError(
                "expected gross_errors.count 0 with model_measurements independent (Table 6 matches the bundle's "
                "rejections to the errors injected into one measurement per photo and point), found "
                f"{self.gross_errors.count}; fix: inject with model_measurements shared"
            )
        return self

    @field_validator("approaches")
    @classmethod
    def _distinct_approaches(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        if len(set(v)) != len(v):
            raise ValueError(f"expected each approach once, found {list(v)}; fix: e.g. approaches: [A, C, D]")
        return v

    def min_photos(self) -> int:
        """A ring closes on itself: its last model needs a third photo."""
        return 3 if self.models == "ring" else 2


def check_block_case(n_stations: int, adjustment: AdjustmentConfig | None, coverage_mm, published, orientation) -> None:
    """A case's stations against its kind: exactly 2 for a stereo case; for a strip or ring (an `adjustment:` block)
    at least its models' minimum, and none of the stereo case's settings beside it. Raises ValueError."""
    if adjustment is None:
        if n_stations != 2:
            raise ValueError(
                f"expected exactly 2 stations for a stereo case, found {n_stations}; fix: add an `adjustment:` block "
                "(docs/config.md) to adjust them as a strip or ring, or keep two stations"
            )
        return
    if n_stations < adjustment.min_photos():
        raise ValueError(
            f"expected at least {adjustment.min_photos()} stations for adjustment.models {adjustment.models!r}, "
            f"found {n_stations}; fix: add stations, or use models: strip"
        )
    found = [k for k, v in (("coverage_mm", coverage_mm), ("published", published)) if v is not None]
    found += ["orientation: photos"] if orientation.from_photos else []
    if found:
        raise ValueError(
            f"expected no {', '.join(found)} with an `adjustment:` block (the adjustment orients the photos itself, "
            "and the paper's stereo predictions do not apply to it); fix: remove them, or the block"
        )
