"""The rim pass's own sampling noise against the sensor's: prints figures, asserts nothing.

    python benchmarks/bench_rim_noise.py [CONFIG] [--spp 1024 4096] [--seeds 4] [--max-pixels 40000]

The disc-rim pixels of the first case's first photo are traced with `--seeds` independent rim seeds; the
variance across seeds per pixel is the render's sampling noise, set beside the config's sensor variance at the
same mean radiance (sensor.sensor_variance). The disc centre's information sits in the partly covered rim
pixels, so the ratio weighted by mu (1 - mu) (largest for half-covered pixels) is what a centre's variance gains
from the render: ~half of it in sigma. Default config: configs/quick.yaml."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from pipeline.camera.exposure import case_exposures
from pipeline.config import load_config
from pipeline.imaging.render.renderer import Renderer
from pipeline.imaging.render.truth import disc_rim_pixels
from pipeline.imaging.sensor import sensor_variance

REPO = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default=str(REPO / "configs" / "quick.yaml"))
    ap.add_argument("--spp", type=int, nargs="+", default=[1024, 4096])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--max-pixels", type=int, default=40_000)
    args = ap.parse_args()
    config = load_config(Path(args.config))
    renderer = Renderer(config)
    exposure = case_exposures(config, config.cases[0])[0]
    scene, _ = renderer.aim(exposure)
    # every rim pixel as the traced rim pass sees it (render.rim: traced), whatever the config's rim mode
    rims = disc_rim_pixels(renderer.obj, exposure, renderer.layout)[: args.max_pixels]
    print(f"{args.config}: case {config.cases[0].name} station 1, {len(rims)} rim pixels, {args.seeds} seeds")
    print("| rim spp | median var_render / var_sensor | weighted by mu (1 - mu) | render sd (median) "
          "| sensor sd (median) |")  # fmt: skip
    print("|---|---|---|---|---|")
    for spp in args.spp:
        traced = np.array([renderer.trace_pixels(scene, rims, 1000 + s, spp) for s in range(args.seeds)], dtype=float)
        var_render = traced.var(axis=0, ddof=1)
        mu = traced.mean(axis=0)
        var_sensor = sensor_variance(mu, config.render.sensor)
        weight = mu * (1 - mu)
        print(f"| {spp} | {np.median(var_render / var_sensor):.4f} | "
              f"{np.sum(var_render * weight) / np.sum(var_sensor * weight):.4f} | "
              f"{np.median(np.sqrt(var_render)):.6f} | {np.median(np.sqrt(var_sensor)):.6f} |")  # fmt: skip


if __name__ == "__main__":
    main()
