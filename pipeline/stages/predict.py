"""Predict stage: every accuracy model for every case; writes comparison.csv, visibility.csv (what the photos can
measure), report.md and report.html. Thin."""

from __future__ import annotations

from pathlib import Path

from .. import runfolder
from ..accuracy.prediction import VISIBILITY_COLUMNS, comparison_rows, predict, visibility_rows
from ..config import Config
from ..errors import CasesFailed
from ..report.html import markdown_to_html
from ..report.prediction import predict_markdown


def main(config: Config, run_dir: Path, overwrite: bool = False, *, workers: int | None = None,
         show_progress: bool = True) -> Path:  # fmt: skip
    """Every model for every case into `run_dir` (refused when it holds a run, unless overwrite). Returns it.

    A case that cannot be predicted (singular geometry, accuracy/prediction.py) fails alone: the others are
    predicted and written, its comparison.csv row carries only its `error`, the report lists it, and then
    CasesFailed names it (the command line exits 1)."""
    run_dir = runfolder.prepare(run_dir, overwrite=overwrite)
    runfolder.write_inputs(run_dir, config)
    failed: dict[str, str] = {}
    with runfolder.progress_bar("predict", total=len(config.cases), enabled=show_progress) as advance:
        results = predict(config, workers=workers, progress=advance, failed=failed)
    rows = iter(comparison_rows(results))
    runfolder.write_csv(run_dir / runfolder.COMPARISON_CSV, [_row(c, failed, rows) for c in config.cases])
    runfolder.write_table(run_dir / runfolder.VISIBILITY_CSV, visibility_rows(results), VISIBILITY_COLUMNS)
    predicted = config.model_copy(
        update={"cases": tuple(c for c in config.cases if c.name not in failed and c.adjustment is None)}
    )
    md = predict_markdown(predicted, results) if results else f"# Accuracy prediction: {config.name}\n"
    if failed:
        md += "\n## Cases that could not be predicted\n\n" + "".join(f"- **{n}**: {e}\n" for n, e in failed.items())
    runfolder.write_text(run_dir / runfolder.REPORT_MD, md)
    runfolder.write_text(run_dir / runfolder.REPORT_HTML, markdown_to_html(md, {}, f"{config.name}: prediction"))
    if failed:
        raise CasesFailed("predict", [f"{n}: {e}" for n, e in failed.items()])
    return run_dir


def _row(case, failed: dict[str, str], predicted) -> dict[str, object]:
    """A case's comparison.csv row: its prediction (the next of `predicted`), its error, or for a strip or ring
    (an `adjustment:` block, no stereo prediction) its name, camera and number of photos."""
    if case.name in failed:
        return {"case": case.name, "camera": case.camera, "error": failed[case.name]}
    if case.adjustment is not None:
        return {"case": case.name, "camera": case.camera, "n_photos": len(case.stations)}
    return next(predicted)
