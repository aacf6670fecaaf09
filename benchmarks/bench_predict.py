"""Time and peak memory of the predict stage on all 20 cases of configs/paper_table1.yaml.

    python benchmarks/bench_predict.py [--repeats 5] [--trials 10000] [--workers N]

Prints the best and median wall time of `predict.predict` (every model, every case), the time of the whole
command (`python -m pipeline predict`, run folder included) and the peak memory: the Python heap peak
(tracemalloc, which numpy reports its buffers to) and the process's maximum resident set size.
Target (docs/dataflow.md): <= 2 s for the 20 cases at 10,000 trials on the 2-core reference machine.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from pipeline.accuracy import prediction as predict  # noqa: E402
from pipeline.config import load_config, parse_config  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--trials", type=int, default=10_000)
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args()

    path = REPO / "configs" / "paper_table1.yaml"
    data = load_config(path).resolved()
    data["simulation"]["trials"] = args.trials
    config = parse_config(data)
    n_points = sum(int(r.n_per_plane.sum()) for r in predict.predict(config, workers=args.workers))  # warm-up

    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        predict.predict(config, workers=args.workers)
        times.append(time.perf_counter() - t0)

    tracemalloc.start()
    predict.predict(config, workers=args.workers)
    _, heap_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        cmd = [sys.executable, "-m", "pipeline", "predict", str(path), "--out", f"{tmp}/run", "--quiet"]
        subprocess.run(cmd, cwd=REPO, check=True, capture_output=True)
        cli_s = time.perf_counter() - t0

    draws = n_points * args.trials * 3
    print(f"predict, 20 cases, {n_points} visible points, {args.trials} trials ({draws / 1e6:.0f} M normal draws)")
    print(f"  predict.predict  best {min(times):.3f} s  median {statistics.median(times):.3f} s  (target <= 2 s)")
    print(f"  whole command    {cli_s:.3f} s  (interpreter start, imports, run folder)")
    print(f"  peak memory      heap {heap_peak / 2**20:.1f} MiB (tracemalloc), max RSS {rss_mib:.0f} MiB")


if __name__ == "__main__":
    main()
