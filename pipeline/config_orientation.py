"""The `orientation:` block of a case (pipeline/config.py reads it): known stations, or orientation from the photos
with control points. Validated at the boundary like the rest of the config; docs/config.md and docs/orientation.md.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import Field, model_validator

from .config_model import ConfigModel

# The binding minimum of control points: the 7-parameter similarity needs 3 not on a line, Hallert's plan adjustment
# (4 parameters) 3 for its mu, his height adjustment (3 parameters: shift and two tilts) 4 for its mu. Four, not all
# on one line in plan (X, Z), satisfy all three (a line in plan leaves the height tilt about it undetermined).
MIN_CONTROL_POINTS = 4
CONTROL_PATTERNS = ("corners4", "spread8", "every_nth")
# The smallest second singular value of the control's centred plan (X, Z) positions, relative to the first, that
# is not a line: a relative test, so it holds at any scale (as adjustment/similarity.py tests its control).
_COLLINEAR_RATIO = 1e-8


class ControlConfig(ConfigModel):
    """Which targets are control points (known object coordinates); every other target measured on both photos is
    a check point. Exactly one of `pattern` (chosen among the targets measured on both photos, testfield/control.py)
    or `ids` (explicit target ids of the test object)."""

    pattern: Literal["corners4", "spread8", "every_nth"] | None = Field(
        default=None,
        description="corners4: the four plan corners of the measured targets; spread8: those and the four edge "
        "midpoints; every_nth: every n-th measured target by id",
    )
    every_nth: int | None = Field(default=None, ge=1, description="n of pattern every_nth")
    ids: tuple[int, ...] | None = Field(default=None, description="explicit control target ids")

    @model_validator(mode="after")
    def _one_way(self) -> ControlConfig:
        if (self.pattern is None) == (self.ids is None):
            raise ValueError(
                "expected exactly one of `pattern` (corners4, spread8, every_nth) or `ids` (a list of target ids), "
                f"found {'both' if self.ids is not None else 'neither'}; fix: keep one, e.g. pattern: corners4"
            )
        if (self.pattern == "every_nth") != (self.every_nth is not None):
            raise ValueError(
                "expected `every_nth: N` exactly with `pattern: every_nth`, found "
                f"pattern {self.pattern!r} with every_nth {self.every_nth!r}; fix: pattern: every_nth, every_nth: 3"
            )
        if self.ids is not None:
            dupes = sorted({i for i in self.ids if self.ids.count(i) > 1})
            if dupes:
                raise ValueError(f"expected distinct control ids, found {dupes} more than once; fix: list each once")
            if len(self.ids) < MIN_CONTROL_POINTS:
                raise ValueError(
                    f"expected at least {MIN_CONTROL_POINTS} control points (the 7-parameter similarity needs 3 not "
                    f"on a line, Hallert's height adjustment 4 for its mu), found {len(self.ids)}; fix: add control "
                    "ids, or use pattern: corners4"
                )
        return self


class OrientationConfig(ConfigModel):
    """How a case is oriented. `known` (the default): the stations of the config are the exterior orientation.
    `photos`: relative orientation from the two photos' detections, then absolute orientation by a 7-parameter
    similarity to control points whose coordinates carry N(0, control_sigma_mm) noise (docs/orientation.md)."""

    method: Literal["known", "photos"] = "known"
    control: ControlConfig | None = None
    control_sigma_mm: float = Field(default=1.0, ge=0, description="σ of each control coordinate, mm")
    control_noise_seed: int = Field(default=0, ge=0, description="seed of the control noise N(0, control_sigma_mm)")

    @model_validator(mode="before")
    @classmethod
    def _from_word(cls, data: Any) -> Any:
        # `orientation: known` is the short form; `photos` needs its control, which the check below asks for
        return {"method": data} if isinstance(data, str) else data

    @model_validator(mode="after")
    def _control_for_photos(self) -> OrientationConfig:
        if self.method == "photos" and self.control is None:
            raise ValueError(
                "expected a `control:` block with method photos (which targets are control points), found none; "
                "fix: add control: {pattern: corners4}"
            )
        # settings at their defaults are no settings: a dumped config (model_dump) spells them out and must parse
        extra = sorted(k for k in self.model_fields_set - {"method"}
                       if getattr(self, k) != type(self).model_fields[k].default)  # fmt: skip
        if self.method == "known" and extra:
            raise ValueError(
                f"expected no control settings with method known (the stations are the orientation), found {extra}; "
                "fix: set method: photos, or remove them"
            )
        return self

    @property
    def from_photos(self) -> bool:
        return self.method == "photos"


def plan_collinear(points_xz_m) -> bool:
    """True when (n, 2) plan positions (object X, Z) lie on one line (or at one point)."""
    p = np.asarray(points_xz_m, dtype=float)
    sv = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
    return bool(sv[0] == 0.0 or sv[-1] < _COLLINEAR_RATIO * sv[0])


def check_control(control: ControlConfig | None, points_m: np.ndarray, where: str) -> None:
    """Control ids that exist among the (N, 3) targets of the test object and are not all on one line in plan; a
    pattern that can give the minimum at all. Raises ValueError (config.py turns it into a ConfigError with the key
    path). What the photos measure is only known at run time: compare/orientation.py checks again there."""
    if control is None:
        return
    n = len(points_m)
    if control.ids is not None:
        unknown = [i for i in control.ids if not 0 <= i < n]
        if unknown:
            raise ValueError(
                f"{where}.ids: expected target ids of the test object (0 to {n - 1}: plane by plane, Z row, X "
                f"column), found {unknown}; fix: correct them against test_object (or a render's truth.csv)"
            )
        if plan_collinear(points_m[list(control.ids)][:, [0, 2]]):
            raise ValueError(
                f"{where}.ids: expected control points not all on one line in plan (object X, Z), found "
                f"{list(control.ids)} collinear: Hallert's height tilt about that line (and on a line in space the "
                "similarity's rotation about it) is undetermined; fix: add a control id off the line"
            )
    elif control.pattern == "every_nth" and -(-n // control.every_nth) < MIN_CONTROL_POINTS:
        raise ValueError(
            f"{where}.every_nth: expected at most {(n - 1) // (MIN_CONTROL_POINTS - 1)} for the {n} targets of the "
            "test object "
            f"(at least {MIN_CONTROL_POINTS} control points), found {control.every_nth}; fix: a smaller every_nth"
        )
