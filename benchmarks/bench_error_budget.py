"""Where the detector's error against truth comes from, per photograph, in units of its own variance: prints
figures, asserts nothing.

    python benchmarks/bench_error_budget.py [CONFIG] [--case NAME] [--draws 30] [--paired 4] [--out DIR]

The case's photographs are rendered (ROI mode) and detected on `--draws` sensor-noise draws of the same
noise-free render, then on two rim retraces of that render under common sensor noise. Per target and axis, with
s the detector's own sigma (RMS over the draws):
- total: mean e^2 / s^2 over targets and draws (e = detected - true); what image mode's ratios inherit;
- within: the variance around each target's own mean over the draws, / s^2: the sensor noise, which is what the
  detector's sandwich covariance claims to describe (1 when it is honest);
- fixed: the squared per-target mean error that every draw shares, / s^2 (its sampling part within / draws
  removed);
- rim: the part of the fixed error that is the render's rim-pass sampling noise: the render's rims traced with two
  further seeds, each given the same Gaussian sensor noise (same draws, at the sensor's variance), so that the
  difference of the two detections is the rim noise alone as the detector's weighted fit sees it (half the mean
  squared difference over `--paired` draws, / s^2). A noise-free fit weighs the pixels otherwise (no sensor noise
  to estimate weights from) and shows ~0.6 of it. In a run every realisation retraces the rims, so this part is
  new in each of them, but the detector's σ cannot know it: the image carries it, not the sensor.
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
from pipeline.imaging.sensor import sensor_variance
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


def _rim_part(linear, exposure, windows, get_renderer, sensor_cfg, layout, n_targets, truth_uv, paired: int):
    """(N, 2) per target: half the mean squared difference, over `paired` common sensor-noise draws, of the
    detections on two rim retraces, / the detector's variance; and the target ids."""
    retraced = []
    for seed in RIM_SEEDS:
        image = linear.copy()
        get_renderer().retrace_rims(image, exposure, windows or None, seed)
        retraced.append(image.astype(np.float64))
    inside = np.zeros(linear.shape, dtype=bool)  # ROI mode: only the rendered windows carry signal and noise
    for x0, y0, w, h, _ in windows or [(0, 0, linear.shape[1], linear.shape[0], -1)]:
        inside[y0 : y0 + h, x0 : x0 + w] = True
    rng = np.random.default_rng(0x5EED03)
    diffs: dict[int, list[np.ndarray]] = {}
    for _ in range(paired):
        z = rng.standard_normal(linear.shape) * inside
        a, b = (_errors((im + np.sqrt(sensor_variance(im, sensor_cfg)) * z).astype(np.float32), layout, n_targets,
                        exposure.camera, truth_uv) for im in retraced)  # fmt: skip
        for i in set(a) & set(b):
            diffs.setdefault(i, []).append((a[i][0] - b[i][0]) ** 2 / 2 / a[i][1] ** 2)
    return {i: np.mean(v, axis=0) for i, v in diffs.items()}


def budget(config, run_dir: Path, case_index: int, draws: int, paired: int) -> list[dict]:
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
        rim = _rim_part(linear, exposure, windows, get_renderer, config.render.sensor, layout, n_targets, truth_uv,
                        paired)  # fmt: skip
        ids = sorted(set.intersection(set(rim), *(set(d) for d in per_draw)))
        e = np.array([[d[i][0] for i in ids] for d in per_draw])  # (K, N, 2)
        s2 = np.mean(np.array([[d[i][1] for i in ids] for d in per_draw]) ** 2, axis=0)  # (N, 2)
        mean = e.mean(axis=0)
        within_i = ((e - mean) ** 2).sum(axis=0) / (draws - 1) / s2
        fixed_i = mean**2 / s2 - within_i / draws
        rim_i = np.array([rim[i] for i in ids])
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
    ap.add_argument("--paired", type=int, default=4, help="common-noise draw pairs for the rim part (default 4)")
    ap.add_argument("--out", default=str(REPO / "outputs" / "bench-budget"))
    args = ap.parse_args()
    config = load_config(Path(args.config))
    names = [c.name for c in config.cases]
    if args.case is not None and args.case not in names:
        ap.error(f"--case: expected one of {names}, found {args.case!r}")
    ci = names.index(args.case) if args.case is not None else 0
    rim = "exact" if config.render.rim == "exact" else f"traced at {config.render.edge_spp} spp"
    print(f"{args.config}, case {names[ci]}, {args.draws} draws, disc rims {rim}")
    print("| photo | targets | sigma px u / v | total u / v | within u / v | fixed u / v | of it rim u / v |")
    print("|---|---|---|---|---|---|---|")
    for r in budget(config, Path(args.out), ci, args.draws, args.paired):
        cells = " | ".join(f"{m[0]:.3f} ± {se[0]:.3f} / {m[1]:.3f} ± {se[1]:.3f}"
                           for m, se in (r[k] for k in ("total", "within", "fixed", "rim")))  # fmt: skip
        print(f"| {r['exposure']} | {r['n']} | {r['sigma_px'][0]:.5f} / {r['sigma_px'][1]:.5f} | {cells} |",
              flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
