"""Orientation from the photos end to end: a small convergent pair rendered, detected, oriented from its photos
and judged at the check points (check_points.csv, comparison.csv columns, report section, figure); a case whose
control the photos did not measure fails alone; a re-run reads the stage's files back."""

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.config import parse_config
from pipeline.errors import CasesFailed
from pipeline.stages import orient, run

from .run_helpers import read_rows

# configs/convergent.yaml's phi15 pair at a coarser pitch over a 5 x 4 x 2 test object, ROI renders, one image-mode
# realisation: ~40 s on two shared cores. The control sigma is of the order of the model's own errors
# (~0.002-0.006 mm: the detector is at ~0.004 um on the film), so both shares of the rigorous prediction count.
TINY_ORIENT = {
    "name": "tiny-orient",
    "simulation": {"trials": 200, "seed": 1},
    "compare": {"comparator_repetitions": 3, "image_repetitions": 1},
    "test_object": {"planes_y_m": [0, 2], "x_m": {"start": 0, "stop": 6, "step": 1.5},
                    "z_m": {"start": 0, "stop": 3, "step": 1}, "target_diameter_m": 0.15},
    "cameras": {"aps": {"principal_distance_mm": 20, "format_mm": [23.6, 15.6], "pixel_pitch_um": 7.5},
                # the blind case measures nothing whatever its pixels: coarse ones keep its two renders cheap
                "aps-coarse": {"principal_distance_mm": 20, "format_mm": [23.6, 15.6], "pixel_pitch_um": 40}},
    "render": {"roi": True},
    "cases": [
        {"name": "conv", "camera": "aps",
         "stations": [{"position_m": [0.412, 10.409, 1.5], "rotation_deg": [0, 15, 0]},
                      {"position_m": [5.588, 10.409, 1.5], "rotation_deg": [0, -15, 0]}],
         "orientation": {"method": "photos", "control": {"pattern": "spread8"}, "control_sigma_mm": 0.005,
                         "control_noise_seed": 3}},
        # looking past the object, 100 m to its side: nothing measured, so its control cannot be found (a
        # run-time error)
        {"name": "blind", "camera": "aps-coarse",
         "stations": [{"position_m": [100.412, 10.409, 1.5]}, {"position_m": [105.588, 10.409, 1.5]}],
         "orientation": {"method": "photos", "control": {"ids": [0, 4, 15, 19]}}},
    ],
}  # fmt: skip
FIRST_COLUMNS = ["target_id", "role", "X_m", "Y_m", "Z_m", "error_X_mm", "error_Y_mm", "error_Z_mm",
                 "hallert_plan_mm", "hallert_height_mm", "sigma_X_mm", "sigma_Y_mm", "sigma_Z_mm"]  # fmt: skip


@pytest.fixture(scope="module")
def oriented_run(tmp_path_factory) -> Path:
    return run.main(parse_config(TINY_ORIENT), tmp_path_factory.mktemp("orient") / "run", show_progress=False)


@pytest.mark.slow
def test_a_pair_oriented_from_its_photos_is_judged_at_its_check_points(oriented_run):
    out = oriented_run
    rows = {r["case"]: r for r in read_rows(out / "comparison.csv")}
    r = rows["conv"]
    assert r["status"] == "ok", r["error"]
    points = read_rows(out / "cases" / "conv" / "check_points.csv")
    assert list(points[0])[:13] == FIRST_COLUMNS
    check = [p for p in points if p["role"] == "check"]
    control = [p for p in points if p["role"] == "control"]
    assert len(control) == int(r["orientation_n_control"]) == 8 and len(check) == int(r["orientation_n_check"])
    assert len(points) == int(r["n_measured"])  # every target measured on both photos, once
    # the control carries its noise; a check point has no given coordinates
    assert all(p["control_X_m"] == "" for p in check) and all(p["control_X_m"] != "" for p in control)
    # the summary is the check points' RMS (6 decimals in the files)
    err = np.array([[float(p[f"error_{a}_mm"]) for a in "XYZ"] for p in check])
    sig = np.array([[float(p[f"sigma_{a}_mm"]) for a in "XYZ"] for p in check])
    assert float(r["check_measured_plan_mm"]) == pytest.approx(np.sqrt(np.mean(err[:, [0, 2]] ** 2)), abs=2e-6)
    assert float(r["check_measured_height_mm"]) == pytest.approx(np.sqrt(np.mean(err[:, 1] ** 2)), abs=2e-6)
    assert float(r["check_rigorous_plan_mm"]) == pytest.approx(np.sqrt(np.mean(sig[:, [0, 2]] ** 2)), abs=2e-6)
    # the measured check-point errors are consistent with the rigorous prediction: each ratio inside its 95 %
    # interval (chi2 with the check points' Satterthwaite dof; fixed seeds, deterministic). Measured at the time of
    # writing: plan 0.88 in 0.47-1.54 (nu 6.4), height 0.87 in 0.53-1.47 (nu 8.3); Hallert 1.05 / 0.93
    for q in ("plan", "height"):
        ratio = float(r[f"check_ratio_rigorous_{q}"])
        assert float(r[f"check_ratio_rigorous_{q}_lo"]) <= ratio <= float(r[f"check_ratio_rigorous_{q}_hi"]), q
        # the mm columns keep 6 decimals of values ~0.004 mm: the ratio of two of them to ~3e-4
        quotient = float(r[f"check_measured_{q}_mm"]) / float(r[f"check_rigorous_{q}_mm"])
        assert ratio == pytest.approx(quotient, rel=1e-3)
    assert r["check_verdict"] == "consistent"
    # the relative orientation's sigma0 against the detector's own covariances: near 1 when they are right
    # (measured 1.25: the detector's sigma is ~20 % optimistic here, as the image mode's precision check says too)
    assert 0.5 < float(r["orientation_relative_sigma0"]) < 2.0
    assert float(r["mu_plan_mm"]) > 0 and float(r["mu_height_mm"]) > 0
    # comparator mode: the pair oriented from each of the 3 comparator draws; the comparator's sigma (5 um by
    # default) is ~1000 times the detector's, so its check-point errors are far larger, and pooled over the
    # draws (nu about 3 times one draw's)
    assert int(r["comparator_check_repetitions"]) == 3
    for q in ("plan", "height"):
        ratio = float(r[f"comparator_check_ratio_rigorous_{q}"])
        lo, hi = (
            float(r[f"comparator_check_ratio_rigorous_{q}_lo"]),
            float(r[f"comparator_check_ratio_rigorous_{q}_hi"]),
        )
        assert lo <= ratio <= hi, (q, lo, ratio, hi)
        assert float(r[f"comparator_check_measured_{q}_mm"]) > 20 * float(r[f"check_measured_{q}_mm"]), q
        assert float(r[f"comparator_check_ratio_rigorous_{q}_nu"]) > 1.5 * float(r[f"check_ratio_rigorous_{q}_nu"]), q
    assert r["comparator_check_verdict"] == "consistent"
    md = (out / "report.md").read_text()
    assert "## Orientation from the photographs" in md and "| conv | 8 / " in md
    assert "| conv | 3 × 5 |" in md
    assert (out / "figures" / "orientation_case_conv.png").read_bytes()[:4] == b"\x89PNG"
    # the other case failed in the orient stage with the reason, and only it
    assert rows["blind"]["status"] == "failed"
    assert "orient: AdjustmentError" in rows["blind"]["error"]
    assert "expected every control target measured on both photos, found [0, 4, 15, 19] not" in rows["blind"]["error"]
    assert not (out / "cases" / "blind" / "check_points.csv").exists()


@pytest.mark.slow
def test_a_re_run_reads_the_orientation_back(oriented_run):
    out = oriented_run
    before = {name: (out / "cases" / "conv" / name).read_bytes() for name in ("check_points.csv", "orientation.json")}
    assert json.loads((out / "cases" / "conv" / "stages" / "orient.json").read_text())["reused"] is False
    run.main(parse_config(TINY_ORIENT), out, show_progress=False)
    stamp = json.loads((out / "cases" / "conv" / "stages" / "orient.json").read_text())
    assert stamp["reused"] is True
    for name, data in before.items():
        assert (out / "cases" / "conv" / name).read_bytes() == data, name
    # the stage alone (`python -m pipeline orient`): the same files, again and when forced to orient anew
    orient.main(parse_config(TINY_ORIENT), out, cases=["conv"], show_progress=False)
    assert json.loads((out / "cases" / "conv" / "stages" / "orient.json").read_text())["reused"] is True
    orient.main(parse_config(TINY_ORIENT), out, overwrite=True, cases=["conv"], show_progress=False)
    assert json.loads((out / "cases" / "conv" / "stages" / "orient.json").read_text())["reused"] is False
    for name, data in before.items():
        assert (out / "cases" / "conv" / name).read_bytes() == data, name
    with pytest.raises(CasesFailed, match=r"case blind: .*expected every control target measured") as failed:
        orient.main(parse_config(TINY_ORIENT), out, show_progress=False)
    # the other case went on; the command line names the failed one and exits 1 (pipeline/__main__.py)
    assert len(failed.value.failures) == 1 and failed.value.failures[0].startswith("blind: ")
