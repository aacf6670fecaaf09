"""A config's cases oriented from their photos instead of their known stations, end to end: every case is given
`orientation: {method: photos, control: {pattern: P}, control_sigma_mm: S}`, the run goes through render,
detect, orient and compare, and the check points' measured RMS in plan (object X, Z) and height (depth Y) is
printed against the rigorous prediction (which carries the orientation's own uncertainty) and against Hallert's,
in image mode and in comparator mode, each ratio with its 95 % interval.

    python benchmarks/bench_orientation.py CONFIG RUN [--pattern spread8] [--control-sigma-mm 0.01] [--workers 2]

RUN is a new or resumable run folder (an existing run of the same, overridden config resumes). The config's own
`orientation:` blocks are replaced; nothing else changes.
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

from pipeline.config import parse_config
from pipeline.config_file import read_config_yaml
from pipeline.stages import run


def oriented_config(config_path: str, pattern: str, control_sigma_mm: float):
    """The config at config_path with every case oriented from its photos."""
    data = read_config_yaml(Path(config_path))
    for k, case in enumerate(data["cases"]):
        case["orientation"] = {"method": "photos", "control": {"pattern": pattern},
                               "control_sigma_mm": control_sigma_mm, "control_noise_seed": 1000 + k}  # fmt: skip
    return parse_config(data, source=f"{config_path} (oriented from the photos)")


def _cell(row: dict[str, str], prefix: str) -> str:
    if not row.get(prefix):
        return "—"
    return f"{float(row[prefix]):.3f} ({float(row[prefix + '_lo']):.2f}–{float(row[prefix + '_hi']):.2f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("config")
    ap.add_argument("run")
    ap.add_argument("--pattern", default="spread8", choices=("corners4", "spread8"))
    ap.add_argument("--control-sigma-mm", type=float, default=0.01)
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    config = oriented_config(args.config, args.pattern, args.control_sigma_mm)
    t0 = time.perf_counter()
    out = run.main(config, Path(args.run), workers=args.workers)
    print(f"\n{args.config} oriented from its photos ({args.pattern}, control sigma {args.control_sigma_mm} mm): "
          f"{time.perf_counter() - t0:.0f} s\n")  # fmt: skip
    with open(out / "comparison.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    print("| case | mode | control / check | measured plan / height (mm) | / rigorous plan | / rigorous height | "
          "/ Hallert plan | / Hallert height | verdict |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if r.get("status") != "ok":
            print(f"| {r['case']} | failed: {r.get('error', '')} |")
            continue
        for mode, pre in (("image", "check"), ("comparator", "comparator_check")):
            measured = f"{float(r[pre + '_measured_plan_mm']):.4g} / {float(r[pre + '_measured_height_mm']):.4g}"
            print(f"| {r['case']} | {mode} | {r['orientation_n_control']} / {r['orientation_n_check']} | {measured} | "
                  f"{_cell(r, pre + '_ratio_rigorous_plan')} | {_cell(r, pre + '_ratio_rigorous_height')} | "
                  f"{_cell(r, pre + '_ratio_hallert_plan')} | {_cell(r, pre + '_ratio_hallert_height')} | "
                  f"{r[pre + '_verdict']} |")  # fmt: skip


if __name__ == "__main__":
    main()
