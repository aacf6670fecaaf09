"""The test object's target grid: parallel planes Y = const, each a regular X x Z grid of targets. Pure numpy."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import TestObjectConfig


@dataclass(frozen=True)
class TestObject:
    """Targets of the test object.

    points_m: (N, 3) object coordinates; plane: (N,) plane index 0..P-1; target_id: (N,) 0..N-1, numbered
    plane by plane, then by Z row (bottom first), then by X column (left first).
    """

    points_m: np.ndarray
    plane: np.ndarray
    target_id: np.ndarray
    planes_y_m: np.ndarray

    @property
    def n_planes(self) -> int:
        return len(self.planes_y_m)


def build_test_object(spec: TestObjectConfig) -> TestObject:
    points = spec.target_points_m()  # the one numbering of the targets, which the config checks control ids against
    per_plane = len(points) // len(spec.planes_y_m)
    return TestObject(
        points_m=points,
        plane=np.repeat(np.arange(len(spec.planes_y_m)), per_plane),
        target_id=np.arange(len(points)),
        planes_y_m=np.asarray(spec.planes_y_m, dtype=float),
    )
