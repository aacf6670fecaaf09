"""Where the detector's error against truth comes from, per photograph, in units of its own variance: prints
figures, asserts nothing.

    python benchmarks/bench_error_budget.py [CONFIG] [--case NAME] [--draws 30] [--out outputs/bench-budget]

The case's photographs are rendered (ROI mode) and detected on `--draws` sensor-noise draws of the same
noise-free render, then on the noise-free render itself with two further rim-pass seeds. Per target and axis,
with s the detector's own sigma (RMS over the draws):
- total: mean e^2 / s^2 over targets and draws (e = detected - true); what image mode's ratios inherit;
- within: the variance around each target's own mean over the draws, / s^2: the sensor noise, which is what the
  detector's sandwich covariance claims to describe (1 when it is honest);
- fixed: the squared per-target mean error that every draw shares, / s^2 (its sampling part within / draws
  removed);
- rim: the part of the fixed error that is the render's rim-pass sampling noise, from the noise-free detections
  with two rim seeds (half the mean squared difference), / s^2. In a run every realisation retraces the rims,
  so this part is new in each of them, but the detector cannot see it: the image carries it, not the sensor.
Standard errors are over the targets. Default: configs/modern_camera.yaml, case pinhole."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from pipeline.camera.exposure import case_exposures
from pipeline.config import load_config
from pipeline.detect.detector import detect_image
from pipeline.detect.table import read_truth
from pipeline.imaging import sensor
from pipeline.imaging.exr import read_exr
from pipeline.imaging.render import cache
from pipeline.stages import render
from pipeline.stages.case import case_dir
from pipeline.testfield.grid import build_test_object
from pipeline.testfield.plates import plate_layout

REPO = Path(__file__).resolve().parent.parent
RIM_SEEDS = (0x5EED01, 0x5EED02)


def _errors(image, layout, n_targets, camera, truth_uv) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """target id -> (error (2,) px against truth, the detector's sigma (2,) px)."""
    res = detect_image(image, layout, n_targets, camera=camera)
    return {d.target_id: (np.array([d.u_px, d.v_px]) - truth_uv[d.target_id], np.sqrt(np.diag(d.cov_px2)))
            for d in res.detections if d.target_id in truth_uv}  # fmt: skip


def budget(config, run_dir: Path, case_index: int, draws: int) -> list[dict]:
    """One row of figures per exposure of the case."""
    render.main(config, run_dir, roi=True, cases=[config.cases[case_index].name], show_progress=False)
    layout = plate_layout(config.test_object)
    n_targets = len(build_test_object(config.test_object).points_m)
    get_renderer = cache.LazyRenderer(config)
    rows = []
    for ei, exposure in enumerate(case_exposures(config, config.cases[case_index])):
        folder = case_dir(run_dir, config, case_index) / cache.exposure_name(ei)
        truth = read_truth(folder / "truth.csv")
        truth_uv = {int(t): np.array([u, v]) for t, u, v in zip(truth["target_id"], truth["u_px"], truth["v_px"])}
        linear = read_exr(folder / cache.linear_file(folder))
        windows = cache.read_windows(folder)
        per_draw = [_errors(sensor.sensor_image(linear, config.render.sensor, np.random.default_rng(k), windows),
                            layout, n_targets, exposure.camera, truth_uv) for k in range(draws)]  # fmt: skip
        clean = []
        for seed in RIM_SEEDS:
            retraced = linear.copy()
            get_renderer().retrace_rims(retraced, exposure, windows or None, seed)
            clean.append(_errors(retraced, layout, n_targets, exposure.camera, truth_uv))
        ids = sorted(set.intersection(*(set(d) for d in per_draw + clean)))
        e = np.array([[d[i][0] for i in ids] for d in per_draw])  # (K, N, 2)
        s2 = np.mean(np.array([[d[i][1] for i in ids] for d in per_draw]) ** 2, axis=0)  # (N, 2)
        mean = e.mean(axis=0)
        within_i = ((e - mean) ** 2).sum(axis=0) / (draws - 1) / s2
        fixed_i = mean**2 / s2 - within_i / draws
        rim_i = np.array([(clean[0][i][0] - clean[1][i][0]) ** 2 / 2 for i in ids]) / s2
        total_i = (e**2).mean(axis=0) / s2
        n = len(ids)
        rows.append({"exposure": cache.exposure_name(ei), "n": n, "sigma_px": np.sqrt(s2.mean(axis=0)),
                     **{k: (v.mean(axis=0), v.std(axis=0, ddof=1) / np.sqrt(n))
                        for k, v in (("total", total_i), ("within", within_i), ("fixed", fixed_i),
                                     ("rim", rim_i))}})  # fmt: skip
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default=str(REPO / "configs" / "modern_camera.yaml"))
    ap.add_argument("--case", default=None, help="case name (default: the first)")
    ap.add_argument("--draws", type=int, default=30, help="sensor-noise draws per photograph (default 30)")
    ap.add_argument("--out", default=str(REPO / "outputs" / "bench-budget"))
    args = ap.parse_args()
    config = load_config(Path(args.config))
    names = [c.name for c in config.cases]
    if args.case is not None and args.case not in names:
        ap.error(f"--case: expected one of {names}, found {args.case!r}")
    ci = names.index(args.case) if args.case is not None else 0
    print(f"{args.config}, case {names[ci]}, {args.draws} draws, rim pass {config.render.edge_spp} spp")
    print("| photo | targets | sigma px u / v | total u / v | within u / v | fixed u / v | of it rim u / v |")
    print("|---|---|---|---|---|---|---|")
    for r in budget(config, Path(args.out), ci, args.draws):
        cells = " | ".join(f"{m[0]:.3f} ± {se[0]:.3f} / {m[1]:.3f} ± {se[1]:.3f}"
                           for m, se in (r[k] for k in ("total", "within", "fixed", "rim")))  # fmt: skip
        print(f"| {r['exposure']} | {r['n']} | {r['sigma_px'][0]:.5f} / {r['sigma_px'][1]:.5f} | {cells} |",
              flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
