"""The closed loop, `python -m pipeline run`: the quick config end to end, resume after a kill, a failing case,
the Dask path, and the HTML report in a real browser."""

import csv
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.config import load_config
from pipeline.detect.bound import crlb_of

from .conftest import REPO

QUICK = REPO / "configs" / "quick.yaml"

TINY = {
    "name": "tiny",
    "simulation": {"trials": 200, "seed": 1},
    # two image-mode realisations: `auto` asks for 48 of one case here, which tests nothing more (and took minutes)
    "compare": {"comparator_repetitions": 3, "image_repetitions": 2},
    "cameras": {"small": {"principal_distance_mm": 64, "format_mm": [36, 24], "pixel_pitch_um": 30}},
    "cases": [
        {"name": "good", "camera": "small",
         "stations": [{"position_m": [11.4, 8, 1]}, {"position_m": [12.0, 8, 1]}]},
        # looking away from the object: nothing to detect, so the case fails in the compare stage
        {"name": "blind", "camera": "small",
         "stations": [{"position_m": [11.4, 8, 1], "rotation_deg": [0, 180, 0]},
                      {"position_m": [12.0, 8, 1], "rotation_deg": [0, 180, 0]}]},
    ],
}  # fmt: skip


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _cmd(config: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "pipeline", "run", str(config), "--out", str(out), "--quiet", *extra]


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """The quick config, killed once after its first case rendered, then resumed to the end."""
    out = tmp_path_factory.mktemp("quick") / "run"
    proc = subprocess.Popen(_cmd(QUICK, out), cwd=REPO, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip
    stamp = out / "cases" / "7" / "stages" / "render.json"
    deadline = time.time() + 600
    while not stamp.is_file() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.2)
    assert stamp.is_file(), proc.stderr.read().decode() if proc.poll() is not None else "no render stamp in time"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    renders = {p: p.stat().st_mtime_ns for p in (out / "cases" / "7").glob("station*/image.exr")}
    assert len(renders) == 2
    assert not (out / "comparison.csv").exists()
    done = subprocess.run(_cmd(QUICK, out), cwd=REPO, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr
    return out, renders


def _children(pid: int) -> set[int]:
    out = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.add(int(stat.parent.name))
    return out


def _alive(pids: set[int]) -> set[int]:
    alive = set()
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            alive.add(pid)
    return alive


@pytest.mark.slow
def test_sigterm_stops_the_workers_too(tmp_path):
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(TINY))
    out = tmp_path / "run"
    proc = subprocess.Popen(_cmd(config, out, "--workers", "2"), cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)  # fmt: skip
    deadline = time.time() + 120
    workers: set[int] = set()
    while proc.poll() is None and time.time() < deadline and not (out / "cases" / "good" / "stages").is_dir():
        time.sleep(0.1)
    workers = _children(proc.pid)
    assert proc.poll() is None and workers, "the run should be busy in its workers"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) != 0
    deadline = time.time() + 10
    while _alive(workers) and time.time() < deadline:
        time.sleep(0.2)
    assert not _alive(workers), f"workers {_alive(workers)} outlived the run"


@pytest.mark.slow
def test_resume_after_a_killed_run_keeps_the_finished_renders(quick_run):
    out, renders = quick_run
    for path, mtime in renders.items():
        assert path.stat().st_mtime_ns == mtime, f"{path} was rendered again"
    assert not list(out.rglob("*.tmp*")), "a killed write left a temporary file"


@pytest.mark.slow
def test_quick_run_end_to_end(quick_run):
    out, _ = quick_run
    rows = {r["case"]: r for r in _rows(out / "comparison.csv")}
    assert set(rows) == {"7", "17"} and all(r["status"] == "ok" for r in rows.values())
    for name, r in rows.items():
        truth = _rows(out / "cases" / name / "station1" / "truth.csv")
        visible = {int(t["target_id"]) for t in truth if t["visible"] == "1"}
        det_rows = _rows(out / "cases" / name / "station1" / "detections.csv")
        dets = {int(d["target_id"]) for d in det_rows}
        assert len(visible & dets) >= 0.99 * len(visible), name
        # no false or misidentified detection: each one lies within 0.5 px of the true centre of its id
        where = {int(t["target_id"]): (float(t["u_px"]), float(t["v_px"])) for t in truth}
        for d in det_rows:
            u, v = where[int(d["target_id"])]
            assert np.hypot(float(d["u_px"]) - u, float(d["v_px"]) - v) < 0.5, (name, d["target_id"])
        # the detector at 30 um pitch: about 0.02 px = 0.6 um against truth; the paper assumes 5 um
        assert float(r["sigma_image_truth_um"]) < 1.5
        # comparator mode: the paper's simulation through real images agrees with the rigorous prediction
        assert r["comparator_verdict"] == "consistent", r["comparator_verdict"]
        for a in "XYZ":
            ratio = float(r[f"comparator_ratio_covariance_{a}"])
            assert float(r[f"comparator_ratio_lo_{a}"]) <= ratio <= float(r[f"comparator_ratio_hi_{a}"])
            # measured through images vs the paper's own simulation for the same points: within 3.5 standard
            # errors, the measured RMS's (from its 95 % interval) and the simulation's own combined (0.1-0.28 for
            # the 70 / 21 points of these cases and 10 repetitions; measured 0.88-1.03)
            se_measured = (float(r[f"comparator_ratio_hi_{a}"]) - float(r[f"comparator_ratio_lo_{a}"])) / (2 * 1.96)
            se_simulation = float(r[f"simulation_se_{a}_mm"]) / float(r[f"simulation_{a}_mm"])
            tolerance = 3.5 * math.hypot(se_measured, se_simulation)
            assert float(r[f"comparator_ratio_simulation_{a}"]) == pytest.approx(1.0, abs=tolerance), (name, a)
            assert np.isfinite(float(r[f"measured_{a}_mm"]))
        assert int(r["comparator_repetitions"]) == 10
        # image mode: the config's two realisations and their shared share of the noise (realisation 1 was once a
        # copy of realisation 0, same seed key: rho = 1). Each traces its rim pixels anew, so they share only the
        # detector's deterministic residue: rho ~0. At rho = 0 the one-way ANOVA estimate from K = 2 repetitions of
        # n points has a standard error of 1 / sqrt(n - 1) (0.12 and 0.22 for the 70 / 21 points of these cases;
        # measured 0.11 and 0.00): within 3 of them
        assert int(r["repetitions"]) == 2
        n_points = int(r["n_measured"])
        assert float(r["repetition_correlation"]) <= 3 / math.sqrt(n_points - 1), (name, n_points)
        # each p-value and its interval come from the same distribution: p >= 0.05 exactly when the ratio lies
        # inside the 95 % interval (the comparator verdict above is "consistent", so all its p-values are >= 0.05)
        for prefix in ("", "comparator_"):
            for a in "XYZ":
                ratio = float(r[f"{prefix}ratio_covariance_{a}"])
                inside = float(r[f"{prefix}ratio_lo_{a}"]) <= ratio <= float(r[f"{prefix}ratio_hi_{a}"])
                assert (float(r[f"{prefix}p_{a}"]) >= 0.05) == inside, (name, prefix, a)
    rep0 = (out / "cases" / "7" / "station1" / "detections.csv").read_text()
    assert rep0 != (out / "cases" / "7" / "station1" / "detections_rep1.csv").read_text()
    # the detector's precision per exposure, from the run's own detections (no second detection)
    summary = _rows(out / "detect_summary.csv")
    assert len(summary) == 4 and all(s["error"] == "" for s in summary)
    bound_of = crlb_of(load_config(QUICK))  # (2, 2) bound of a disc of a given image ellipse in these images
    num = den = 0.0
    for s in summary:
        assert s["n_found"] == s["n_visible"] and s["n_misidentified"] == "0" and s["n_false"] == "0"
        n, ratio, crlb = int(s["n_found"]), float(s["rms_over_crlb"]), float(s["crlb_px"])
        # the image's bound is the RMS of its targets' bounds, which shrink as the disc grows: it lies between
        # the bounds of its largest and its smallest detected disc (2 %: a disc's bound moves with its sub-pixel
        # phase and shape by up to 1.5 %)
        radii = [float(d["radius_px"]) for d in _rows(out / "cases" / s["case"] / s["exposure"] / "detections.csv")]
        per_axis = [math.sqrt(np.trace(bound_of(np.zeros(2), r * np.eye(2))) / 2) for r in (max(radii), min(radii))]
        assert per_axis[0] * 0.98 <= crlb <= per_axis[1] * 1.02, (s["case"], s["exposure"])
        # one image's RMS over 2n coordinates has a relative standard error of 1 / sqrt(4n) (11 % for the
        # 19 targets of case 17 station 1): each image within 3 of them of the 1.5 done-when line ...
        assert ratio <= 1.5 * (1 + 3 / math.sqrt(4 * n))
        num, den = num + n * (ratio * crlb) ** 2, den + n * crlb**2
    # ... and all 209 targets together (SE 3.5 %) within 1.5 x the bound (measured 1.27)
    assert math.sqrt(num / den) <= 1.5
    assert "RMS / CRLB" in (out / "detect_report.md").read_text()
    points = _rows(out / "cases" / "7" / "points.csv")
    assert len(points) == int(rows["7"]["n_measured"]) and {"error_X_mm", "plane"} <= set(points[0])
    md = (out / "report.md").read_text()
    assert "## Verdicts" in md and "comparator mode" in md and "![" in md
    # the agreement line counts the cases whose three image-mode ratios are within 1 +- 0.15, as in the CSV
    inside = sum(all(abs(float(r[f"ratio_covariance_{a}"]) - 1) <= 0.15 for a in "XYZ") for r in rows.values())
    image_section = md.split("### image mode", 1)[1]
    assert f"within [0.85, 1.15] on all three axes: {inside} of 2 cases" in image_section
    for fig in ("ratio_comparator.png", "ratio_image.png", "image_residuals.png"):
        assert (out / "figures" / fig).read_bytes()[:4] == b"\x89PNG"


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.slow
def test_html_report_opens_in_headless_chromium(quick_run, tmp_path):
    browser = _chromium()
    if browser is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing on CI: scripts/setup.sh installs Debian's chromium package")
        pytest.skip("chromium not installed (scripts/setup.sh installs it as root)")
    out, _ = quick_run
    page = (out / "report.html").resolve().as_uri()
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={tmp_path / 'profile'}"]  # fmt: skip
    dom = subprocess.run([browser, *flags, "--dump-dom", page], capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert "Measured against predicted accuracy: quick" in dom.stdout
    assert dom.stdout.count("<img") >= 4 and "data:image/png;base64," in dom.stdout
    shot = tmp_path / "shot.png"
    subprocess.run([browser, *flags, "--window-size=1400,2400", f"--screenshot={shot}", page],
                   capture_output=True, timeout=120, check=True)  # fmt: skip
    import cv2

    img = cv2.imread(str(shot), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.shape == (2400, 1400)
    # a rendered page: mostly white background with dark text, tables and figures on it
    assert 0.5 < (img > 200).mean() < 0.995 and (img < 100).mean() > 0.002


@pytest.fixture(scope="module")
def tiny_config(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("tiny") / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY))
    return path


@pytest.fixture(scope="module")
def tiny_run(tiny_config, tmp_path_factory) -> Path:
    """The tiny config run in local processes (its good case is compared with a Dask run below)."""
    from pipeline.stages import run

    return run.main(load_config(tiny_config), tmp_path_factory.mktemp("tiny-run") / "run", show_progress=False)


@pytest.mark.slow
def test_a_failing_case_does_not_stop_the_others(tiny_run):
    out = tiny_run
    rows = {r["case"]: r for r in _rows(out / "comparison.csv")}
    assert rows["good"]["status"] == "ok"
    # the good case was judged: a ratio on every axis with its interval around 1. Whether one seeded realisation
    # of 8 points falls inside is chance (5 % per axis): the intervals' calibration is tests/test_statistics.py's
    # Monte Carlo. (Measured: 0.70 / 0.70 / 0.65, then 0.60 / 0.57 / 0.69 with Y below its 0.65-1.35 after a render
    # change; 40 fresh sensor draws on its linear images gave RMS / detector sigma 1.04-1.10.)
    for a in "XYZ":
        ratio = float(rows["good"][f"ratio_covariance_{a}"])
        assert 0 < ratio < 10 and float(rows["good"][f"ratio_lo_{a}"]) < 1 < float(rows["good"][f"ratio_hi_{a}"]), a
    assert rows["blind"]["status"] == "failed"
    assert "expected targets detected on both photos, found 0" in rows["blind"]["error"]
    assert "Traceback" in (out / "cases" / "blind" / "error.txt").read_text()
    assert "## Failed cases" in (out / "report.md").read_text()


@pytest.mark.slow
def test_dask_local_cluster(tiny_config, tiny_run, tmp_path):
    from distributed import LocalCluster

    from pipeline.stages import run

    data = yaml.safe_load(tiny_config.read_text())
    data["cases"] = data["cases"][:1]
    cfg = tmp_path / "one.yaml"
    cfg.write_text(yaml.safe_dump(data))
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        out = run.main(load_config(cfg), tmp_path / "run", scheduler=cluster.scheduler_address, show_progress=False)
    (row,) = _rows(out / "comparison.csv")
    assert row["status"] == "ok" and int(row["n_measured"]) >= 2
    (again,) = [r for r in _rows(tiny_run / "comparison.csv") if r["case"] == "good"]
    # the same case (same index, hence the same seeds), the same numbers, whichever executor ran it and whatever
    # other case shared its run (the local run of the whole tiny config)
    assert row == again


def test_a_run_folder_of_another_config_is_refused(tiny_config, tmp_path):
    from pipeline.errors import RunFolderError
    from pipeline.stages import run

    out = tmp_path / "run"
    out.mkdir()
    (out / "config.resolved.yaml").write_text(json.dumps({"name": "other"}))
    with pytest.raises(RunFolderError, match="holds a run of another config.*--overwrite"):
        run.main(load_config(tiny_config), out, show_progress=False)


# comparison.csv's header for a config whose cases all have known orientation, as written before orientation from
# the photos existed (tests/test_orientation_run.py covers the other kind): no column added, none moved
KNOWN_ORIENTATION_HEADER = (
    "case", "status", "camera", "n_plane1", "n_plane2", "n_plane3", "present_X_mm", "present_Y_mm", "present_Z_mm",
    "proposed_X_mm", "proposed_Y_mm", "proposed_Z_mm", "integration_X_mm", "integration_Y_mm", "integration_Z_mm",
    "simulation_X_mm", "simulation_Y_mm", "simulation_Z_mm", "covariance_X_mm", "covariance_Y_mm", "covariance_Z_mm",
    "simulation_se_X_mm", "simulation_se_Y_mm", "simulation_se_Z_mm", "centre_distance_m", "n_measured",
    "repetitions", "sigma_image_um", "sigma_image_truth_um", "repetition_correlation", "measured_X_mm",
    "measured_Y_mm", "measured_Z_mm", "measured_eq456_X_mm", "measured_eq456_Y_mm", "measured_eq456_Z_mm",
    "predicted_covariance_X_mm", "predicted_covariance_Y_mm", "predicted_covariance_Z_mm", "ratio_present_X",
    "ratio_present_Y", "ratio_present_Z", "ratio_proposed_X", "ratio_proposed_Y", "ratio_proposed_Z",
    "ratio_integration_X", "ratio_integration_Y", "ratio_integration_Z", "ratio_simulation_X", "ratio_simulation_Y",
    "ratio_simulation_Z", "ratio_covariance_X", "ratio_covariance_Y", "ratio_covariance_Z", "ratio_lo_X",
    "ratio_hi_X", "ratio_lo_Y", "ratio_hi_Y", "ratio_lo_Z", "ratio_hi_Z", "p_X", "p_Y", "p_Z", "joint_lo_X",
    "joint_hi_X", "joint_lo_Y", "joint_hi_Y", "joint_lo_Z", "joint_hi_Z", "p_joint", "verdict", "sigma_claimed_um",
    "sigma_hat_over_claimed", "sigma_hat_over_claimed_lo", "sigma_hat_over_claimed_hi", "sigma_truth_over_claimed",
    "sigma_truth_over_claimed_lo", "sigma_truth_over_claimed_hi", "mean_residual_um", "mean_residual_p",
    "precision_flags", "photo_correlation_x", "photo_correlation_x_lo", "photo_correlation_x_hi",
    "photo_correlation_z", "photo_correlation_z_lo", "photo_correlation_z_hi", "ratio_correlated_X",
    "ratio_correlated_Y", "ratio_correlated_Z", "comparator_n_measured", "comparator_repetitions",
    "comparator_sigma_image_um", "comparator_sigma_image_truth_um", "comparator_repetition_correlation",
    "comparator_measured_X_mm", "comparator_measured_Y_mm", "comparator_measured_Z_mm",
    "comparator_measured_eq456_X_mm", "comparator_measured_eq456_Y_mm", "comparator_measured_eq456_Z_mm",
    "comparator_predicted_covariance_X_mm", "comparator_predicted_covariance_Y_mm",
    "comparator_predicted_covariance_Z_mm", "comparator_ratio_present_X", "comparator_ratio_present_Y",
    "comparator_ratio_present_Z", "comparator_ratio_proposed_X", "comparator_ratio_proposed_Y",
    "comparator_ratio_proposed_Z", "comparator_ratio_integration_X", "comparator_ratio_integration_Y",
    "comparator_ratio_integration_Z", "comparator_ratio_simulation_X", "comparator_ratio_simulation_Y",
    "comparator_ratio_simulation_Z", "comparator_ratio_covariance_X", "comparator_ratio_covariance_Y",
    "comparator_ratio_covariance_Z", "comparator_ratio_lo_X", "comparator_ratio_hi_X", "comparator_ratio_lo_Y",
    "comparator_ratio_hi_Y", "comparator_ratio_lo_Z", "comparator_ratio_hi_Z", "comparator_p_X", "comparator_p_Y",
    "comparator_p_Z", "comparator_joint_lo_X", "comparator_joint_hi_X", "comparator_joint_lo_Y",
    "comparator_joint_hi_Y", "comparator_joint_lo_Z", "comparator_joint_hi_Z", "comparator_p_joint",
    "comparator_verdict", "n_measurable_plane1", "n_detected_plane1", "n_measurable_plane2", "n_detected_plane2",
    "n_measurable_plane3", "n_detected_plane3", "error",
)  # fmt: skip


@pytest.mark.slow
def test_known_orientation_writes_the_files_and_columns_it_wrote_before(tiny_run):
    out = tiny_run
    with open(out / "comparison.csv", newline="") as fh:
        assert tuple(next(csv.reader(fh))) == KNOWN_ORIENTATION_HEADER
    assert "orientation" not in (out / "config.resolved.yaml").read_text()
    for case in ("good", "blind"):
        folder = out / "cases" / case
        assert not (folder / "check_points.csv").exists() and not (folder / "orientation.json").exists()
        assert not (folder / "stages" / "orient.json").exists()
    assert "Orientation from the photographs" not in (out / "report.md").read_text()
    assert not list((out / "figures").glob("orientation_*"))
