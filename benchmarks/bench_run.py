"""End-to-end time of `python -m pipeline run`, cold (a new run folder), per stage and in total.

    python benchmarks/bench_run.py                 # configs/quick.yaml (target <= 60 s on the 2-core machine)
    python benchmarks/bench_run.py --paper         # configs/paper_table1.yaml, full frame (hours on 2 cores)
    python benchmarks/bench_run.py --paper --roi   # the same with render.roi = true
    python benchmarks/bench_run.py --paper --single [--roi] --workers 2   # paper_table1_single.yaml
    python benchmarks/bench_run.py --folder RUN    # only summarise the stage stamps of an existing run

Prints the wall time of the whole command and the time each stage took summed over the cases (from the stamps
under cases/<case>/stages/), so that render and detect can be told apart.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parent.parent
STAGES = ("predict", "render", "detect", "orient", "compare")  # orient: cases with `orientation: photos` only


def summarise(run_dir: Path) -> tuple[dict[str, float], float]:
    """(seconds per stage summed over cases, of the detect stage's the seconds tracing realisations)."""
    totals = dict.fromkeys(STAGES, 0.0)
    tracing = 0.0
    for stamp in run_dir.glob("cases/*/stages/*.json"):
        if stamp.stem in totals:
            record = json.loads(stamp.read_text())
            totals[stamp.stem] += record["seconds"]
            tracing += record.get("realisation_tracing_seconds", 0.0)
    return totals, tracing


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--paper", action="store_true", help="the 20 published cases instead of configs/quick.yaml")
    ap.add_argument("--roi", action="store_true", help="render only windows around the targets")
    ap.add_argument("--single", action="store_true", help="with --paper: configs/paper_table1_single.yaml")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--folder", type=Path, default=None, help="summarise an existing run folder, run nothing")
    args = ap.parse_args()

    if args.folder is not None:
        run_dir, wall = args.folder, None
    else:
        name = ("paper_table1_single.yaml" if args.single else "paper_table1.yaml") if args.paper else "quick.yaml"
        config = REPO / "configs" / name
        tmp = Path(tempfile.mkdtemp(prefix="bench-run-"))
        if args.roi:
            data = yaml.safe_load(config.read_text())
            data.setdefault("render", {})["roi"] = True
            if "base" in data:  # the copy lives elsewhere: point it at the same base file
                data["base"] = str((config.parent / data["base"]).resolve())
            config = tmp / f"{config.stem}-roi.yaml"
            config.write_text(yaml.safe_dump(data, sort_keys=False))
        run_dir = tmp / "run"
        cmd = [sys.executable, "-m", "pipeline", "run", str(config), "--out", str(run_dir), "--quiet",
               "--workers", str(args.workers)]  # fmt: skip
        t0 = time.perf_counter()
        subprocess.run(cmd, cwd=REPO, check=True)
        wall = time.perf_counter() - t0
    totals, tracing = summarise(run_dir)
    n_cases = len(list(run_dir.glob("cases/*/stages/compare.json")))
    label = args.folder or config.stem + (" ROI" if args.roi else " full frame")
    print(f"run {label}: {n_cases} cases finished")
    if wall is not None:
        target = "" if args.paper else " (target <= 60 s)"
        print(f"  whole command {wall:.1f} s{target}")
    oriented = any(run_dir.glob("cases/*/stages/orient.json"))
    for stage in STAGES:
        if stage != "orient" or oriented:
            print(f"  {stage:8s} {totals[stage]:8.1f} s summed over cases")
    print(f"  (of detect: {tracing:.1f} s tracing the rim pixels of the image-mode realisations)")


if __name__ == "__main__":
    main()
