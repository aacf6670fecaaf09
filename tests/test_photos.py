"""`python -m pipeline photos` on the real photographs of ../shared/real (a stereo rig of chessboard pairs, a ChArUco
board on a monitor) and on bad input: what issue 16 asks of the path, each figure against OpenCV on the same
detections."""

from __future__ import annotations

import csv
import dataclasses
import json
import shutil

import cv2
import numpy as np
import pytest

from pipeline.__main__ import main as cli
from pipeline.calibration.field import parse_points_csv
from pipeline.calibration.peers import kept_views, opencv_camera, opencv_stereo
from pipeline.config_photos import load_photos_config
from pipeline.errors import ConfigError
from pipeline.stages import photos

from .conftest import REPO

REAL = REPO.parent / "shared" / "real"
STEREO, CHARUCO = REPO / "configs" / "photos" / "real_stereo.yaml", REPO / "configs" / "photos" / "real_charuco.yaml"
needs_real = pytest.mark.skipif(not REAL.is_dir(), reason=f"the real photographs are not at {REAL}")


def _every_point_control(m: photos.Measurements) -> photos.Measurements:
    """The same detections with no check point held out: OpenCV's problem, for a like-for-like comparison."""
    return dataclasses.replace(m, field=dataclasses.replace(m.field, check=np.zeros(len(m.field.ids), bool)))


@pytest.fixture(scope="module")
def stereo_measured():
    config, base = load_photos_config(STEREO)
    return config, base, photos.measure(config, base, show_progress=False)


@pytest.fixture(scope="module")
def charuco_measured():
    config, base = load_photos_config(CHARUCO)
    return config, base, photos.measure(config, base, show_progress=False)


@pytest.fixture(scope="module")
def charuco_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("charuco") / "run"
    assert cli(["photos", str(CHARUCO), "--out", str(out), "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def stereo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("stereo") / "run"
    assert cli(["photos", str(STEREO), "--out", str(out), "--quiet"]) == 0
    return out


@needs_real
def test_stereo_rig_uses_every_image_within_the_reprojection_bound(stereo_run):
    summary = json.loads((stereo_run / "summary.json").read_text())
    assert summary["n_photos_used"] == 26 and summary["n_photos_skipped"] == 0
    assert summary["reprojection_rms_px"] <= 0.45
    rows = (stereo_run / "orientations.csv").read_text().splitlines()
    assert len(rows) == 27 and "rvec_0" in rows[0] and "omega_deg" in rows[0]
    for name in ("camera.yaml", "camera_left.yaml", "camera_right.yaml"):
        fs = cv2.FileStorage(str(stereo_run / name), cv2.FILE_STORAGE_READ)
        assert fs.getNode("camera_matrix").mat().shape == (3, 3)
        assert fs.getNode("distortion_coefficients").mat().size == 5
        assert (fs.getNode("image_width").real(), fs.getNode("image_height").real()) == (640, 480)
        assert fs.getNode("reprojection_rms_px").real() <= 0.45
        fs.release()
    fs = cv2.FileStorage(str(stereo_run / "rig_right.yaml"), cv2.FILE_STORAGE_READ)
    assert fs.getNode("R").mat().shape == (3, 3) and fs.getNode("T").mat().shape == (3, 1)
    html = (stereo_run / "report.html").read_text()
    assert html.count('id="fig-photo-') == 26  # the detections drawn over every photo


@needs_real
def test_stereo_rig_agrees_with_stereo_calibrate(stereo_measured):
    """On the same detections, every point as control (OpenCV's problem): the baseline within 1 % and the relative
    rotation within 0.05 deg of cv2.stereoCalibrate's (measured: 0.001 % and 0.002 deg)."""
    config, base, m = stereo_measured
    m = _every_point_control(m)
    ad = photos.adjust(config, base, m)
    rig = ad.summary["rig"][0]
    cv = opencv_stereo(kept_views(ad.cal, ad.photos, 0), kept_views(ad.cal, ad.photos, 1), (640, 480), True)
    assert cv.pairs == 13
    assert abs(rig["baseline"] / cv.baseline - 1) < 0.01
    d_rot = np.degrees(np.linalg.norm(cv2.Rodrigues(np.array(rig["R"]) @ cv.rotation.T)[0]))
    assert d_rot < 0.05


@needs_real
def test_check_points_inside_or_the_report_names_the_systematic_effect(stereo_run, charuco_run):
    for run_dir in (stereo_run, charuco_run):
        summary = json.loads((run_dir / "summary.json").read_text())
        report = (run_dir / "report.md").read_text()
        assert summary["n_check_points"] >= 6
        if not all(summary["check_inside"]):
            assert "Where the ratio leaves its interval, the evidence:" in report
            assert "neighbouring image points have correlated residuals" in report


@needs_real
def test_charuco_within_the_bound_and_opencv_inside_our_intervals(charuco_measured):
    """Reprojection RMS <= 0.35 px; c and the principal point within our 95 % intervals of cv2.calibrateCamera's
    with the same model (k1 k2 p1 p2 k3, aspect fixed) on the points the run kept. (On every detection, the 12
    points the run rejects included, OpenCV's c is 1.5 px lower: benchmarks/bench_photos.py prints both.)"""
    config, base, m = charuco_measured
    ad = photos.adjust(config, base, m)
    assert ad.summary["reprojection_rms_px"] <= 0.35
    cam = ad.summary["cameras"]["camera"]
    k_kept = opencv_camera(kept_views(ad.cal, ad.photos, 0), (1280, 720), fix_aspect=True).k_matrix
    for key, value in (("c_px", k_kept[1, 1]), ("cx_px", k_kept[0, 2]), ("cy_px", k_kept[1, 2])):
        assert abs(value - cam[key]) <= 1.96 * cam[f"sigma_{key}"], (key, value, cam[key])


# ---- bad input ------------------------------------------------------------------------------------------------


def _config(tmp_path, photos_yaml: str, extra: str = "") -> str:
    path = tmp_path / "photos.yaml"
    path.write_text(
        f"name: bad\nphotos:\n{photos_yaml}\ncamera: {{calibrate: true}}\ntest_field:\n"
        "  board: {type: charuco, squares: [18, 9], square_m: 0.02, marker_m: 0.015, dictionary: DICT_4X4_250}\n"
        + extra
    )
    return str(path)


def test_a_missing_photo_is_refused_before_anything_is_written(tmp_path, capsys):
    cfg = _config(tmp_path, "  - path: nowhere.jpg")
    out = tmp_path / "run"
    assert cli(["photos", cfg, "--out", str(out), "--quiet"]) == 2
    assert "nowhere.jpg" in capsys.readouterr().err and not out.exists()


def test_an_unreadable_photo_is_refused_and_an_earlier_run_kept(tmp_path, capsys):
    (tmp_path / "broken.jpg").write_bytes(b"\xff\xd8 not a jpeg at all")
    cfg = _config(tmp_path, "  - path: broken.jpg")
    out = tmp_path / "run"
    out.mkdir()
    (out / ".pipeline-run").touch()
    (out / "summary.json").write_text("{}")
    assert cli(["photos", cfg, "--out", str(out), "--quiet", "--overwrite"]) == 2
    err = capsys.readouterr().err
    assert "broken.jpg" in err and "expected a readable" in err
    assert (out / "summary.json").read_text() == "{}"  # nothing of the earlier run lost


def test_a_board_found_in_no_photo_is_a_clear_error(tmp_path, capsys):
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"blank{i}.png"), np.full((480, 640), 128, np.uint8))
    cfg = _config(tmp_path, "  - glob: blank*.png")
    assert cli(["photos", cfg, "--out", str(tmp_path / "run"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "found it in none" in err and "dictionary" in err


@needs_real
def test_too_few_photos_to_calibrate_keeps_the_detections(tmp_path, capsys):
    for name in ("00000001.jpg", "00000002.jpg"):
        shutil.copy(REAL / "charuco_monitor" / name, tmp_path / name)
    cfg = _config(tmp_path, "  - glob: '*.jpg'")
    out = tmp_path / "run"
    assert cli(["photos", cfg, "--out", str(out), "--quiet"]) == 2
    assert "at least 3 usable photos" in capsys.readouterr().err
    assert len((out / "detections.csv").read_text().splitlines()) == 1 + 2 * 136
    assert not (out / "summary.json").exists()


@needs_real
def test_a_photo_without_the_board_is_skipped_and_reported(tmp_path):
    for p in sorted((REAL / "charuco_monitor").glob("*.jpg"))[:5]:
        shutil.copy(p, tmp_path / p.name)
    cv2.imwrite(str(tmp_path / "00000099.jpg"), np.full((720, 1280), 90, np.uint8))
    cfg = _config(tmp_path, "  - glob: '*.jpg'")
    out = tmp_path / "run"
    assert cli(["photos", cfg, "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_photos_used"] == 5 and summary["skipped"][0]["photo"] == "00000099.jpg"
    assert "skipped:" in (out / "report.md").read_text()
    # --overwrite: an earlier run's cameras, rig members and figures do not survive beside the new run's
    stale = [out / "camera_old.yaml", out / "rig_old.yaml", out / "figures" / "photo_099.png"]
    for path in stale:
        path.write_text("from an earlier run")
    assert cli(["photos", cfg, "--out", str(out), "--quiet", "--overwrite"]) == 0
    assert not any(path.exists() for path in stale)
    assert (out / "figures" / "photo_000.png").is_file()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("id,X,Y,Z\n1,0,0,0\n", "expected the header"),
        ("id,X_m,Y_m,Z_m\n1,0,0,0\n2,1,0,0\n1,0,1,0\n3,1,1,0\n", "expected each id once"),
        ("id,X_m,Y_m,Z_m,sigma_m\n1,0,0,0,-1\n", "sigma_m >= 0"),
        ("id,X_m,Y_m,Z_m,role\n1,0,0,0,tie\n", "role control or check"),
        ("id,X_m,Y_m,Z_m\n1,0,zero,0\n", "line 2"),
    ],
)
def test_a_bad_points_csv_is_refused_with_its_line(text, message):
    with pytest.raises(ConfigError, match=message):
        parse_points_csv(text, "field.csv")


@pytest.mark.parametrize(
    ("yaml_text", "message"),
    [
        ("photos: [{path: a.jpg, camera: nope}]\ncameras: {a: {calibrate: true}}\n", "expected a camera of"),
        ("photos: [{path: a.jpg, glob: '*.jpg'}]\ncamera: {calibrate: true}\n", "exactly one of `path` or `glob`"),
        ("photos: [{path: a.jpg}]\ncamera: {}\n", "calibrate: true"),
        ("photos: [{path: a.jpg}]\ncamera: {calibrate: true, free: [c, zoom]}\n", "free"),
    ],
)
def test_a_bad_photos_config_says_what_was_expected(tmp_path, yaml_text, message):
    path = tmp_path / "c.yaml"
    path.write_text(yaml_text + "test_field: {board: {type: chessboard, squares: [10, 7], square_m: 1}}\n")
    with pytest.raises(ConfigError, match=message):
        load_photos_config(path)


@needs_real
def test_the_twin_recovers_its_own_network(stereo_run):
    """configs/photos/real_stereo.yaml renders its twin: every photo rendered and measured, and each interior parameter,
    the baseline and the rotation the twin's adjustment finds within 4 of its sigmas of the real estimate it was
    rendered from (about 20 values: 4 sigma leaves a 0.1 % chance of a false failure)."""
    twin = json.loads((stereo_run / "twin" / "summary.json").read_text())
    assert twin["n_photos_used"] == 26
    assert len(list((stereo_run / "twin").glob("*.png"))) == 26
    rows = list(csv.DictReader((stereo_run / "twin.csv").open()))
    z = [float(r["twin_minus_real_sigma"]) for r in rows if r["twin_minus_real_sigma"]]
    assert len(z) >= 16 and max(abs(v) for v in z) < 4, z
    assert 'id="twin"' in (stereo_run / "report.html").read_text()


def test_a_rendered_circle_grid_from_a_distorted_camera_recovers_it(tmp_path):
    """Another board, camera and layout end to end: an asymmetric circle grid (4 x 11) rendered with the twin's
    renderer from 10 convergent, tilted and rolled stations of a distorted 800 x 600 camera (the project's default
    sensor, blur 0.6 px), then `photos` with every parameter to calibrate: every photo used and c, the principal
    point and k1 within 3.5 of their sigmas of the camera that rendered them."""
    from pipeline.camera.model import CameraModel
    from pipeline.config import SensorConfig
    from pipeline.config_photos import BoardConfig
    from pipeline.imaging.render.twin import render_board_photo
    from pipeline.imaging.sensor import apply_sensor, full_scale
    from pipeline.imaging.variant import set_variant
    from pipeline.testfield.board_image import board_image

    mi, choice = set_variant("auto")
    if choice.variant == "scalar_rgb":
        pytest.skip("rendering needs Mitsuba's llvm variant")
    k = np.array([[780.0, 0, 404.0], [0, 780.0, 297.0], [0, 0, 1]])
    dist = np.array([-0.21, 0.09, 0.0006, -0.0004, 0.0])
    camera = CameraModel.from_opencv(k, dist, 800, 600, 0.005)
    board = BoardConfig(type="circles", squares=(4, 11), square_m=0.02, asymmetric=True)
    face = board_image(board)
    centre = np.array([0.07, 0.1, 0.0])
    rng = np.random.default_rng(81)
    sensor = SensorConfig(blur_sigma_px=0.6)
    for i in range(10):
        tilt = np.radians([rng.uniform(-35, 35), rng.uniform(-35, 35), 0.0])
        rot = cv2.Rodrigues(tilt)[0] @ cv2.Rodrigues(np.array([0.0, 0.0, np.radians(rng.uniform(-30, 30))]))[0]
        t = np.array([rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), rng.uniform(0.42, 0.55)]) - rot @ centre
        linear = render_board_photo(mi, face, camera, cv2.Rodrigues(rot)[0].ravel(), t, 8, i)
        image = apply_sensor(linear, sensor, rng)
        u8 = np.clip(np.rint((0.1 + 0.8 * image / full_scale(sensor)) * 255), 0, 255).astype(np.uint8)
        cv2.imwrite(str(tmp_path / f"view{i:02d}.png"), u8)
    (tmp_path / "photos.yaml").write_text(
        "name: circles\nphotos:\n  - glob: 'view*.png'\ncamera: {calibrate: true}\n"
        "test_field:\n  board: {type: circles, squares: [4, 11], square_m: 0.02, asymmetric: true}\n"
    )
    out = tmp_path / "run"
    assert cli(["photos", str(tmp_path / "photos.yaml"), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_photos_used"] == 10
    cam = summary["cameras"]["camera"]
    for key, true in (("c_px", 780.0), ("cx_px", 404.0), ("cy_px", 297.0), ("k1", -0.21)):
        assert abs(cam[key] - true) < 3.5 * cam[f"sigma_{key}"], (key, cam[key], true, cam[f"sigma_{key}"])


def test_photos_of_the_same_name_in_two_folders_keep_apart():
    """A rig's cam0/0001.png and cam1/0001.png: named with their folders in the tables, the report and the twin."""
    from pathlib import Path

    paths = [Path("/d/cam0/0001.png"), Path("/d/cam1/0001.png"), Path("/d/cam0/0002.png")]
    assert photos.display_names(paths) == ["cam0/0001.png", "cam1/0001.png", "cam0/0002.png"]
    assert photos.display_names([Path("/x/a.jpg"), Path("/y/b.jpg")]) == ["a.jpg", "b.jpg"]
