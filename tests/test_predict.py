"""The predict stage on the 20 published cases, and its command line."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from pipeline.accuracy import prediction as predict
from pipeline.camera.exposure import case_exposures
from pipeline.report import prediction as report
from pipeline.testfield.grid import build_test_object
from pipeline.testfield.visibility import stereo_view

from .conftest import PAPER_CONFIG, REPO

# Cases whose visible counts, computed from the geometry, equal the published ones (see report.md).
MATCHING = {"4", "6", "7", "8", "9", "11", "12", "13", "17", "19", "20"}


@pytest.fixture(scope="module")
def paper_results(paper_config):
    return predict.predict(paper_config)


def test_test_object_has_600_targets(paper_config):
    obj = build_test_object(paper_config.test_object)
    assert obj.points_m.shape == (600, 3)
    assert np.bincount(obj.plane).tolist() == [200, 200, 200]
    assert obj.points_m[0].tolist() == [0.0, 0.0, 0.0]


def test_visibility_of_case_12_by_hand(paper_config):
    # C-120 at Y0 = 20 m covers 40 / 64 * D either side of each station: plane 1 X = 1..23 (all rows),
    # planes 2 and 3 X = 2..22 and Z <= 12
    case = paper_config.cases[11]
    view = stereo_view(build_test_object(paper_config.test_object), *case_exposures(paper_config, case))
    assert view.n_per_plane.tolist() == [23 * 8, 21 * 7, 21 * 7]


def test_counts_equal_the_published_ones_where_expected(paper_results):
    matching = {r.name for r in paper_results if report.counts_match(r)}
    assert matching == MATCHING


def test_proposed_and_present_reproduce_the_paper_where_counts_match(paper_results):
    for r in paper_results:
        if r.name not in MATCHING:
            continue
        pub = r.published
        # printed to 0.1 mm; 0.15 mm allows the rounding and 0.1 mm of model difference
        np.testing.assert_allclose(r.sigma_mm["proposed"], pub.pro_mm, atol=0.15, err_msg=f"case {r.name}")
        np.testing.assert_allclose(r.sigma_mm["present"], pub.pre_mm, atol=0.15, err_msg=f"case {r.name}")


def test_case_12_coverage_and_centre_of_gravity(paper_results):
    r = paper_results[11]
    cov = r.coverage_m
    assert (cov.h1b_m, cov.h2b_m, cov.v1b_m, cov.v2b_m) == pytest.approx((-10.4, 11.6, -2.0, 12.0))
    assert r.centre_distance_m == pytest.approx((184 * 20 + 147 * 18 + 147 * 17) / 478)


def test_simulation_agrees_with_covariance_and_integration(paper_results):
    for r in paper_results:
        s = r.sigma_mm
        np.testing.assert_allclose(s["simulation"], s["covariance"], rtol=0.02, err_msg=f"case {r.name}")
        np.testing.assert_allclose(s["simulation"], s["integration"], rtol=0.03, err_msg=f"case {r.name}")
        # normal case: the rigorous covariance is the exact first-order propagation, as equations 16-18
        np.testing.assert_allclose(s["covariance"], s["integration"], rtol=1e-9, err_msg=f"case {r.name}")


def test_every_flagged_difference_is_explained_in_the_report(paper_config, paper_results):
    text = report.predict_markdown(paper_config, paper_results)
    section = text.split("## Differences and notes, case by case", 1)[1]
    for r in paper_results:
        d = report.paper_differences(r)
        ratio = report.sim_ratio(r)
        flagged = any(np.any(v > report.PAPER_TOLERANCE_MM) for v in d.values()) or np.any(
            np.abs(ratio - 1) > report.PAPER_SIM_REL
        )
        assert (f"**Case {r.name}**" in section) == flagged, r.name
    # the published Sim column behaves like one-noise-draw studies: few values outside their 95 % range
    p = np.concatenate([report.single_trial_p(r) for r in paper_results if r.name in MATCHING])
    assert (p < 0.05).sum() <= 2


def test_non_normal_case_gives_only_the_rigorous_covariance(paper_config):
    from pipeline.config import parse_config

    data = paper_config.resolved()
    data["cases"] = [data["cases"][11]]
    data["cases"][0]["stations"][1]["rotation_deg"] = [0.0, 2.0, 0.0]
    cfg = parse_config(data)
    (r,) = predict.predict(cfg)
    assert np.isnan(r.sigma_mm["proposed"]).all() and np.isnan(r.sigma_mm["simulation"]).all()
    assert np.isfinite(r.sigma_mm["covariance"]).all()
    assert any("not a normal case" in n for n in r.notes)


def _run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "pipeline", *args], cwd=REPO, capture_output=True, text=True, timeout=300
    )


@pytest.mark.slow
def test_cli_on_the_paper_config(tmp_path):
    out = tmp_path / "run"
    proc = _run_cli("predict", str(PAPER_CONFIG), "--out", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr
    with open(out / "comparison.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["case"] for r in rows] == [str(i) for i in range(1, 21)]
    for m in predict.METHODS + ("paper_sim", "paper_pro", "paper_pre"):
        for a in "XYZ":
            assert f"{m}_{a}_mm" in rows[0]
    assert {"n_plane1", "n_plane2", "n_plane3", "camera"} <= set(rows[0])
    r12 = rows[11]
    assert (r12["n_plane1"], r12["n_plane2"], r12["n_plane3"]) == ("184", "147", "147")
    assert float(r12["proposed_Y_mm"]) == pytest.approx(31.38, abs=0.01)
    assert float(r12["present_Y_mm"]) == pytest.approx(30.95, abs=0.01)
    text = (out / "report.md").read_text()
    assert "## σY (mm)" in text and "| 12 | C-120 | 184/147/147 |" in text
    assert (out / "config.resolved.yaml").is_file()
    html = (out / "report.html").read_text()
    assert "<table" in html and "184/147/147" in html  # the same report, as a page
    assert "numpy" in json.loads((out / "versions.json").read_text())

    # same config, same CSV; and an existing run is not overwritten silently
    again = _run_cli("predict", str(PAPER_CONFIG), "--out", str(out), "--quiet")
    assert again.returncode == 2 and "already holds a run" in again.stderr and "--overwrite" in again.stderr
    out2 = tmp_path / "run2"
    assert _run_cli("predict", str(PAPER_CONFIG), "--out", str(out2), "--quiet", "--workers", "1").returncode == 0
    assert (out / "comparison.csv").read_bytes() == (out2 / "comparison.csv").read_bytes()


def test_cli_reports_a_bad_config_without_a_traceback(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("cases:\n  - name: a\n    camera: nope\n    stations: []\n")
    proc = _run_cli("predict", str(bad), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "cases[0].stations: expected 2 stations (a stereo pair)" in proc.stderr


def test_an_output_folder_that_cannot_be_written_is_a_clean_error(tmp_path, capsys):
    from pipeline.__main__ import EXIT_REFUSED, main

    config = tmp_path / "one.yaml"
    config.write_text(
        "cases:\n  - name: a\n    camera: C-120\n"
        "    stations: [{position_m: [11.4, 20, 2]}, {position_m: [12.6, 20, 2]}]\n"
    )
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    assert main(["predict", str(config), "--out", str(blocker / "run"), "--quiet"]) == EXIT_REFUSED
    err = capsys.readouterr().err
    assert f"error: {blocker / 'run'}: expected to write the run there, found Not a directory; fix:" in err
    assert "Traceback" not in err


def test_version_is_printed(capsys):
    from pipeline.__main__ import main

    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0 and capsys.readouterr().out.startswith("python -m pipeline 0.")


# --- issue 18: singular geometry is a per-case error naming its cause, and the other cases go on -----------------

_OK_CASE = {"name": "ok", "camera": "C-120", "stations": [{"position_m": [11.4, 20, 2]}, {"position_m": [12.6, 20, 2]}]}
# the second station straight in front of the first: the target (12, Y, 2) of every plane is on their line
_ON_THE_LINE = {"name": "line", "camera": "C-120",
                "stations": [{"position_m": [12, 24, 2]}, {"position_m": [12, 20, 2]}]}  # fmt: skip
# two cameras facing each other across the object: the targets between them are on their line
_FACING = {"name": "facing", "camera": "C-120",
           "stations": [{"position_m": [12, 20, 2]},
                        {"position_m": [12, -20, 2], "rotation_deg": [0, 180, 0]}]}  # fmt: skip


def _singular_config():
    from pipeline.config import parse_config

    return parse_config({"simulation": {"trials": 20}, "cases": [_ON_THE_LINE, _OK_CASE, _FACING]})


def test_a_target_on_the_line_through_both_stations_fails_its_case_alone(tmp_path):
    """Its two rays coincide: the normal matrix was singular and predict ended in numpy's LinAlgError. Now the case
    fails with the cause (which target, why, the fix), the others are predicted and written, and the stage ends in
    CasesFailed, which the command line turns into exit status 1."""
    from pipeline.errors import AdjustmentError, CasesFailed
    from pipeline.stages import predict as stage

    cfg = _singular_config()
    with pytest.raises(AdjustmentError, match=r"case 'line': expected the two rays of every target seen on both "
                                              r"photos to meet at an angle .* e\.g\. target \d+ \(plane \d, at \[12, "
                                              r"\d, 2\] m, sine 0\).*fix: move a station off that line"):  # fmt: skip
        predict.predict(cfg)
    failed: dict[str, str] = {}
    (r,) = predict.predict(cfg, failed=failed)
    assert r.name == "ok" and np.isfinite(r.sigma_mm["covariance"]).all()
    assert list(failed) == ["line", "facing"] and all(e.startswith("AdjustmentError: case") for e in failed.values())
    assert "found 3 target(s) on the line through both stations" in failed["facing"]  # one per plane, between them
    with pytest.raises(CasesFailed) as err:
        stage.main(cfg, tmp_path / "run", show_progress=False)
    assert [line.split(":")[0] for line in err.value.failures] == ["line", "facing"]
    with open(tmp_path / "run" / "comparison.csv", newline="") as fh:
        rows = {row["case"]: row for row in csv.DictReader(fh)}
    assert list(rows) == ["line", "ok", "facing"]  # every case, in order
    assert rows["line"]["error"].startswith("AdjustmentError: case 'line'") and rows["line"]["covariance_X_mm"] == ""
    assert rows["ok"]["error"] == "" and float(rows["ok"]["covariance_Y_mm"]) > 0
    with open(tmp_path / "run" / "visibility.csv", newline="") as fh:
        assert {row["case"] for row in csv.DictReader(fh)} == {"ok"}
    md = (tmp_path / "run" / "report.md").read_text()
    assert "## Cases that could not be predicted" in md and "- **line**: AdjustmentError" in md and "| ok |" in md


def test_the_command_line_names_a_singular_case_and_exits_1(tmp_path, capsys):
    import yaml

    from pipeline.__main__ import EXIT_SOME_FAILED, main

    config = tmp_path / "singular.yaml"
    config.write_text(yaml.safe_dump({"simulation": {"trials": 20}, "cases": [_OK_CASE, _ON_THE_LINE]}))
    assert main(["predict", str(config), "--out", str(tmp_path / "run"), "--quiet"]) == EXIT_SOME_FAILED
    err = capsys.readouterr().err
    assert "failed case line: AdjustmentError: case 'line': expected the two rays" in err and "Traceback" not in err
    assert (tmp_path / "run" / "comparison.csv").is_file()
    # every case failed: the files are still written, visibility.csv with its header and no rows
    config.write_text(yaml.safe_dump({"simulation": {"trials": 20}, "cases": [_ON_THE_LINE]}))
    assert main(["predict", str(config), "--out", str(tmp_path / "none"), "--quiet"]) == EXIT_SOME_FAILED
    lines = (tmp_path / "none" / "visibility.csv").read_text().splitlines()
    assert lines == [",".join(predict.VISIBILITY_COLUMNS)] and lines[0].startswith("case,plane,n_covered,")


def test_a_singular_case_fails_alone_in_the_closed_loop_too(tmp_path):
    """`run` runs each case on its own (stages/case.py): the singular one stops at its predict stage with the cause,
    before anything is rendered."""
    from pipeline.stages.case import run_case

    outcome = run_case(_singular_config(), 0, str(tmp_path))
    assert not outcome.ok and outcome.error.startswith("predict: AdjustmentError: case 'line': expected the two rays")
    folder = tmp_path / "cases" / "line"
    assert "AdjustmentError" in (folder / "error.txt").read_text() and not list(folder.glob("station*"))


def test_a_base_too_short_for_the_image_noise_leaves_the_simulation_out(tmp_path):
    """A 2 mm base at 30 m: the parallax (4 um) is below its noise (28 um), the noisy parallax changes sign, and
    equations 4-6 divided by zero: simulation_*_mm was inf. Now the simulation is not given, with the reason; the
    other models, which propagate to first order, are."""
    from pipeline.config import parse_config
    from pipeline.stages import predict as stage

    short = {"name": "short", "camera": "C-120",
             "stations": [{"position_m": [11.4, 30, 2]}, {"position_m": [11.402, 30, 2]}]}  # fmt: skip
    cfg = parse_config({"image_sigma_um": 20, "simulation": {"trials": 50}, "cases": [short]})
    (r,) = predict.predict(cfg)
    assert np.isnan(r.sigma_mm["simulation"]).all() and np.isnan(r.simulation_se_mm).all()
    assert np.isfinite(r.sigma_mm["covariance"]).all() and np.isfinite(r.sigma_mm["proposed"]).all()
    (note,) = r.notes
    assert note.startswith("the image noise reaches the parallax: ") and "simulation is not given" in note
    stage.main(cfg, tmp_path / "run", show_progress=False)
    with open(tmp_path / "run" / "comparison.csv", newline="") as fh:
        (row,) = csv.DictReader(fh)
    assert row["simulation_X_mm"] == row["simulation_se_Z_mm"] == "" and float(row["covariance_Y_mm"]) > 0
    assert "image noise reaches the parallax" in (tmp_path / "run" / "report.md").read_text()


def test_overlapping_plates_refuse_the_whole_config_before_any_case(tmp_path):
    """Plates wider than the grid step are the test object's error, not each case's: predict refuses the config
    (a ConfigError, exit 2) instead of failing every case with the same message."""
    from pipeline.config import parse_config
    from pipeline.errors import ConfigError

    cfg = parse_config({"test_object": {"x_m": {"start": 0, "stop": 1e-300, "step": 1e-300}},
                        "cases": [_OK_CASE]})  # fmt: skip
    with pytest.raises(ConfigError, match=r"expected plates narrower than the X grid step \(1e-300 m\), found a plate "
                                          r"0\.6 m wide .* at most 3\.17e-301 m or a coarser grid"):  # fmt: skip
        predict.predict(cfg, failed={})
