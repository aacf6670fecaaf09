"""The run's progress: stage counts, the photographs detected against those to come, and the bars' text."""

from __future__ import annotations

import json

import pytest

from pipeline import runfolder
from pipeline.config import parse_config
from pipeline.stages.case import case_dir, run_progress

CONFIG = {
    "name": "progress",
    "cameras": {"small": {"principal_distance_mm": 64, "format_mm": [36, 24], "pixel_pitch_um": 30}},
    "cases": [
        {"name": f"c{k}", "camera": "small", "stations": [{"position_m": [11.4, 8, 1]}, {"position_m": [12, 8, 1]}]}
        for k in range(3)
    ],
}


def _stamp(path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("{}\n")


def test_progress_counts_stamps_and_photographs(tmp_path):
    config = parse_config({**CONFIG, "compare": {"image_repetitions": 3}})
    first = case_dir(tmp_path, config, 0)
    for stage in ("predict", "render", "detect"):
        _stamp(first / runfolder.STAGES_DIR / f"{stage}.json")
    for name in ("station1", "station2"):
        for table in ("detections", "detections_rep1"):
            _stamp(first / name / runfolder.STAGES_DIR / f"{table}.json")
    _stamp(case_dir(tmp_path, config, 1) / runfolder.STAGES_DIR / "predict.json")
    p = run_progress(tmp_path, config)
    assert p.cases_per_stage == {"predict": 2, "render": 1, "detect": 1, "compare": 0}
    assert (p.photos_done, p.photos_total, p.repetitions) == (4, 18, (3, 3, 3))
    assert p.repetitions_text == "3 repetitions per case"


def test_auto_repetitions_are_counted_once_decided(tmp_path):
    config = parse_config({**CONFIG, "compare": {"image_repetitions": "auto"}})
    p = run_progress(tmp_path, config)
    assert p.photos_total is None and p.repetitions == (None, None, None) and p.repetitions_text.startswith("?")
    for ci, reps in ((0, 5), (2, 9)):
        path = case_dir(tmp_path, config, ci) / runfolder.STAGES_DIR / runfolder.REPETITIONS_JSON
        path.parent.mkdir(parents=True)
        path.write_text(json.dumps({"image_repetitions": reps}))
    p = run_progress(tmp_path, config)
    assert p.photos_total is None and p.repetitions == (5, None, 9)
    assert p.repetitions_text == "5-9 repetitions per case, 1 undecided"


@pytest.mark.parametrize("enabled", [True, False])
def test_the_bars_show_the_repetitions_and_the_time_left(enabled, capsys):
    progress = runfolder.RunProgress({"predict": 1, "render": 0}, 3, 12, (6, 6))
    with runfolder.stage_bars(("predict", "render"), 2, enabled=enabled) as update:
        update(progress)
    err = capsys.readouterr().err
    if enabled:
        assert "photographs (6 repetitions per case)" in err and "3/12" in err and "ETA" in err
    else:
        assert err == ""
