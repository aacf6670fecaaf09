"""Printable target plates (testfield/sheet.py, stages/targets.py): the PDF, true size and detectability through
the project's own detector, and the errors for input that cannot be printed.

The round trip rasterises a page through the same matplotlib figure the PDF is made of (no PDF rasteriser is
assumed), at 300 dpi, and runs detect_image on it with the config's plate design (plate metres, no camera)."""

import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from pipeline.config import load_config
from pipeline.detect.detector import detect_image
from pipeline.errors import ConfigError
from pipeline.stages import targets
from pipeline.testfield import sheet as sheet_mod
from pipeline.testfield.grid import build_test_object
from pipeline.testfield.plates import plate_layout
from pipeline.testfield.sheet import (
    FOOTER_MM,
    HEADER_MM,
    LABEL_MM,
    MM_PER_INCH,
    PAPER_SIZES_MM,
    format_ids,
    page_png,
    page_px,
    parse_ids,
    sheet_layout,
)

REPO = Path(__file__).resolve().parent.parent
DPI = 300.0
PT_PER_INCH = 72.0
TRUE_SIZE_TOL_MM = 0.2


def _config(tmp_path: Path, diameter_m: float, name: str = "sheet"):
    """configs/quick.yaml with a small test object: 2 planes x 5 x 2 = 20 targets of `diameter_m` discs."""
    data = yaml.safe_load((REPO / "configs" / "quick.yaml").read_text(encoding="utf-8"))
    data["test_object"] = {
        "planes_y_m": [0, 2],
        "x_m": {"start": 0, "stop": 4, "step": 1},
        "z_m": {"start": 0, "stop": 1, "step": 1},
        "target_diameter_m": diameter_m,
    }
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return load_config(path)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """(config, layout, n_targets) with 20 mm discs: 60 x 30 mm plates, 18 to an A4 page."""
    cfg = _config(tmp_path_factory.mktemp("cfg"), 0.02)
    return cfg, plate_layout(cfg.test_object), len(build_test_object(cfg.test_object).target_id)


def test_pdf_has_a_page_per_18_plates_at_the_paper_size(small, tmp_path):
    cfg, layout, n = small
    assert n == 20
    out = targets.main(cfg, tmp_path / "plates.pdf")
    assert out == tmp_path / "plates.pdf" and out.is_file()
    data = out.read_bytes()
    assert data.startswith(b"%PDF")
    sheet = sheet_layout(layout, list(range(n)))
    assert sheet.per_page == 18 and sheet.n_pages == 2
    assert len(re.findall(rb"/Type\s*/Page\b", data)) == math.ceil(n / sheet.per_page)
    # true size starts with the page: every MediaBox is A4 in points
    boxes = [[float(v) for v in m.split()] for m in re.findall(rb"/MediaBox\s*\[([^\]]*)\]", data)]
    w_pt, h_pt = (s / MM_PER_INCH * PT_PER_INCH for s in PAPER_SIZES_MM["A4"])
    assert boxes and all(np.allclose(b, [0, 0, w_pt, h_pt], atol=1e-3) for b in boxes)
    # the marker is vector geometry, not an image a viewer could resample or smooth
    assert b"/Subtype /Image" not in data
    # the temp file was replaced into place, nothing left beside it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plates.pdf"]
    # a chosen subset: one page
    few = targets.main(cfg, tmp_path / "few.pdf", ids=[3, 4, 19], paper="letter")
    assert len(re.findall(rb"/Type\s*/Page\b", few.read_bytes())) == 1


def test_page_round_trip_true_size_and_every_id_detected(small):
    """Rasterise page 1, keep the plates as cut out along their black edge with the id strip below (the white paper
    around them made black, as the render stage's background), detect, and compare with the layout."""
    _, layout, n = small
    sheet = sheet_layout(layout, list(range(n)))
    plates = sheet.on_page(0)
    image = cv2.imdecode(np.frombuffer(page_png(layout, sheet, 0, dpi=DPI), np.uint8), cv2.IMREAD_GRAYSCALE)
    image = image.astype(np.float32) / 255.0
    height_px = image.shape[0]
    assert abs(image.shape[1] - PAPER_SIZES_MM["A4"][0] / MM_PER_INCH * DPI) < 1.0
    keep = np.zeros(image.shape, dtype=bool)
    for p in plates:
        lo = np.asarray(p.centre_mm) + layout.plate_min_m * 1000 - [0.0, LABEL_MM]
        hi = np.asarray(p.centre_mm) + layout.plate_max_m * 1000
        (u0, v1), (u1, v0) = np.rint(page_px(np.array([lo, hi]), DPI, height_px) + 0.5).astype(int)
        keep[v0:v1, u0:u1] = True
    found = detect_image(np.where(keep, image, 0.0).astype(np.float32), layout, n)

    ids = [p.target_id for p in plates]
    assert [d.target_id for d in found.detections] == ids, [r.reason for r in found.rejections]
    assert not found.rejections
    expected_px = page_px(np.array([p.centre_mm for p in plates]), DPI, height_px)
    got_px = np.array([[d.u_px, d.v_px] for d in found.detections])
    # each centre where the sheet put it (0.25 px = 0.02 mm at 300 dpi)
    assert np.abs(got_px - expected_px).max() < 0.25
    # true size: page distances from the first plate, in mm from pixels / dpi, against the intended ones
    got_mm = np.linalg.norm(got_px[1:] - got_px[0], axis=1) / DPI * MM_PER_INCH
    want_mm = np.linalg.norm(np.array([p.centre_mm for p in plates[1:]]) - plates[0].centre_mm, axis=1)
    assert want_mm.max() > 200.0  # the diagonal of the page's grid: a scale error would show
    assert np.abs(got_mm - want_mm).max() < TRUE_SIZE_TOL_MM


@pytest.mark.parametrize("paper", list(PAPER_SIZES_MM))
def test_plates_lie_inside_the_printable_area_without_overlap(small, paper):
    _, layout, n = small
    sheet = sheet_layout(layout, list(range(n)), paper=paper, margin_mm=12.0)
    w, h = sheet.page_mm
    lo = np.array([p.centre_mm for p in sheet.plates]) + layout.plate_min_m * 1000 - [0.0, LABEL_MM]
    hi = np.array([p.centre_mm for p in sheet.plates]) + layout.plate_max_m * 1000
    assert (lo[:, 0] >= 12.0 - 1e-9).all() and (hi[:, 0] <= w - 12.0 + 1e-9).all()
    assert (lo[:, 1] >= 12.0 + FOOTER_MM - 1e-9).all() and (hi[:, 1] <= h - 12.0 - HEADER_MM + 1e-9).all()
    pages = np.array([p.page for p in sheet.plates])
    for i in range(len(lo)):
        for j in range(i + 1, len(lo)):
            apart = (lo[i] >= hi[j] + sheet.gap_mm - 1e-9) | (lo[j] >= hi[i] + sheet.gap_mm - 1e-9)
            assert pages[i] != pages[j] or apart.any()


def test_a_plate_larger_than_the_paper_is_refused(tmp_path):
    cfg = _config(tmp_path, 0.3)  # quick.yaml's discs: 900 x 450 mm plates
    layout = plate_layout(cfg.test_object)
    with pytest.raises(ConfigError, match=r"expected a plate that fits.*found a 900 x 450 mm plate.*fix: .*at most"):
        sheet_layout(layout, [0], paper="A3")
    with pytest.raises(ConfigError, match="fits the printable area of A4"):
        targets.main(cfg, tmp_path / "big.pdf")
    assert not any(tmp_path.glob("*.pdf*")) and not any(tmp_path.glob(".big.pdf*"))
    # the suggested largest disc does fit
    d_max_m = float(re.search(r"at most ([0-9.]+) m", str(_error(lambda: sheet_layout(layout, [0])))).group(1))
    sheet_layout(plate_layout(_config(tmp_path, d_max_m * 0.999, "fits").test_object), [0])


def _error(call) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        call()
    return info.value


def test_stage_refuses_bad_paths_ids_and_paper(small, tmp_path):
    cfg, layout, n = small
    for bad in ("plates.png", "plates", "plates.pdf.tmp"):
        with pytest.raises(ConfigError, match=r"--out: expected a \.pdf file"):
            targets.main(cfg, tmp_path / bad)
    with pytest.raises(ConfigError, match=r"0\.\.19, found \[20\]"):
        targets.main(cfg, tmp_path / "x.pdf", ids=[0, 20])
    with pytest.raises(ConfigError, match="more than once"):
        targets.main(cfg, tmp_path / "x.pdf", ids=[1, 1])
    with pytest.raises(ConfigError, match="paper: expected one of A4, A3, letter, found 'A5'"):
        targets.main(cfg, tmp_path / "x.pdf", paper="A5")
    assert not any(tmp_path.iterdir())
    assert sheet_layout(layout, [0], paper="a3").page_mm == (297.0, 420.0)


def test_parse_ids():
    assert parse_ids("0-11,15,20-22") == [*range(12), 15, 20, 21, 22]
    assert parse_ids(" 7 ") == [7]
    assert parse_ids("3 - 5, 1") == [3, 4, 5, 1]
    assert format_ids(parse_ids("0-11,15,20-22")) == "0-11,15,20-22"
    for text, message in [
        ("", "list at least one id"),
        (" , ", "list at least one id"),
        ("a", "found 'a'"),
        ("-1", "found '-1'"),
        ("1-", "found '1-'"),
        ("1,,2", "found ''"),
        ("2.5", "found '2.5'"),
        ("5-3", "write it as 3-5"),
        ("0-3,2", "found 2 more than once"),
        ("0-99999999", f"at most {sheet_mod.MAX_IDS} ids"),
    ]:
        with pytest.raises(ConfigError, match=re.escape(message)):
            parse_ids(text)


def test_an_uncut_page_on_white_paper_is_detected(small):
    """The printed page as it comes from the printer, plates on white paper (a light background the detector's
    tone map once clipped to black): every plate found with its id, each centre where the sheet put it."""
    _, layout, n = small
    sheet = sheet_layout(layout, list(range(n)))
    plates = sheet.on_page(0)
    image = cv2.imdecode(np.frombuffer(page_png(layout, sheet, 0, dpi=DPI), np.uint8), cv2.IMREAD_GRAYSCALE)
    image = image.astype(np.float32) / 255.0
    assert np.median(image) > 0.9  # mostly white paper
    found = detect_image(image, layout, n)
    assert [d.target_id for d in found.detections] == [p.target_id for p in plates]
    expected_px = page_px(np.array([p.centre_mm for p in plates]), DPI, image.shape[0])
    got_px = np.array([[d.u_px, d.v_px] for d in found.detections])
    assert np.abs(got_px - expected_px).max() < 0.25
