"""`python -m pipeline detect` on a run folder of analytic images laid out as the render stage writes them."""

import csv
import subprocess
import sys

import numpy as np
import pytest

from pipeline.camera.exposure import case_exposures
from pipeline.camera.model import CameraModel
from pipeline.config import load_config, parse_config
from pipeline.detect.table import DETECTION_COLUMNS
from pipeline.imaging import synthetic
from pipeline.stages import detect
from pipeline.testfield.grid import build_test_object
from pipeline.testfield.plates import plate_layout

from .conftest import REPO

CONFIG = {
    "name": "detect-small",
    "test_object": {"planes_y_m": [0], "x_m": {"start": 0, "stop": 2, "step": 1},
                    "z_m": {"start": 0, "stop": 2, "step": 2},
                    "target_diameter_m": 0.2},
    "cameras": {"small": {"principal_distance_mm": 30, "format_mm": [16, 12], "pixel_pitch_um": 10,
                          "principal_point_mm": [0.2, -0.1]}},
    "cases": [{"name": "a", "camera": "small", "stations": [{"position_m": [0.8, 8, 1]}, {"position_m": [1.2, 8, 1]}]}],
}  # fmt: skip


def _write_exr(path, image):
    import OpenEXR

    with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, {"Y": image}) as f:
        f.write(str(path))


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    import yaml

    root = tmp_path_factory.mktemp("detect-run")
    config_path = root / "config.yaml"
    config_path.write_text(yaml.safe_dump(CONFIG))
    config = parse_config(CONFIG)
    layout = plate_layout(config.test_object)
    obj = build_test_object(config.test_object)
    case = config.cases[0]
    rng = np.random.default_rng(7)
    for k, exposure in enumerate(case_exposures(config, case)):
        folder = root / "run" / "cases" / "a" / f"station{k + 1}"
        folder.mkdir(parents=True)
        camera = exposure.camera
        uv, depth_m = exposure.project_px(obj.points_m)
        px_per_m = camera.c_px / depth_m
        plates = [
            synthetic.PlateInstance(int(i), synthetic.fronto_parallel(tuple(uv[i]), px_per_m[i])) for i in obj.target_id
        ]
        image = synthetic.synthetic_image((camera.height_px, camera.width_px), layout, plates, 0.7, 0.01, rng)
        _write_exr(folder / "image.exr", image)
        with (folder / "truth.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["target_id", "plane", "X_m", "Y_m", "Z_m", "u_px", "v_px", "visible", "in_image"])
            for i in obj.target_id:
                w.writerow([i, 0, *obj.points_m[i], *uv[i], 1, 1])
    bad = root / "run" / "cases" / "a" / "station3"
    bad.mkdir()
    (bad / "image.exr").write_bytes(b"not an exr")
    return config_path, root / "run"


def test_stage_writes_detections_and_a_report_and_survives_a_corrupt_image(run_folder):
    config_path, run_dir = run_folder
    detect.main(load_config(config_path), run_dir, show_progress=False)
    with (run_dir / "detect_summary.csv").open() as fh:
        rows = {r["exposure"]: r for r in csv.DictReader(fh)}
    assert "readable OpenEXR" in rows["station3"]["error"]
    for name in ("station1", "station2"):
        r = rows[name]
        assert r["error"] == ""
        assert int(r["n_found"]) == int(r["n_visible"]) == 6
        assert int(r["n_false"]) == 0 and int(r["n_misidentified"]) == 0
        assert max(abs(float(r["mean_u_px"])), abs(float(r["mean_v_px"]))) < 0.01
        with (run_dir / "cases" / "a" / name / "detections.csv").open() as fh:
            det = list(csv.DictReader(fh))
        assert list(det[0])[:8] == list(DETECTION_COLUMNS[:8])
        with (run_dir / "cases" / "a" / name / "truth.csv").open() as fh:
            truth = {int(t["target_id"]): t for t in csv.DictReader(fh)}
        camera = CameraModel.of(parse_config(CONFIG).camera("small"))
        pitch = camera.pixel_pitch_mm
        for d in det:
            t = truth[int(d["target_id"])]
            x_mm, z_mm = camera.ideal_from_pixel(np.array([[float(t["u_px"]), float(t["v_px"])]]))[0]
            assert float(d["x_mm"]) == pytest.approx(x_mm, abs=2e-4)  # 0.02 px at 10 µm
            assert float(d["z_mm"]) == pytest.approx(z_mm, abs=2e-4)
            # no distortion: the film sigmas are the pixel sigmas times the pitch; the tolerance is the CSV's
            # rounding (6 decimals: 5e-7 px times the 10 um pitch, plus 5e-7 um)
            pitch_um = pitch * 1e3
            assert float(d["sigma_x_um"]) == pytest.approx(float(d["sigma_u_px"]) * pitch_um, abs=1e-5)
            assert float(d["sigma_z_um"]) == pytest.approx(float(d["sigma_v_px"]) * pitch_um, abs=1e-5)
    assert "Done-when figures" in (run_dir / "detect_report.md").read_text()


def test_command_line_exits_1_and_names_the_exposure_that_failed(run_folder, capsys):
    from pipeline.__main__ import EXIT_SOME_FAILED, main

    config_path, run_dir = run_folder
    assert main(["detect", str(config_path), "--out", str(run_dir), "--quiet"]) == EXIT_SOME_FAILED
    err = capsys.readouterr().err
    assert "failed exposure a/station3:" in err and "readable OpenEXR" in err and "station1" not in err


def test_command_line_refuses_a_folder_without_renders(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "pipeline", "detect", str(REPO / "configs" / "paper_table1.yaml"),
         "--out", str(tmp_path)],
        capture_output=True, text=True, cwd=REPO, check=False,
    )  # fmt: skip
    assert out.returncode == 2
    assert "expected a run folder holding renders" in out.stderr and "fix:" in out.stderr
