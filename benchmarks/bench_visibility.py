"""Visibility = measurability on a run folder: per case, the targets predicted measurable on both photos
(testfield/visibility.py, what `predict` counts) against those detected on both (detections.csv), per plane, and
the ids that differ. Works on a run that has not finished (cases without both detection tables are skipped).

    python benchmarks/bench_visibility.py CONFIG RUN_FOLDER
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

from pipeline.camera.exposure import case_exposures
from pipeline.config import load_config
from pipeline.detect.settings import DEFAULT_SETTINGS
from pipeline.testfield.grid import build_test_object
from pipeline.testfield.plates import plate_layout
from pipeline.testfield.visibility import REASONS, stereo_measurability


def main(config_path: str, run_dir: str) -> None:
    config, run = load_config(config_path), Path(run_dir)
    obj, layout = build_test_object(config.test_object), plate_layout(config.test_object)
    head = f"{'case':>9}  {'predicted per plane':>19}  {'detected per plane':>18}"
    print(head + "  differing ids (reason if predicted hidden)")
    for case in config.cases:
        tables = [run / "cases" / case.name / f"station{k}" / "detections.csv" for k in (1, 2)]
        if not all(t.is_file() for t in tables):
            continue
        found = [{int(r["target_id"]) for r in csv.DictReader(t.open(encoding="utf-8"))} for t in tables]
        both = np.zeros(len(obj.points_m), dtype=bool)
        both[sorted(found[0] & found[1])] = True
        m = stereo_measurability(obj, *case_exposures(config, case), layout, DEFAULT_SETTINGS.edge_margin_px,
                                 DEFAULT_SETTINGS.min_marker_side_px)  # fmt: skip
        detected = np.bincount(obj.plane[both], minlength=obj.n_planes)
        diff = [
            f"{t}" if m.measurable[t] else f"{t} ({REASONS[m.reason[t]]})" for t in np.flatnonzero(both ^ m.measurable)
        ]
        print(f"{case.name:>9}  {'/'.join(map(str, m.n_per_plane)):>19}  {'/'.join(map(str, detected)):>18}  "
              f"{'equal' if not diff else ', '.join(diff)}")  # fmt: skip


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
