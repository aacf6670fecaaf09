"""The detection tables as the adjustments take them: detections.csv read into arrays, and the targets measured on
both photos of a pair with their film coordinates and the detector's covariances."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

_TABLE_KEYS = ("target_id", "x_mm", "z_mm", "sigma_x_um", "sigma_z_um", "rho_xz")


def _table_from_rows(rows: list[dict[str, object]]) -> dict[str, np.ndarray]:
    """The columns observations() needs, as arrays; a table from before the film sigmas has NaN for them."""
    out = {}
    for k in _TABLE_KEYS:
        values = [r.get(k, float("nan")) for r in rows]
        out[k] = np.array(values, dtype=int if k == "target_id" else float).reshape(len(rows))
    return out


def read_table(path: Path) -> dict[str, np.ndarray]:
    """detections.csv (or detections_repK.csv) as arrays: the columns observations() needs."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = [{k: (int(v) if k == "target_id" else float(v)) for k, v in r.items() if k in _TABLE_KEYS}
                for r in csv.DictReader(fh)]  # fmt: skip
    return _table_from_rows(rows)


def observations(tables: list[dict[str, np.ndarray]]):
    """(ids (N,), film (N, 2, 2), film covariance (N, 2, 2, 2)) for the targets detected on both photos of a pair
    of detection tables: (x, z) in mm on photo 1 and photo 2, and the detector's own 2 x 2 covariance of each
    (mm^2; NaN for tables without it)."""
    a, b = tables
    ids = np.intersect1d(a["target_id"], b["target_id"])
    ia = {t: i for i, t in enumerate(a["target_id"])}
    ib = {t: i for i, t in enumerate(b["target_id"])}
    ka = np.array([ia[t] for t in ids], dtype=int)
    kb = np.array([ib[t] for t in ids], dtype=int)
    film = np.stack(
        [np.column_stack([a["x_mm"][ka], a["z_mm"][ka]]), np.column_stack([b["x_mm"][kb], b["z_mm"][kb]])], axis=1
    )
    cov = np.stack([film_covariance(a, ka), film_covariance(b, kb)], axis=1)
    return ids, film.reshape(len(ids), 2, 2), cov.reshape(len(ids), 2, 2, 2)


def film_covariance(table: dict[str, np.ndarray], rows: np.ndarray) -> np.ndarray:
    """(n, 2, 2) film covariance in mm^2 of the table's rows, from sigma_x_um, sigma_z_um and rho_xz."""
    sx, sz = table["sigma_x_um"][rows] * 1e-3, table["sigma_z_um"][rows] * 1e-3
    cxz = table["rho_xz"][rows] * sx * sz
    return np.stack([np.stack([sx * sx, cxz], -1), np.stack([cxz, sz * sz], -1)], -2)
