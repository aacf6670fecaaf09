"""Strips and rings end to end (configs/strip.yaml by default): render, detect and adjust every case (or read a
finished run folder back), then print what issue 15's done-when lines ask of them, per case:

- the chi-square test of eq. 12A at the a-priori sigma0 over the comparator repetitions: its acceptance rate with
  the Clopper-Pearson 95 % interval, per approach x weighting and for the bundle;
- approach D's sigma0_hat^2 against A's, per weighting (image mode, and the share of repetitions with D <= A);
- Table 11's check-point RMSE / eq. 17 S per axis, image mode (interval from the check points' joint covariance)
  and pooled over the repetitions (interval from their scatter);
- the bundle against D at the check points: RMS and largest difference in the bundle's sigma.

    python benchmarks/bench_strip.py [CONFIG] [--out RUN] [--workers 2]

RUN is a new or resumable run folder (default outputs/bench-strip). With --repetitions N the run's detections are
adjusted again with N comparator repetitions (and, optionally, fewer approaches and weighting cases), nothing
written: at 50 repetitions an acceptance rate has an SE of 3.1 %, at 1,000 of 0.7 %.

    python benchmarks/bench_strip.py configs/strip.yaml --out RUN --repetitions 1000 --case strip5 \
        --approaches D --weightings 7
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from pipeline import runfolder
from pipeline.config import load_config
from pipeline.errors import PipelineError
from pipeline.stages import adjust, run
from pipeline.testfield.grid import build_test_object


def _f(row: dict[str, str], key: str) -> float:
    return float(row[key]) if row.get(key, "") != "" else float("nan")


def _ratio(row: dict[str, str], key: str) -> str:
    v, lo, hi = _f(row, key), _f(row, f"{key}_lo"), _f(row, f"{key}_hi")
    flag = "" if lo < v < hi else " *"
    return f"{v:.3f} ({lo:.2f}-{hi:.2f}){flag}"


def print_case(name: str, rows: list[dict[str, str]]) -> None:
    print(f"\ncase {name}")
    print(f"  {'approach':<8} {'weighting':<9} {'s0^2/s0^2':>9} {'dof':>5} {'accepted':>8} {'comparator accepted':>43} "
          f"{'D<=A':>5} {'D<=A reps':>9}  {'vs bundle rms / max':>19}")  # fmt: skip
    for r in rows:
        if r.get("error"):
            print(f"  {r['approach']:<8} {r['weighting']:<9} failed: {r['error'][:90]}")
            continue
        ratio = _f(r, "sigma0_sq_um2") / _f(r, "sigma0_sq_prior_um2")
        comp = (f"{_f(r, 'comparator_accept_rate'):.0%} of {int(_f(r, 'comparator_repetitions'))} "
                f"({_f(r, 'comparator_accept_lo'):.0%}-{_f(r, 'comparator_accept_hi'):.0%}); derived df "
                f"{_f(r, 'comparator_accept_derived_rate'):.0%}")  # fmt: skip
        d_le_a = r.get("d_le_a", "") or "-"
        reps = f"{_f(r, 'comparator_d_le_a_rate'):.0%}" if r.get("comparator_d_le_a_rate") else "-"
        vs = (f"{_f(r, 'vs_bundle_rms_z'):.2f} / {_f(r, 'vs_bundle_max_z'):.2f}, "
              f"{_f(r, 'comparator_vs_bundle_rms_z'):.2f}") if r.get("vs_bundle_rms_z") else "-"  # fmt: skip
        print(f"  {r['approach']:<8} {r['weighting']:<9} {ratio:>9.3f} {r['dof']:>5} {r['chi2_accepted']:>8} "
              f"{comp:>43} {d_le_a:>5} {reps:>9}  {vs:>19}")  # fmt: skip
    print("  Table 11, RMSE / S per axis U (X), V (Z), W (Y): image mode | comparator, pooled")
    for r in rows:
        if r.get("error"):
            continue
        image = "  ".join(_ratio(r, f"check_ratio_{a}") for a in "UVW")
        comp = "  ".join(_ratio(r, f"comparator_check_ratio_{a}") for a in "UVW")
        print(f"  {r['approach']:<8} {r['weighting']:<9} {image} | {comp}")


def more_repetitions(config, out: Path, name: str, repetitions: int, approaches, weightings) -> None:
    """The case's detections in `out` adjusted again with `repetitions` comparator draws; prints the chi-square
    test's acceptance per adjustment with its Clopper-Pearson interval, and the mean variance ratio."""
    ci = next(i for i, c in enumerate(config.cases) if c.name == name)
    case = config.cases[ci]
    changes = {"repetitions": repetitions}
    changes.update({"approaches": tuple(approaches)} if approaches else {})
    changes.update({"weightings": tuple(weightings)} if weightings else {})
    settings = case.adjustment.model_copy(update=changes)
    t0 = time.perf_counter()
    obj = build_test_object(config.test_object)
    _, ev = adjust.evaluate_case(config, ci, out / runfolder.CASES_DIR / name, obj, settings, 2026)
    print(f"case {name}: {repetitions} comparator repetitions in {time.perf_counter() - t0:.0f} s")
    for r in ev.rows:
        if r.get("error"):
            continue
        print(f"  {r['approach']:<8} {r['weighting']:<9} accepted {r['comparator_accept_rate']:.1%} "
              f"({r['comparator_accept_lo']:.1%}-{r['comparator_accept_hi']:.1%}), with the derived df "
              f"{r['comparator_accept_derived_rate']:.1%} ({r['comparator_accept_derived_lo']:.1%}-"
              f"{r['comparator_accept_derived_hi']:.1%}), mean sigma0_hat^2 / sigma0^2 "
              f"{r['comparator_variance_ratio']:.4f}")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", nargs="?", default="configs/strip.yaml")
    parser.add_argument("--out", default="outputs/bench-strip")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repetitions", type=int, default=None, help="adjust the run's detections again, N draws")
    parser.add_argument("--case", action="append", default=None, help="with --repetitions: this case (repeatable)")
    parser.add_argument("--approaches", nargs="*", default=None, help="with --repetitions: e.g. D")
    parser.add_argument("--weightings", nargs="*", type=int, default=None, help="with --repetitions: e.g. 7")
    args = parser.parse_args()
    config = load_config(args.config)
    if args.repetitions is not None:
        for name in args.case or [c.name for c in config.cases if c.adjustment is not None]:
            more_repetitions(config, Path(args.out), name, args.repetitions, args.approaches, args.weightings)
        return
    t0 = time.perf_counter()
    try:
        out = run.main(config, Path(args.out), workers=args.workers, show_progress=False)
    except PipelineError as exc:  # e.g. --out holds a run of another config
        raise SystemExit(f"error: {exc}") from None
    print(f"{args.config}: run folder {out} ({time.perf_counter() - t0:.0f} s, a finished run is read back)")
    print("s0^2/s0^2 = the global test's sigma0_hat^2 over the a-priori sigma0^2 (image mode); * = outside its 95 %")
    for case in config.cases:
        if case.adjustment is None:
            continue
        rows = runfolder.read_csv(out / runfolder.CASES_DIR / case.name / runfolder.ADJUSTMENT_CSV)
        if not rows:
            print(f"\ncase {case.name}: no adjustment.csv (the case failed: see comparison.csv)")
            continue
        print_case(case.name, rows)


if __name__ == "__main__":
    main()
