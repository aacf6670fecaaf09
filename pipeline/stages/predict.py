"""Predict stage: every accuracy model for every case; writes comparison.csv, visibility.csv (what the photos can
measure), report.md and report.html. Thin."""

from __future__ import annotations

from pathlib import Path

from .. import runfolder
from ..accuracy.prediction import comparison_rows, predict, visibility_rows
from ..config import Config
from ..report.html import markdown_to_html
from ..report.prediction import predict_markdown


def main(config: Config, run_dir: Path, overwrite: bool = False, *, workers: int | None = None,
         show_progress: bool = True) -> Path:  # fmt: skip
    """Every model for every case into `run_dir` (refused when it holds a run, unless overwrite). Returns it."""
    run_dir = runfolder.prepare(run_dir, overwrite=overwrite)
    runfolder.write_inputs(run_dir, config)
    with runfolder.progress_bar("predict", total=len(config.cases), enabled=show_progress) as advance:
        results = predict(config, workers=workers, progress=advance)
    runfolder.write_csv(run_dir / runfolder.COMPARISON_CSV, comparison_rows(results))
    runfolder.write_csv(run_dir / runfolder.VISIBILITY_CSV, visibility_rows(results))
    md = predict_markdown(config, results)
    runfolder.write_text(run_dir / runfolder.REPORT_MD, md)
    runfolder.write_text(run_dir / runfolder.REPORT_HTML, markdown_to_html(md, {}, f"{config.name}: prediction"))
    return run_dir
