"""Detect stage: detections.csv and rejections.csv for every rendered exposure of a run folder, and the
detector's precision against truth (detect_summary.csv, detect_report.md). Thin: I/O and calls."""

from __future__ import annotations

import json
import time
from pathlib import Path

from .. import runfolder
from ..camera.exposure import case_exposures
from ..config import Config
from ..detect.bound import crlb_of, noise_model
from ..detect.detector import detect_image
from ..detect.images import load_image
from ..detect.precision import evaluate, report_markdown
from ..detect.settings import DEFAULT_SETTINGS, DetectSettings
from ..detect.table import DETECTION_COLUMNS, REJECTION_COLUMNS, detection_rows, find_image, read_truth, rejection_rows
from ..errors import DetectError, PipelineError
from ..testfield.grid import build_test_object
from ..testfield.plates import plate_layout


def main(config: Config, run_dir: Path, overwrite: bool = False, *, cases: list[str] | None = None,
         show_progress: bool = True, settings: DetectSettings = DEFAULT_SETTINGS) -> Path:  # fmt: skip
    """Detect targets in every rendered exposure of a run folder; write per exposure detections.csv and
    rejections.csv, and for the run detect_summary.csv and detect_report.md (precision against truth.csv
    where it exists). An image that cannot be read is reported and the others go on. Detections are always
    recomputed (`overwrite` is accepted for the common stage signature). Returns the folder."""
    run_dir = Path(run_dir)
    if not (run_dir / "cases").is_dir():
        raise DetectError(
            f"{run_dir}: expected a run folder holding renders (cases/<case>/<exposure>/image.exr), found "
            f"{'no folder' if not run_dir.is_dir() else 'no cases/ in it'}; fix: run "
            f"`python -m pipeline render CONFIG --out {run_dir}` first"
        )
    names = [c.name for c in config.cases]
    if cases is not None:
        unknown = sorted(set(cases) - set(names))
        if unknown:
            raise DetectError(f"--case: expected names of the config's cases ({', '.join(names)}), found {unknown}")
    layout = plate_layout(config.test_object)
    n_targets = len(build_test_object(config.test_object).target_id)
    blur, variance = noise_model(config)

    todo = []
    for case in config.cases:
        if cases is not None and case.name not in cases:
            continue
        case_dir = run_dir / "cases" / case.name
        for folder in sorted(p for p in case_dir.glob("*") if p.is_dir()) if case_dir.is_dir() else []:
            todo.append((case, folder))
    if not todo:
        raise DetectError(
            f"{run_dir}/cases: expected exposure folders of the config's cases, found none; fix: render first"
        )

    summary = []
    with runfolder.progress_bar("detect", total=len(todo), enabled=show_progress) as advance:
        for case, folder in todo:
            name = f"{case.name}/{folder.name}"
            row: dict[str, object] = {"case": case.name, "exposure": folder.name}
            try:
                image_path = find_image(folder)
                if image_path is None:
                    raise DetectError(f"{folder}: expected image.exr (or .png/.tif/.jpg), found none; fix: render it")
                camera = case_exposures(config, case)[0].camera
                t0 = time.perf_counter()
                image = load_image(image_path)
                if image.shape != (camera.height_px, camera.width_px):
                    raise DetectError(
                        f"{image_path}: expected {camera.width_px} x {camera.height_px} px for camera {camera.name}, "
                        f"found {image.shape[1]} x {image.shape[0]}; fix: render with this config"
                    )
                result = detect_image(image, layout, n_targets, settings, camera)
                seconds = time.perf_counter() - t0
                runfolder.write_table(folder / runfolder.DETECTIONS_CSV, detection_rows(result, camera),
                                      DETECTION_COLUMNS, exact=True)  # fmt: skip
                runfolder.write_table(folder / runfolder.REJECTIONS_CSV, rejection_rows(result), REJECTION_COLUMNS)
                row.update({"image": image_path.name, "seconds": round(seconds, 3),
                            "megapixels_per_s": image.size / 1e6 / seconds})  # fmt: skip
                truth = read_truth(folder / runfolder.TRUTH_CSV)
                if truth is not None:
                    row.update(evaluate(result, truth, camera.pixel_pitch_mm * 1e3, crlb_of(config)))
                else:
                    row.update({"n_detected": len(result.detections), "n_rejected": len(result.rejections)})
                row["error"] = ""
            except PipelineError as exc:
                row["error"] = str(exc).replace("\n", " ")
            summary.append(row)
            advance(name)
    runfolder.write_csv(run_dir / runfolder.DETECT_SUMMARY_CSV, summary)
    runfolder.write_text(
        run_dir / runfolder.DETECT_REPORT_MD, report_markdown(config, summary, blur, variance is not None)
    )
    runfolder.write_text(
        run_dir / runfolder.DETECT_JSON, json.dumps({"settings": settings.__dict__}, indent=2, default=list) + "\n"
    )
    return run_dir


def failed_exposures(run_dir: Path) -> list[str]:
    """Lines "case/exposure: error" for the exposures the last detect of `run_dir` failed on (detect_summary.csv)."""
    return [f"{row['case']}/{row['exposure']}: {row['error']}"
            for row in runfolder.read_csv(run_dir / runfolder.DETECT_SUMMARY_CSV) if row.get("error")]  # fmt: skip
