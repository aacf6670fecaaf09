"""The closed loop on a tiny config: a failing case does not stop the others, SIGTERM stops the workers too,
the Dask path gives the local numbers, a foreign run folder is refused, and known orientation writes what it
wrote before."""

import csv
import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from pipeline.config import load_config

from .conftest import REPO
from .run_helpers import read_rows, run_command

TINY = {
    "name": "tiny",
    "simulation": {"trials": 200, "seed": 1},
    # two image-mode realisations: `auto` asks for 48 of one case here, which tests nothing more (and took minutes)
    "compare": {"comparator_repetitions": 3, "image_repetitions": 2},
    "cameras": {"small": {"principal_distance_mm": 64, "format_mm": [36, 24], "pixel_pitch_um": 30}},
    "cases": [
        {"name": "good", "camera": "small",
         "stations": [{"position_m": [11.4, 8, 1]}, {"position_m": [12.0, 8, 1]}]},
        # looking past the object, 100 m to its side: nothing to detect, so the case fails in the compare stage
        {"name": "blind", "camera": "small",
         "stations": [{"position_m": [111.4, 8, 1]}, {"position_m": [112.0, 8, 1]}]},
    ],
}  # fmt: skip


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
@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_stopped_run_stops_its_workers_too(tmp_path, stop):
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(TINY))
    out = tmp_path / "run"
    # SIGINT as a terminal's Ctrl-C delivers it: pytest-xdist's workers ignore SIGINT, and an ignored signal is
    # inherited, so the child gets the default disposition back before it starts
    proc = subprocess.Popen(run_command(config, out, "--workers", "2"), cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    try:
        deadline = time.time() + 120
        while proc.poll() is None and time.time() < deadline and not (out / "cases" / "good" / "stages").is_dir():
            time.sleep(0.1)
        workers = _children(proc.pid)
        assert proc.poll() is None and workers, "the run should be busy in its workers"
        proc.send_signal(stop)
        assert proc.wait(timeout=30) != 0
    finally:
        if proc.poll() is None:  # a failed assertion must not leave the run going through the rest of the suite
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    if stop == signal.SIGINT:  # Ctrl-C: one line saying how to resume, no traceback, the shell's status 130
        err = proc.stderr.read().decode()
        assert proc.returncode == 130 and "the same command with the same --out resumes" in err, err[-2000:]
        assert "Traceback" not in err, err[-2000:]
    deadline = time.time() + 10
    while _alive(workers) and time.time() < deadline:
        time.sleep(0.2)
    assert not _alive(workers), f"workers {_alive(workers)} outlived the run"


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
    rows = {r["case"]: r for r in read_rows(out / "comparison.csv")}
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
def test_a_finished_run_shows_every_photograph_detected(tiny_config, tiny_run):
    from pipeline.stages.case import run_progress

    p = run_progress(tiny_run, load_config(tiny_config))
    tables = list((tiny_run / "cases").glob("*/station*/detections*.csv"))
    assert p.repetitions == (2, 2) and p.photos_done == len(tables) and p.photos_total == 8
    assert p.cases_per_stage["predict"] == p.cases_per_stage["render"] == 2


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
    (row,) = read_rows(out / "comparison.csv")
    assert row["status"] == "ok" and int(row["n_measured"]) >= 2
    (again,) = [r for r in read_rows(tiny_run / "comparison.csv") if r["case"] == "good"]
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


def test_the_command_exits_1_and_names_the_failed_case(tiny_run, capsys):
    from pipeline.__main__ import EXIT_SOME_FAILED, report_failures
    from pipeline.stages import run

    failed = run.failed_cases(tiny_run)  # what `pipeline run` reports after run.main, from comparison.csv
    assert len(failed) == 1 and failed[0].startswith("blind: compare: PipelineError: case blind: expected targets")
    assert report_failures("case", failed) == EXIT_SOME_FAILED and report_failures("case", []) == 0
    err = capsys.readouterr().err
    assert "failed case blind: compare:" in err and "traceback in cases/blind/error.txt" in err


@pytest.mark.slow
def test_a_re_run_gives_byte_identical_results(tiny_config, tiny_run, tmp_path):
    """Re-running a finished run reuses every render and detection table (their sha256 checked) and writes the
    same comparison.csv and report.md, byte for byte: cached tables round-trip exactly."""
    from pipeline.stages import run

    out = tmp_path / "again"
    shutil.copytree(tiny_run, out)
    run.main(load_config(tiny_config), out, show_progress=False)
    for name in ("comparison.csv", "report.md"):
        assert (out / name).read_bytes() == (tiny_run / name).read_bytes(), name


def _kill_when(proc: subprocess.Popen, ready, deadline_s: float = 180.0) -> None:
    """SIGKILL the run's whole process group as soon as ready() holds (polled every 20 ms)."""
    deadline = time.time() + deadline_s
    while proc.poll() is None and time.time() < deadline and not ready():
        time.sleep(0.02)
    assert proc.poll() is None, "the run ended before the moment it was to be killed at"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


@pytest.mark.slow
def test_a_run_killed_during_render_and_during_detect_resumes_to_the_same_bytes(tiny_config, tiny_run, tmp_path):
    """SIGKILL (no handler runs) while the good case renders its second photo, then while it detects, then a
    resume to the end: comparison.csv and report.md are byte-identical to the uninterrupted run's."""
    out = tmp_path / "run"
    good = out / "cases" / "good"
    moments = (
        ("render", lambda: (good / "station1" / "render.json").is_file()),
        ("detect", lambda: (good / "station1" / "detections.csv").is_file()),
    )
    for stage, ready in moments:
        quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
        proc = subprocess.Popen(run_command(tiny_config, out, "--workers", "1"), cwd=REPO, start_new_session=True,
                                **quiet)  # fmt: skip
        try:
            _kill_when(proc, ready)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        assert not (good / "stages" / f"{stage}.json").is_file(), f"killed after the {stage} stage, not during it"
    done = subprocess.run(run_command(tiny_config, out, "--workers", "1"), cwd=REPO, capture_output=True, text=True,
                          timeout=300)  # fmt: skip
    assert done.returncode == 1, done.stderr[-2000:]  # the blind case fails, as in the uninterrupted run
    for name in ("comparison.csv", "report.md"):
        assert (out / name).read_bytes() == (tiny_run / name).read_bytes(), name


def test_overwrite_replaces_only_a_folder_the_tool_made(tiny_config, tmp_path):
    from pipeline import runfolder
    from pipeline.errors import RunFolderError
    from pipeline.stages import run

    config = load_config(tiny_config)
    mine = tmp_path / "thesis"
    mine.mkdir()
    (mine / "chapter1.tex").write_text("years of work")
    with pytest.raises(RunFolderError, match=r"--overwrite replaces only a run folder made by this tool.*fix:"):
        run.main(config, mine, overwrite=True, show_progress=False)
    assert (mine / "chapter1.tex").read_text() == "years of work"
    # a folder this tool made (its marker inside) is replaced: the old run's files are gone
    made = runfolder.prepare(tmp_path / "old-run")
    (made / "comparison.csv").write_text("old")
    assert (made / runfolder.RUN_MARKER).is_file()
    fresh = run.prepare_run_dir(config, made, overwrite=True)
    assert fresh == made and not (made / "comparison.csv").exists() and (made / runfolder.RUN_MARKER).is_file()


def test_a_second_run_on_a_folder_in_use_is_refused(tiny_config, tmp_path):
    from pipeline import runfolder
    from pipeline.errors import RunFolderError
    from pipeline.stages import run

    config = load_config(tiny_config)
    out = runfolder.prepare(tmp_path / "run")
    with runfolder.locked(out):  # as a running `pipeline run` holds it
        with pytest.raises(RunFolderError, match=r"found it locked by a running pipeline; fix: wait"):
            run.main(config, out, show_progress=False)
        with pytest.raises(RunFolderError, match=r"locked by a running pipeline"):
            run.main(config, out, overwrite=True, show_progress=False)
        assert out.is_dir() and (out / runfolder.RUN_MARKER).is_file()  # --overwrite deleted nothing
    with runfolder.locked(out):  # released when the holder is done (or dies): the folder can be locked again
        pass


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
