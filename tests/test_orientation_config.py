"""The `orientation:` block of a case: its defaults, the resolved file unchanged for known orientation, and the
errors at the boundary (too few control points, collinear control, an unknown id, ...), each with what was
expected, what was found and the fix."""

import copy

import numpy as np
import pytest

from pipeline.accuracy.hallert import fit_height
from pipeline.config import load_config, parse_config
from pipeline.config_orientation import MIN_CONTROL_POINTS
from pipeline.errors import AdjustmentError, ConfigError
from pipeline.testfield.grid import build_test_object

from .conftest import REPO

BASE = {
    "test_object": {"planes_y_m": [0, 2], "x_m": {"start": 0, "stop": 6, "step": 1.5},
                    "z_m": {"start": 0, "stop": 3, "step": 1}},  # 5 x 4 targets per plane: ids 0-19, 20-39
    "cases": [{"name": "a", "camera": "C-120",
               "stations": [{"position_m": [0.4, 10, 1.5]}, {"position_m": [5.6, 10, 1.5]}]}],
}  # fmt: skip


def _with_orientation(orientation) -> dict:
    data = copy.deepcopy(BASE)
    data["cases"][0]["orientation"] = orientation
    return data


def _photos(**control) -> dict:
    return _with_orientation({"method": "photos", "control": control})


def test_known_is_the_default_and_stays_out_of_the_resolved_config():
    cfg = parse_config(BASE)
    assert cfg.cases[0].orientation.method == "known" and not cfg.cases[0].orientation.from_photos
    assert "orientation" not in cfg.resolved()["cases"][0]  # config.resolved.yaml as before this key existed
    assert parse_config(_with_orientation("known")) == cfg == parse_config(_with_orientation({"method": "known"}))


def test_a_dumped_config_parses_back_to_the_same_config():
    """model_dump spells out every default (tests and tools build configs that way): a known orientation's
    defaults are not "control settings", and a photos block keeps its own."""
    for orientation in ("known", {"method": "photos", "control": {"pattern": "corners4"}, "control_sigma_mm": 2.0}):
        cfg = parse_config(_with_orientation(orientation))
        assert parse_config(cfg.model_dump(mode="json")) == cfg


def test_photos_resolves_with_its_defaults_and_loads_back():
    cfg = parse_config(_photos(pattern="corners4"))
    o = cfg.cases[0].orientation
    assert (o.method, o.control.pattern, o.control_sigma_mm, o.control_noise_seed) == ("photos", "corners4", 1.0, 0)
    resolved = cfg.resolved()
    assert resolved["cases"][0]["orientation"]["control"]["pattern"] == "corners4"
    assert parse_config(resolved).cases == cfg.cases
    ids = parse_config(_photos(ids=[0, 4, 15, 19, 22])).cases[0].orientation.control.ids
    assert ids == (0, 4, 15, 19, 22)


@pytest.mark.parametrize(
    ("orientation", "pattern"),
    [
        ({"method": "photos", "control": {"ids": [0, 4, 19]}},
         r"cases\[0\]\.orientation\.control: expected at least 4 control points \(the 7-parameter similarity needs 3 "
         r"not on a line, Hallert's height adjustment 4 for its mu\), found 3; fix: add control ids"),
        ({"method": "photos", "control": {"ids": [0, 1, 2, 22]}},
         r"cases\[0\]\.orientation\.control\.ids: expected control points not all on one line in plan \(object X, "
         r"Z\), found \[0, 1, 2, 22\] collinear.*fix: add a control id off the line"),
        ({"method": "photos", "control": {"ids": [0, 4, 19, 40]}},
         r"cases\[0\]\.orientation\.control\.ids: expected target ids of the test object \(0 to 39: plane by "
         r"plane, Z row, X column\), found \[40\]; fix: correct them"),
        ({"method": "photos", "control": {"ids": [0, 4, 4, 19]}},
         r"expected distinct control ids, found \[4\] more than once"),
        ({"method": "photos", "control": {"pattern": "corners4", "ids": [0, 4, 15, 19]}},
         r"expected exactly one of `pattern` .* or `ids` .* found both"),
        ({"method": "photos", "control": {}}, r"expected exactly one of `pattern` .* found neither"),
        ({"method": "photos", "control": {"pattern": "every_nth"}},
         r"expected `every_nth: N` exactly with `pattern: every_nth`, found pattern 'every_nth' with every_nth None"),
        ({"method": "photos", "control": {"pattern": "corners4", "every_nth": 3}},
         r"expected `every_nth: N` exactly with `pattern: every_nth`, found pattern 'corners4' with every_nth 3"),
        ({"method": "photos", "control": {"pattern": "every_nth", "every_nth": 14}},
         r"control\.every_nth: expected at most 13 for the 40 targets .* found 14"),
        ({"method": "photos", "control": {"pattern": "corner4"}}, r"control\.pattern: Input should be 'corners4'"),
        ("photos", r"expected a `control:` block with method photos .* fix: add control: \{pattern: corners4\}"),
        ({"method": "known", "control_sigma_mm": 2},
         r"expected no control settings with method known .* found \['control_sigma_mm'\]"),
        ({"method": "photos", "control": {"pattern": "spread8"}, "control_sigma_mm": -1},
         r"control_sigma_mm: Input should be greater than or equal to 0"),
        ("photo", r"orientation\.method: Input should be 'known' or 'photos'; found 'photo'"),
    ],
)  # fmt: skip
def test_bad_orientation_blocks_fail_at_the_boundary(orientation, pattern):
    with pytest.raises(ConfigError, match=pattern):
        parse_config(_with_orientation(orientation), source="t.yaml")


def test_the_config_numbers_targets_as_the_test_object_does():
    cfg = parse_config(BASE)
    np.testing.assert_array_equal(cfg.test_object.target_points_m(), build_test_object(cfg.test_object).points_m)


def test_the_minimum_is_the_binding_one_of_hallerts_height_adjustment():
    # 3 points fix the similarity and Hallert's plan; his height adjustment refuses 3 (no redundancy for its mu)
    control_xz = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    fit_height(control_xz[:MIN_CONTROL_POINTS], np.zeros(MIN_CONTROL_POINTS), np.zeros(MIN_CONTROL_POINTS))
    with pytest.raises(AdjustmentError, match=r"at least 4 control points"):
        fit_height(control_xz[:3], np.zeros(3), np.zeros(3))


def test_the_hallert_config_orients_two_layouts_off_the_normal_case_with_two_patterns():
    cfg = load_config(REPO / "configs" / "hallert.yaml")
    oriented = [c for c in cfg.cases if c.orientation.from_photos]
    assert len(oriented) == len(cfg.cases)
    layouts = {tuple(s.rotation_deg for s in c.stations) for c in oriented}
    assert len(layouts) >= 2 and all(any(any(r) for r in layout) for layout in layouts)  # all rotated
    assert {"corners4", "spread8"} <= {c.orientation.control.pattern for c in oriented}
    assert cfg.render.roi and cfg.compare.image_repetitions == 1  # sized for minutes, not hours
