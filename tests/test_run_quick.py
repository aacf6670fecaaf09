"""The closed loop on configs/quick.yaml, `python -m pipeline run` end to end: resumed after a kill, the
detector's precision per exposure, both noise modes, and the HTML report in a real browser."""

import math
import os
import re
import shutil
import signal
import subprocess
import time
from html.parser import HTMLParser

import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.detect.bound import crlb_of
from pipeline.report.markdown import sigma_um_px

from .conftest import REPO
from .run_helpers import read_rows, run_command

QUICK = REPO / "configs" / "quick.yaml"


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """The quick config, killed once after its first case rendered, then resumed to the end."""
    out = tmp_path_factory.mktemp("quick") / "run"
    proc = subprocess.Popen(run_command(QUICK, out), cwd=REPO, start_new_session=True,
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
    done = subprocess.run(run_command(QUICK, out), cwd=REPO, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr
    return out, renders


@pytest.mark.slow
def test_resume_after_a_killed_run_keeps_the_finished_renders(quick_run):
    out, renders = quick_run
    for path, mtime in renders.items():
        assert path.stat().st_mtime_ns == mtime, f"{path} was rendered again"
    assert not list(out.rglob("*.tmp*")), "a killed write left a temporary file"


@pytest.mark.slow
def test_quick_run_end_to_end(quick_run):
    out, _ = quick_run
    rows = {r["case"]: r for r in read_rows(out / "comparison.csv")}
    assert set(rows) == {"7", "17"} and all(r["status"] == "ok" for r in rows.values())
    for name, r in rows.items():
        truth = read_rows(out / "cases" / name / "station1" / "truth.csv")
        visible = {int(t["target_id"]) for t in truth if t["visible"] == "1"}
        det_rows = read_rows(out / "cases" / name / "station1" / "detections.csv")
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
    summary = read_rows(out / "detect_summary.csv")
    assert len(summary) == 4 and all(s["error"] == "" for s in summary)
    bound_of = crlb_of(load_config(QUICK))  # (2, 2) bound of a disc of a given image ellipse in these images
    num = den = 0.0
    for s in summary:
        assert s["n_found"] == s["n_visible"] and s["n_misidentified"] == "0" and s["n_false"] == "0"
        n, ratio, crlb = int(s["n_found"]), float(s["rms_over_crlb"]), float(s["crlb_px"])
        # the image's bound is the RMS of its targets' bounds, which shrink as the disc grows: it lies between
        # the bounds of its largest and its smallest detected disc (2 %: a disc's bound moves with its sub-pixel
        # phase and shape by up to 1.5 %)
        radii = [float(d["radius_px"]) for d in read_rows(out / "cases" / s["case"] / s["exposure"] / "detections.csv")]
        per_axis = [math.sqrt(np.trace(bound_of(np.zeros(2), r * np.eye(2))) / 2) for r in (max(radii), min(radii))]
        assert per_axis[0] * 0.98 <= crlb <= per_axis[1] * 1.02, (s["case"], s["exposure"])
        # one image's RMS over 2n coordinates has a relative standard error of 1 / sqrt(4n) (11 % for the
        # 19 targets of case 17 station 1): each image within 3 of them of the 1.5 done-when line ...
        assert ratio <= 1.5 * (1 + 3 / math.sqrt(4 * n))
        num, den = num + n * (ratio * crlb) ** 2, den + n * crlb**2
    # ... and all 209 targets together (SE 3.5 %) within 1.5 x the bound (measured 1.27)
    assert math.sqrt(num / den) <= 1.5
    assert "RMS / CRLB" in (out / "detect_report.md").read_text()
    points = read_rows(out / "cases" / "7" / "points.csv")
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


class _Elements(HTMLParser):
    """The elements of a (browser-serialised) page by id: tag, text inside, and the (tag, class, text) of every
    element with a class inside it."""

    VOID = {"img", "br", "meta", "link", "input", "hr", "source", "wbr"}

    def __init__(self):
        super().__init__()
        self.by_id: dict[str, dict] = {}
        self._open: list[tuple[str, dict | None, dict | None]] = []  # (tag, id record, class record)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        rec = cls = None
        if "id" in a:
            assert a["id"] not in self.by_id, f"id {a['id']!r} twice"
            rec = self.by_id[a["id"]] = {"tag": tag, "text": "", "classed": [], "imgs": []}
        for _, r, _ in self._open + [(tag, rec, None)]:
            if r is not None and tag == "img":
                r["imgs"].append(a.get("src", ""))
        if "class" in a:
            cls = {"tag": tag, "class": a["class"], "text": ""}
            for _, r, _ in self._open + [(tag, rec, None)]:
                if r is not None:
                    r["classed"].append(cls)
        if tag not in self.VOID:
            self._open.append((tag, rec, cls))

    def handle_endtag(self, tag):
        if tag in self.VOID:
            return
        while self._open:
            if self._open.pop()[0] == tag:
                break

    def handle_data(self, data):
        for _, rec, cls in self._open:
            for r in (rec, cls):
                if r is not None:
                    r["text"] += data


REPORT_IDS = ("headline", "table-1", "counts-per-plane", "verdicts", "verdicts-comparator", "verdicts-image")
FIGURE_IDS = ("fig-plan-view", "fig-detections", "fig-ratio-comparator", "fig-ratio-image", "fig-qq",
              "fig-error-ellipses", "fig-error-vectors", "fig-image-residuals")  # fmt: skip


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
    parser = _Elements()
    parser.feed(dom.stdout)
    el = parser.by_id
    missing = [i for i in REPORT_IDS + FIGURE_IDS if i not in el]
    assert not missing, f"report elements missing from the page: {missing}"
    for i in REPORT_IDS:
        assert el[i]["tag"] == "section" and el[i]["text"].strip(), i
    for i in FIGURE_IDS:  # each figure an inlined PNG with its caption
        assert el[i]["tag"] == "figure" and len(el[i]["imgs"]) == 1, i
        assert el[i]["imgs"][0].startswith("data:image/png;base64,iVBOR"), i
        assert el[i]["text"].strip(), f"{i} has no caption"
    # the headline comes first and states, per mode, the consistent cases of comparison.csv and the verdict
    assert dom.stdout.index('id="headline"') < dom.stdout.index('id="table-1"')
    rows = read_rows(out / "comparison.csv")
    head = el["headline"]
    bad = []
    for prefix, mode in (("comparator_", "comparator"), ("", "image")):
        n_ok = sum(r[f"{prefix}verdict"] == "consistent" for r in rows)
        assert re.search(rf"{mode} mode \([^\n]*\)\s+{n_ok} of {len(rows)}\s", head["text"]), (mode, head["text"])
        bad += [f"{mode} mode case {r['case']}" for r in rows if r[f"{prefix}verdict"] != "consistent"]
    overall = [c for c in head["classed"] if c["tag"] == "strong"]
    assert len(overall) == 1
    if bad:
        assert overall[0]["class"] == "verdict-bad" and overall[0]["text"].startswith("inconsistent")
        assert all(b in overall[0]["text"] for b in bad)
    else:
        assert overall[0]["class"] == "verdict-ok"
        assert overall[0]["text"] == "consistent in every case of both modes"
    # the worst ratio of each mode (smallest p-value over cases and axes) with its interval, as in the CSV
    for prefix in ("comparator_", ""):
        p, r, a = min((float(r[f"{prefix}p_{a}"]), r["case"], a) for r in rows for a in "XYZ")
        row = next(x for x in rows if x["case"] == r)
        lo, hi = float(row[f"{prefix}ratio_lo_{a}"]), float(row[f"{prefix}ratio_hi_{a}"])
        assert f"{float(row[f'{prefix}ratio_covariance_{a}']):.3f} (case {r}, {a})" in head["text"]
        assert f"{lo:.3f}–{hi:.3f}" in head["text"]
    # every verdict cell coloured by what it says, one per case and mode
    cells = [c for c in el["verdicts"]["classed"] if c["tag"] == "td"]
    assert len(cells) == 2 * len(rows)
    for c in cells:
        assert c["class"] == ("verdict-ok" if c["text"] == "consistent" else "verdict-bad"), c
    # per-plane counts: covered / predicted measurable / detected, the last two as comparison.csv has them
    counts = el["counts-per-plane"]["text"]
    for r in rows:
        for k in (1, 2, 3):
            assert f"{r[f'n_plane{k}']} / {r[f'n_measurable_plane{k}']} / {r[f'n_detected_plane{k}']}" in counts
    # image mode's σ in µm with px beside it, and its lengths in µm when they are below 0.1 mm (in mm they would
    # keep one or two significant digits)
    config = load_config(QUICK)
    image_table = el["verdicts-image"]["text"]
    for r in rows:
        pitch_um = config.camera(next(c.camera for c in config.cases if c.name == r["case"])).pixel_pitch_um
        assert sigma_um_px(float(r["sigma_image_um"]), pitch_um) in image_table, r["case"]
    largest_mm = max(float(r[f"{q}_{a}_mm"]) for r in rows for q in ("measured", "predicted_covariance") for a in "XYZ")
    assert f"measured X / Y / Z ({'µm' if largest_mm < 0.1 else 'mm'})" in image_table
    # numbers never wrap inside a cell
    assert "td{white-space:nowrap}" in dom.stdout.replace(" ", "")
    shot = tmp_path / "shot.png"
    subprocess.run([browser, *flags, "--window-size=1400,2400", f"--screenshot={shot}", page],
                   capture_output=True, timeout=120, check=True)  # fmt: skip
    import cv2

    img = cv2.imread(str(shot), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.shape == (2400, 1400)
    # a rendered page: mostly white background with dark text, tables and figures on it
    assert 0.5 < (img > 200).mean() < 0.995 and (img < 100).mean() > 0.002


@pytest.mark.slow
def test_photos_round_trip_recovers_the_rendered_network(quick_run, tmp_path):
    """The synthetic-only round trip, which this test knows is synthetic: case 7's two renders with their truth
    files left behind, the test object surveyed at sigma 2 mm (seeded noise) as a points_csv, the camera as an
    OpenCV file (start values) with c and the principal point freed. `photos` recovers the rendered orientation
    and calibration within their intervals: every value within 3.5 sigma, and the 15 values' sum of z^2 below
    chi2_15's 99.9 % point (37.7)."""
    import json

    from scipy import stats

    from pipeline.__main__ import main as cli
    from pipeline.camera.exposure import case_exposures
    from pipeline.camera.frames import rotation_deg_from
    from pipeline.camera.opencv_file import camera_yaml_text
    from pipeline.testfield.grid import build_test_object

    out, _ = quick_run
    config = load_config(QUICK)
    case = next(c for c in config.cases if c.name == "7")
    exposures = case_exposures(config, case)
    images = tmp_path / "images"
    images.mkdir()
    for k in (1, 2):
        shutil.copy(out / "cases" / "7" / f"station{k}" / "image.exr", images / f"station{k}.exr")
    obj = build_test_object(config.test_object)
    rng = np.random.default_rng(16)
    surveyed = obj.points_m + rng.normal(0.0, 0.002, obj.points_m.shape)
    lines = ["id,X_m,Y_m,Z_m,sigma_m"] + [f"{i},{float(x)!r},{float(y)!r},{float(z)!r},0.002" for i, (x, y, z) in
                                          zip(obj.target_id, surveyed)]  # fmt: skip
    (tmp_path / "field.csv").write_text("\n".join(lines) + "\n")
    cam = exposures[0].camera
    k_matrix, dist = cam.to_opencv()
    (tmp_path / "camera.yaml").write_text(camera_yaml_text(k_matrix, dist, cam.width_px, cam.height_px))
    (tmp_path / "photos.yaml").write_text(
        "name: quick-7\nphotos:\n  - glob: images/*.exr\ncamera: {calibrate: true, free: [c, pp], file: camera.yaml}\n"
        "test_field: {points_csv: field.csv, plates: {target_diameter_m: "
        f"{config.test_object.target_diameter_m}}}}}\ntwin: {{spp: 4}}\n"
    )
    run_dir = tmp_path / "run"
    assert cli(["photos", str(tmp_path / "photos.yaml"), "--out", str(run_dir), "--quiet"]) == 0
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["n_photos_used"] == 2
    z = []
    got = summary["cameras"]["camera"]
    for key, true in (("c_px", cam.c_px), ("cx_px", cam.cx_px), ("cy_px", cam.cy_px)):
        z.append((got[key] - true) / got[f"sigma_{key}"])
    rows = {r["photo"]: r for r in read_rows(run_dir / "orientations.csv")}
    for k, e in enumerate(exposures, start=1):
        r = rows[f"station{k}.exr"]
        truth = list(e.position_m) + list(rotation_deg_from(e.cam_from_object))
        for key, true in zip(("X0_m", "Y0_m", "Z0_m", "omega_deg", "phi_deg", "kappa_deg"), truth):
            z.append((float(r[key]) - true) / float(r[f"sigma_{key}"]))
    z = np.array(z)
    assert np.all(np.abs(z) < 3.5), z
    assert np.sum(z**2) < stats.chi2.ppf(0.999, len(z)), z
    # the twin of a rendered network is rendered again from the estimate: its plates are found in both photos
    twin = json.loads((run_dir / "twin" / "summary.json").read_text())
    assert twin["n_photos_used"] == 2 and twin["n_image_points"] >= 0.9 * summary["n_image_points"]
