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
    assert "cases[0].stations: expected exactly 2 stations" in proc.stderr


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
