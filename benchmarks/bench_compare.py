"""Is a comparator-mode deviation the luck of one draw? The comparator mode of chosen cases of a finished run,
redone with many seeds.

    python benchmarks/bench_compare.py RUN_DIR CONFIG [--cases 16,8] [--seeds 200]

For each case: the run's own verdict (seed from the config), then `--seeds` further comparator draws on the same
detections (seeds 1..S, each with the config's repetitions): mean and SD of measured / covariance per axis,
the fraction of draws outside their 95 % interval (0.05 expected when the statistics are right), and where the
run's own ratio falls in that distribution (its two-sided empirical p). Prints a table; writes nothing.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from pipeline.compare import modes  # noqa: E402
from pipeline.config import load_config  # noqa: E402
from pipeline.stages import case as run  # noqa: E402
from pipeline.stages.observations import observations, read_table  # noqa: E402
from pipeline.testfield.grid import build_test_object  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir")
    ap.add_argument("config")
    ap.add_argument("--cases", default=None, help="comma-separated case names (default: all)")
    ap.add_argument("--seeds", type=int, default=200)
    args = ap.parse_args()
    config = load_config(args.config)
    obj = build_test_object(config.test_object)
    names = [c.name for c in config.cases]
    chosen = names if args.cases is None else args.cases.split(",")
    cc = config.compare
    sigma_c = cc.comparator_sigma_um * 1e-3
    print(f"comparator mode, sigma {cc.comparator_sigma_um} um, {cc.comparator_repetitions} repetitions per draw, "
          f"{args.seeds} draws per case")  # fmt: skip
    print("| case | points | run's ratio X / Y / Z | draws: mean | SD | outside 95 % | run's empirical p |")
    print("|---|---|---|---|---|---|---|")
    for name in chosen:
        ci = names.index(name)
        t0 = time.perf_counter()
        folder = run.case_dir(Path(args.run_dir), config, ci)
        tables = [read_table(folder / f"station{k}" / "detections.csv") for k in (1, 2)]
        base = observations(tables)
        image = modes.evaluate(config, ci, obj, [base], "image", None)
        sigma = float(np.hypot(sigma_c, image.sigma_image_um * 1e-3))

        def draw(seed_seq, base=base, ci=ci, sigma=sigma):
            obs = modes.comparator_observations(base, sigma_c, cc.comparator_repetitions, seed_seq)
            return modes.evaluate(config, ci, obj, obs, "comparator", sigma).verdict

        own = draw(np.random.SeedSequence(cc.seed, spawn_key=(ci,)))  # the run's own draw
        verdicts = [draw(np.random.SeedSequence(10_000 + s, spawn_key=(ci,))) for s in range(args.seeds)]
        ratios = np.array([v.ratio for v in verdicts])
        outside = np.mean([~v.inside for v in verdicts], axis=0)
        emp_p = np.minimum(1, 2 * np.minimum((ratios <= own.ratio).mean(0), (ratios >= own.ratio).mean(0)))
        f = lambda a, nd=3: " / ".join(f"{x:.{nd}f}" for x in a)  # noqa: E731
        print(
            f"| {name} | {len(base[0])} | {f(own.ratio)} | {f(ratios.mean(0))} | {f(ratios.std(0))} | "
            f"{f(outside, 2)} | {f(emp_p, 3)} |  ({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )


if __name__ == "__main__":
    main()
