"""A strip of photographs end to end: three tilted stations rendered, detected and adjusted (stages/adjust.py):
adjustment.csv with the issue's columns, the comparison.csv row, the report's section and figure, a re-run that
reads the stage's files back, and the stage alone giving the same bytes when forced to adjust anew."""

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.config import parse_config
from pipeline.stages import adjust, run
from pipeline.stages.case import run_progress, stages_of

from .run_helpers import read_rows

# 3 stations 2.5 m apart at 10 m (a column of targets in the triple overlap), a degree of tilt each, over 2 planes
# of 7 x 4 targets; 35 mm on APS-C at 7.5 um, ROI renders, 5 comparator repetitions: ~30 s on two cores
TINY_STRIP = {
    "name": "tiny-strip",
    "simulation": {"trials": 200, "seed": 1},
    "compare": {"comparator_sigma_um": 1.0, "seed": 3},
    "test_object": {"planes_y_m": [0, 1.5], "x_m": {"start": 0, "stop": 9, "step": 1.5},
                    "z_m": {"start": 0, "stop": 3, "step": 1}, "target_diameter_m": 0.15},
    "cameras": {"aps35": {"principal_distance_mm": 35, "format_mm": [23.6, 15.6], "pixel_pitch_um": 7.5}},
    "render": {"roi": True},
    "cases": [
        {"name": "strip3", "camera": "aps35",
         "stations": [{"position_m": [2.0, 10, 1.5], "rotation_deg": [1, -1, 1.5]},
                      {"position_m": [4.5, 10.1, 1.6], "rotation_deg": [-0.5, 0.8, -1]},
                      {"position_m": [7.0, 9.9, 1.4], "rotation_deg": [0.7, 1.2, 0.5]}],
         "adjustment": {"control": {"pattern": "corners4"}, "repetitions": 5, "approaches": ["A", "D"]}},
    ],
}  # fmt: skip
ISSUE_COLUMNS = ["approach", "weighting", "sigma0_sq_um2", "dof", "chi2_lo_um2", "chi2_hi_um2", "chi2_p",
                 "n_rejected", "S_U_mm", "S_V_mm", "S_W_mm", "check_rmse_X_mm", "check_rmse_Y_mm", "check_rmse_Z_mm",
                 "iterations"]  # fmt: skip
FILES = ("adjustment.csv", "adjustment_repetitions.csv", "adjustment_points.csv", "adjustment.json")


@pytest.fixture(scope="module")
def strip_run(tmp_path_factory) -> Path:
    return run.main(parse_config(TINY_STRIP), tmp_path_factory.mktemp("strip") / "run", show_progress=False)


@pytest.mark.slow
def test_a_strip_is_rendered_detected_adjusted_and_reported(strip_run):
    out = strip_run
    case = out / "cases" / "strip3"
    row = read_rows(out / "comparison.csv")[0]
    assert row["status"] == "ok", row["error"]
    assert int(row["n_photos"]) == 3 and int(row["adjustment_n_models"]) == 2 and int(row["adjustment_n_control"]) == 4
    rows = read_rows(case / "adjustment.csv")
    assert all(c in rows[0] for c in ISSUE_COLUMNS)
    assert [(r["approach"], r["weighting"]) for r in rows] == [
        ("A", "case7"), ("D", "case7"), ("A", "case3"), ("D", "case3"), ("A", "case1"), ("D", "case1"),
        ("bundle", "observed")]  # fmt: skip
    for r in rows:
        assert not r.get("error"), r["error"]
        s0, lo, hi = float(r["sigma0_sq_um2"]), float(r["chi2_lo_um2"]), float(r["chi2_hi_um2"])
        dof = int(r["dof"])
        assert 0 < lo < s0 < hi and dof > 0 and int(r["iterations"]) >= 1
        assert int(r["comparator_repetitions"]) == 5
        # the check points' RMSE and eq. 17's S over the same points make the Table 11 ratio
        assert float(r["check_ratio_U"]) == pytest.approx(float(r["check_rmse_X_mm"]) / float(r["S_U_mm"]), rel=1e-9)
        assert float(r["check_ratio_W"]) == pytest.approx(float(r["check_rmse_Y_mm"]) / float(r["S_W_mm"]), rel=1e-9)
    bundle = rows[-1]
    # the bundle against the detector's own covariances (image mode) and against N(0, 1 um) (comparator): its
    # variance factor is near 1 in comparator mode, where the comparator's sigma is ~100 times the detector's
    assert 0.5 < float(bundle["comparator_variance_ratio"]) < 1.5
    summary = json.loads((case / "adjustment.json").read_text())
    assert summary["models"] == [[0, 1], [1, 2]] and len(summary["check_ids"]) == int(rows[0]["n_check"])
    points = read_rows(case / "adjustment_points.csv")
    bundle_points = [p for p in points if p["approach"] == "bundle"]
    err = np.array([float(p["error_X_mm"]) for p in bundle_points])
    assert len(bundle_points) == len(summary["check_ids"])
    assert float(bundle["check_rmse_X_mm"]) == pytest.approx(np.sqrt(np.mean(err**2)), rel=1e-9)
    reps = read_rows(case / "adjustment_repetitions.csv")
    assert len(reps) == 6 * len(rows) and {r["mode"] for r in reps} == {"image", "comparator"}
    md = (out / "report.md").read_text()
    assert "## Strips and rings: seed 002's adjustments {#adjustment}" in md and "{#adjustment-strip3}" in md
    assert "{#fig-adjustment-strip3}" in md
    assert (out / "figures" / "adjustment_case_strip3.png").read_bytes()[:4] == b"\x89PNG"
    # the progress bars: every stage of the strip passed (it has no compare stage of its own), its 3 photos detected
    progress = run_progress(out, parse_config(TINY_STRIP))
    assert stages_of(parse_config(TINY_STRIP)) == ("predict", "render", "detect", "adjust", "compare")
    assert set(progress.cases_per_stage.values()) == {1} and progress.photos_done == progress.photos_total == 3


@pytest.mark.slow
def test_a_re_run_reads_the_adjustment_back_and_a_forced_one_gives_the_same_bytes(strip_run):
    case = strip_run / "cases" / "strip3"
    before = {name: (case / name).read_bytes() for name in FILES}
    run.main(parse_config(TINY_STRIP), strip_run, show_progress=False)
    assert json.loads((case / "stages" / "adjust.json").read_text())["reused"] is True
    adjust.main(parse_config(TINY_STRIP), strip_run, overwrite=True, show_progress=False)
    assert json.loads((case / "stages" / "adjust.json").read_text())["reused"] is False
    for name, data in before.items():
        assert (case / name).read_bytes() == data, name
