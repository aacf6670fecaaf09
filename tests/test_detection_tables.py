"""Detection tables read back as the floats that were written: a resumed run (which reads detections.csv) and a
fresh one (which had them in memory) triangulate the same numbers, and film coordinates whose noise is a few nm are
not rounded to 1 nm."""

from __future__ import annotations

import numpy as np

from pipeline import runfolder
from pipeline.detect.table import DETECTION_COLUMNS
from pipeline.stages.observations import read_table


def test_detection_tables_round_trip_exactly(tmp_path):
    rng = np.random.default_rng(0)
    rows = []
    for t in range(50):
        row = dict.fromkeys(DETECTION_COLUMNS, 0.0)
        row.update(target_id=t, x_mm=np.float64(rng.uniform(-18, 18)), z_mm=float(rng.uniform(-12, 12)),
                   sigma_x_um=float(rng.uniform(1e-3, 3e-3)), sigma_z_um=np.float64(rng.uniform(1e-3, 3e-3)),
                   rho_xz=float(rng.uniform(-0.1, 0.1)))  # fmt: skip
        rows.append(row)
    path = tmp_path / "detections.csv"
    runfolder.write_table(path, rows, DETECTION_COLUMNS, exact=True)
    table = read_table(path)
    for key in ("x_mm", "z_mm", "sigma_x_um", "sigma_z_um", "rho_xz"):
        np.testing.assert_array_equal(table[key], [float(r[key]) for r in rows])
    np.testing.assert_array_equal(table["target_id"], np.arange(50))
    # the report format keeps 6 decimals: 0.5 nm of rounding on a film coordinate, what the exact format avoids
    runfolder.write_table(path, rows, DETECTION_COLUMNS)
    rounded = read_table(path)
    assert 0 < np.max(np.abs(rounded["x_mm"] - table["x_mm"])) <= 5e-7
