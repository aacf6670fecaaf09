"""Command line: `python -m pipeline <stage> CONFIG [options]`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import runfolder
from .config import load_config
from .errors import CasesFailed, PipelineError


def _version() -> str:
    """The installed package's version (pyproject.toml), or "unknown" when run from a tree never installed."""
    from importlib import metadata

    try:
        return metadata.version("pipeline")
    except metadata.PackageNotFoundError:
        return "unknown"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m pipeline", description=__doc__)
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="stage", required=True, metavar="STAGE")
    p = sub.add_parser("predict", help="predict σX, σY, σZ of every case with every accuracy model")
    p.add_argument("config", help="YAML config, e.g. configs/paper_table1.yaml")
    p.add_argument("--out", default=None, help="run folder (default: a new folder under outputs/)")
    p.add_argument("--overwrite", action="store_true", help="replace a run already in --out")
    p.add_argument("--workers", type=int, default=None, help="threads for the simulation (default: up to 2)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    r = sub.add_parser("render", help="render every exposure (EXR, PNG, truth.csv) of the test object")
    r.add_argument("config", help="YAML config, e.g. configs/paper_table1.yaml")
    r.add_argument("--out", default=None, help="run folder (default: a new folder under outputs/); reused as a cache")
    r.add_argument("--overwrite", action="store_true", help="re-render exposures even when up to date")
    roi = r.add_mutually_exclusive_group()
    roi.add_argument("--roi", dest="roi", action="store_true", default=None, help="render only windows around targets")
    roi.add_argument("--full", dest="roi", action="store_false", help="render full frames (overrides render.roi)")
    r.add_argument("--case", action="append", default=None, help="render only this case (repeatable)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    d = sub.add_parser("detect", help="find, identify and locate the targets in a run folder's rendered images")
    d.add_argument("config", help="YAML config the images were rendered from, e.g. configs/paper_table1.yaml")
    d.add_argument("--out", required=True, help="run folder holding the renders (cases/<case>/<exposure>/image.exr)")
    d.add_argument("--case", action="append", default=None, help="only this case (repeatable)")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    o = sub.add_parser("orient", help="orient the cases with `orientation: photos` from a run folder's detections")
    o.add_argument("config", help="YAML config the run folder was made from, e.g. configs/hallert.yaml")
    o.add_argument("--out", required=True, help="run folder holding the detections (after `run` or `detect`)")
    o.add_argument("--case", action="append", default=None, help="only this case (repeatable)")
    o.add_argument("--overwrite", action="store_true", help="orient again even when the files are current")
    o.add_argument("--quiet", action="store_true", help="no progress lines")
    a = sub.add_parser(
        "adjust", help="adjust the strips and rings (`adjustment:` cases) from a run folder's detections"
    )
    a.add_argument("config", help="YAML config the run folder was made from, e.g. configs/strip.yaml")
    a.add_argument("--out", required=True, help="run folder holding the detections (after `run` or `detect`)")
    a.add_argument("--case", action="append", default=None, help="only this case (repeatable)")
    a.add_argument("--overwrite", action="store_true", help="adjust again even when the files are current")
    a.add_argument("--quiet", action="store_true", help="no progress bars")

    ph = sub.add_parser("photos", help="calibrate and orient photographs of a test field, with check points")
    ph.add_argument("config", help="YAML photos config, e.g. configs/photos/real_charuco.yaml")
    ph.add_argument("--out", default=None, help="run folder (default: a new folder under outputs/)")
    ph.add_argument("--overwrite", action="store_true", help="replace a run already in --out")
    ph.add_argument("--quiet", action="store_true", help="no progress bar")
    tg = sub.add_parser("targets", help="print the test object's target plates at true size (PDF)")
    tg.add_argument("config", help="YAML config whose test_object gives the plates, e.g. configs/quick.yaml")
    tg.add_argument("--out", required=True, help="the PDF to write, e.g. sheet.pdf")
    tg.add_argument("--paper", default="A4", help="A4 (default), A3 or letter")
    tg.add_argument("--ids", default=None, help="target ids to print, e.g. 0-11,15 (default: all)")

    rn = sub.add_parser("run", help="predict, render, detect, triangulate, compare and report every case")
    rn.add_argument("config", help="YAML config, e.g. configs/quick.yaml")
    rn.add_argument("--out", default=None, help="run folder (default: a new folder under outputs/); an existing "
                   "run of the same config is resumed")  # fmt: skip
    rn.add_argument("--workers", type=int, default=1, help="cases run at once in local processes (default 1)")
    rn.add_argument("--scheduler", default=None, help="Dask scheduler address (tcp://host:port): run the cases there")
    rn.add_argument("--overwrite", action="store_true", help="discard the run in --out and start again")
    rn.add_argument("--quiet", action="store_true", help="no progress bars")
    return parser


def _run_dir(out: str | None, stage: str, config_path: str) -> Path:
    return Path(out) if out is not None else runfolder.default_run_dir(f"{stage}-{Path(config_path).stem}")


# Exit codes: 0 everything finished; 1 the command finished but some cases (run, orient) or exposures (detect) failed,
# each named on stderr and in the run folder; 2 nothing was done (a bad config, argument or folder); 130
# interrupted (Ctrl-C), resumable.
EXIT_SOME_FAILED = 1
EXIT_REFUSED = 2
EXIT_INTERRUPTED = 130  # the shell's 128 + SIGINT


def report_failures(what: str, failed: list[str]) -> int:
    """Print each failed case or exposure ("failed <what> <line>") on stderr; the exit status that follows."""
    for line in failed:
        print(f"failed {what} {line}", file=sys.stderr)
    return EXIT_SOME_FAILED if failed else 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    # each stage is imported when asked for: `predict` should not pay for Mitsuba, OpenCV and matplotlib
    try:
        if args.stage == "photos":  # its own config: photos, cameras and a test field, not the project's cases
            from .stages import photos

            run_dir = photos.main(args.config, _run_dir(args.out, "photos", args.config), args.overwrite,
                                  show_progress=not args.quiet)  # fmt: skip
            print(f"wrote {run_dir}/camera.yaml, orientations.csv, points.csv, check_points.csv, summary.json, "
                  "report.md and report.html")  # fmt: skip
            return 0
        config = load_config(args.config)
        if args.stage == "targets":
            from .stages import targets
            from .testfield.sheet import parse_ids

            ids = None if args.ids is None else parse_ids(args.ids)
            path = targets.main(config, Path(args.out), ids=ids, paper=args.paper)
            print(f"wrote {path}: print it at 100 % (actual size) and check the 100 mm scale bar")
            return 0
        quiet = {"show_progress": not args.quiet}
        if args.stage == "predict":
            from .stages import predict

            if args.workers is not None and args.workers < 1:
                raise PipelineError(f"--workers: expected a positive integer, found {args.workers}")
            run_dir = predict.main(config, _run_dir(args.out, "predict", args.config), args.overwrite,
                                   workers=args.workers, **quiet)  # fmt: skip
            print(f"wrote {run_dir}/comparison.csv, {run_dir}/visibility.csv, {run_dir}/report.md and report.html")
        elif args.stage == "render":
            from .stages import render

            run_dir = render.main(config, _run_dir(args.out, "render", args.config), args.overwrite, roi=args.roi,
                                  cases=args.case, **quiet)  # fmt: skip
            print(f"wrote {run_dir}/cases/<case>/<exposure>/image.exr, image.png, truth.csv")
        elif args.stage == "detect":
            from .stages import detect

            run_dir = detect.main(config, Path(args.out), cases=args.case, **quiet)
            print(f"wrote detections.csv per exposure, {run_dir}/detect_summary.csv and {run_dir}/detect_report.md")
            return report_failures("exposure", detect.failed_exposures(run_dir))
        elif args.stage == "orient":
            from .stages import orient

            run_dir = orient.main(config, Path(args.out), args.overwrite, cases=args.case, **quiet)
            print(f"wrote {run_dir}/cases/<case>/check_points.csv and orientation.json")
        elif args.stage == "adjust":
            from .stages import adjust

            run_dir = adjust.main(config, Path(args.out), args.overwrite, cases=args.case, **quiet)
            print(f"wrote {run_dir}/cases/<case>/adjustment.csv, adjustment_repetitions.csv, adjustment_points.csv "
                  "and adjustment.json")  # fmt: skip
        elif args.stage == "run":
            from .stages import run

            if args.workers < 1:
                raise PipelineError(f"--workers: expected a positive integer, found {args.workers}")
            run_dir = run.main(config, _run_dir(args.out, "run", args.config), args.overwrite, workers=args.workers,
                               scheduler=args.scheduler, **quiet)  # fmt: skip
            print(f"wrote {run_dir}/comparison.csv, {run_dir}/report.md and {run_dir}/report.html")
            return report_failures("case", run.failed_cases(run_dir))
    except CasesFailed as exc:  # the stage went through every case; these failed
        return report_failures("case", exc.failures)
    except PipelineError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    except KeyboardInterrupt:  # Ctrl-C: finished renders, tables and stamps are on disk, written atomically
        print("interrupted: what finished is kept in the run folder; the same command with the same --out resumes",
              file=sys.stderr)  # fmt: skip
        return EXIT_INTERRUPTED
    except OSError as exc:  # a read-only folder, a full disk: every write is atomic, so earlier files are intact
        where = exc.filename if exc.filename is not None else "the run folder"
        print(f"error: {where}: expected to write the run there, found {exc.strerror or exc}; fix: choose a "
              "writable --out with free space (the files written before are intact)", file=sys.stderr)  # fmt: skip
        return EXIT_REFUSED
    return 0


if __name__ == "__main__":
    sys.exit(main())
