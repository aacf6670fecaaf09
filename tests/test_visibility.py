"""Visibility = measurability: the sensor's real bounds (principal point off the centre), the marker footprint,
the detector's fitting band, and exact occlusion by nearer plates; predict counts exactly what render truth calls
visible."""

from __future__ import annotations

import numpy as np

from pipeline.accuracy.prediction import predict_case, visibility_rows
from pipeline.camera.exposure import case_exposures
from pipeline.config import parse_config
from pipeline.detect.settings import DEFAULT_SETTINGS as DETECTOR
from pipeline.imaging.render.truth import truth_table
from pipeline.testfield.grid import build_test_object
from pipeline.testfield.plates import plate_layout
from pipeline.testfield.visibility import REASONS, in_format, measurability, occlusion


def _config(principal_point_mm=(0.0, 0.0), planes=(0.0,), x=(-6, 6, 1), station_x=0.0, coverage=None):
    case = {"name": "v", "camera": "cam",
            "stations": [{"position_m": [station_x, 20, 0]}, {"position_m": [station_x + 2, 20, 0]}]}  # fmt: skip
    if coverage is not None:
        case["coverage_mm"] = coverage
    return parse_config({
        "test_object": {"planes_y_m": list(planes), "x_m": {"start": x[0], "stop": x[1], "step": x[2]},
                        "z_m": {"start": 0, "stop": 0, "step": 1}, "target_diameter_m": 0.2},
        "cameras": {"cam": {"principal_distance_mm": 20.0, "format_mm": [12.0, 8.0], "pixel_pitch_um": 10.0,
                            "principal_point_mm": list(principal_point_mm)}},
        "cases": [case],
    })  # fmt: skip


def _photo1(cfg):
    obj = build_test_object(cfg.test_object)
    return obj, case_exposures(cfg, cfg.cases[0])[0], plate_layout(cfg.test_object)


def test_a_target_whose_marker_leaves_the_sensor_is_not_measurable():
    """The marker sits right of the disc: a target whose disc is inside but whose marker crosses the right edge
    is 'outside the sensor', although the paper's centre test counts it (target X = 5 m images 570 px right of
    the principal point, its disc reaches 580 px, its quiet zone 612 px: the edge is at 600 px)."""
    cfg = _config(station_x=-0.7)
    obj, e, lay = _photo1(cfg)
    m = measurability(obj, e, lay, DETECTOR.edge_margin_px, DETECTOR.min_marker_side_px)
    cam = e.camera
    uv_disc, _ = e.project_px(obj.points_m)
    uv_quiet_right, _ = e.project_px(obj.points_m + [lay.quiet_max_m[0], 0, 0])
    marker_cut = (uv_disc[:, 0] + 20 < cam.width_px - 1) & (uv_quiet_right[:, 0] > cam.width_px - 1)
    assert marker_cut.any(), "the layout must put a marker across the right edge"
    assert in_format(e, *e.project_film_mm(obj.points_m))[marker_cut].all()
    assert not m.measurable[marker_cut].any()
    assert {REASONS[k] for k in m.reason[marker_cut]} == {"outside the sensor"}
    fully_inside = (uv_quiet_right[:, 0] < cam.width_px - 10) & (uv_disc[:, 0] - 20 > 10)
    assert m.measurable[fully_inside].all()


def test_the_principal_point_offset_moves_what_the_sensor_sees():
    """The image is centred on the format centre: moving the principal point by +2 mm (200 px) moves the target
    images right by 200 px, so targets on the right leave the sensor and targets on the left enter it."""
    obj, e0, lay = _photo1(_config())
    _, e1, _ = _photo1(_config(principal_point_mm=(2.0, 0.0)))
    m0 = measurability(obj, e0, lay, DETECTOR.edge_margin_px).measurable
    m1 = measurability(obj, e1, lay, DETECTOR.edge_margin_px).measurable
    x = obj.points_m[:, 0]
    assert np.allclose(e1.project_px(obj.points_m)[0][:, 0] - e0.project_px(obj.points_m)[0][:, 0], 200.0)
    assert x[m1].max() < x[m0].max() and x[m1].min() < x[m0].min()


def test_marker_occlusion_needs_the_marker_square_not_just_the_quiet_ring():
    """A nearer plate whose projected backing reaches into the white quiet ring only leaves the marker
    decodable; one reaching the black border does not (the rule measured on 24 MP renders, visibility.py)."""
    cfg = _config(planes=(0.0, 2.0), x=(0, 0, 1))
    obj, e, lay = _photo1(cfg)
    far = np.flatnonzero(obj.plane == 0)[0]
    near = np.flatnonzero(obj.plane == 1)[0]
    c = e.position_m
    # place the near plate so that its backing's left edge, seen from the station, falls at a chosen a offset
    # of the far plate: s maps the near plane onto the far plane about the station
    s = (obj.points_m[far, 1] - c[1]) / (obj.points_m[near, 1] - lay.backing_offset_m - c[1])
    module = lay.module_m

    def marker_occluded_with_edge_at(a_m: float) -> bool:
        pts = obj.points_m.copy()
        # backing left edge at a_m on the far plate: c + s (near_x + plate_min - c) = far_x + a_m
        pts[near, 0] = c[0] + (pts[far, 0] + a_m - c[0]) / s - lay.plate_min_m[0]
        pts[near, 2] = pts[far, 2]
        return bool(occlusion(c, pts, obj.plane, obj.planes_y_m, lay)[1][far])

    assert not marker_occluded_with_edge_at(lay.quiet_max_m[0] - 0.5 * module)  # in the quiet ring
    assert marker_occluded_with_edge_at(lay.quiet_max_m[0] - 1.5 * module)  # on the black border


def test_predict_counts_what_render_truth_calls_visible():
    """One definition: predict's measurable set per plane equals the targets visible in both photos' truth."""
    cfg = _config(planes=(0.0, 2.0, 3.0), x=(-6, 6, 1), station_x=-1.0)
    obj, _, lay = _photo1(cfg)
    res = predict_case(cfg, cfg.cases[0], obj, np.random.SeedSequence(0))
    both = np.ones(len(obj.points_m), dtype=bool)
    for e in case_exposures(cfg, cfg.cases[0]):
        both &= truth_table(obj, e, lay)["visible"]
    assert np.array_equal(res.measurable.n_per_plane, np.bincount(obj.plane[both], minlength=3))
    assert res.measurable.n_per_plane.sum() < res.n_per_plane.sum(), "the layout must hide some plates"
    rows = visibility_rows([res])
    assert [r["n_measurable"] for r in rows] == list(res.measurable.n_per_plane)
    not_measurable = sum(v for r in rows for k, v in r.items() if k.startswith("n_") and k not in
                         ("n_covered", "n_measurable"))  # fmt: skip
    assert not_measurable == len(obj.points_m) - res.measurable.n_per_plane.sum()
