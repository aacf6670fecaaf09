"""The `adjustment:` block of a case (a strip or ring of N >= 2 photos): its defaults, the resolved file unchanged
for stereo cases, and the errors at the boundary, each with what was expected, what was found and the fix."""

import copy

import pytest

from pipeline.config import load_config, parse_config
from pipeline.errors import ConfigError

from .conftest import REPO

STATIONS = [{"position_m": [1.5 + 2.5 * k, 10, 1.5]} for k in range(4)]
BASE = {
    "test_object": {"planes_y_m": [0, 1.5], "x_m": {"start": 0, "stop": 9, "step": 1},
                    "z_m": {"start": 0, "stop": 3, "step": 1}},  # 10 x 4 targets per plane: ids 0-39, 40-79
    "cases": [{"name": "s", "camera": "C-120", "stations": STATIONS,
               "adjustment": {"control": {"pattern": "spread8"}}}],
}  # fmt: skip


def _case(**changes) -> dict:
    data = copy.deepcopy(BASE)
    data["cases"][0].update(changes)
    return data


def _adjustment(**changes) -> dict:
    data = copy.deepcopy(BASE)
    data["cases"][0]["adjustment"].update(changes)
    return data


def test_defaults_and_a_round_trip_through_the_resolved_config():
    cfg = parse_config(BASE)
    adj = cfg.cases[0].adjustment
    assert len(cfg.cases[0].stations) == 4 and adj.models == "strip" and adj.approaches == ("A", "C", "D")
    assert adj.weightings == (7, 3, 1) and adj.bundle and adj.repetitions == 50 and adj.control_sigma_mm == 0
    assert parse_config(cfg.resolved()).resolved() == cfg.resolved()  # config.resolved.yaml loads back the same


def test_a_stereo_config_resolves_as_before_without_the_key():
    cfg = load_config(REPO / "configs" / "quick.yaml")
    assert all("adjustment" not in case for case in cfg.resolved()["cases"])


@pytest.mark.parametrize(
    ("data", "pattern"),
    [
        (_case(adjustment=None), r"expected exactly 2 stations for a stereo case, found 4; fix: add an `adjustment:"),
        (_case(stations=STATIONS[:2] * 26), r"or 2 to 50 with an `adjustment:` block.*found 52"),
        (_adjustment(models="ring") | {"cases": [dict(_adjustment(models="ring")["cases"][0], stations=STATIONS[:2])]},
         r"expected at least 3 stations for adjustment.models 'ring', found 2"),
        (_case(coverage_mm=[50, 50]), r"expected no coverage_mm with an `adjustment:` block"),
        (_case(orientation={"method": "photos", "control": {"pattern": "corners4"}}),
         r"expected no orientation: photos with an `adjustment:` block"),
        (_case(stations=[*STATIONS[:3], STATIONS[1]]),
         r"expected every two stations at least 1 mm apart.*stations\[1\].*stations\[3\]"),
        (_adjustment(weightings=[7, 8]), r"expected distinct weighting cases among \[1, 2, 3, 4, 5, 6, 7\]"),
        (_adjustment(weightings=[7, 7]), r"expected distinct weighting cases"),
        (_adjustment(approaches=["A", "B"]), r"adjustment\.approaches\[1\]: Input should be 'A', 'C', 'D', 'E' or 'F'"),
        (_adjustment(approaches=["D", "D"]), r"expected each approach once"),
        (_adjustment(control={"ids": [0, 9, 70, 79, 200]}), r"adjustment\.control\.ids: expected target ids of the "
         r"test object \(0 to 79"),
        (_adjustment(control={"ids": [0, 1, 2, 3]}), r"expected control points not all on one line in plan"),
        (_adjustment(control_sigma_mm=-1), r"control_sigma_mm: Input should be greater than or equal to 0"),
        (_adjustment(repetitions=10**6), r"repetitions: Input should be less than or equal to 10000"),
        (_adjustment(gross_errors={"count": 2, "size_sigma": 0}), r"size_sigma: Input should be greater than 0"),
        (_adjustment(projector_sigma_mrad=float("nan")), r"projector_sigma_mrad: expected a finite number"),
        (_adjustment(colour="red"), r"adjustment\.colour: unknown key"),
        (_adjustment(model_measurements="independent", gross_errors={"count": 1}),
         r"expected gross_errors.count 0 with model_measurements independent"),
    ],
)  # fmt: skip
def test_bad_blocks_fail_with_path_expected_found_and_fix(data, pattern):
    with pytest.raises(ConfigError, match=pattern):
        parse_config(data, source="t.yaml")


def test_the_strip_config_has_a_strip_of_five_and_a_ring_of_six():
    cfg = load_config(REPO / "configs" / "strip.yaml")
    shapes = {(len(c.stations), c.adjustment.models) for c in cfg.cases}
    assert (5, "strip") in shapes and (6, "ring") in shapes
    assert all(c.adjustment.repetitions >= 50 for c in cfg.cases)
