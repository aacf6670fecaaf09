"""Targets stage: the test object's target plates as a multi-page PDF at true size, for building a physical test
field (docs/targets.md). Thin: the layout and drawing are testfield/sheet.py's."""

from __future__ import annotations

from pathlib import Path

from matplotlib.backends.backend_pdf import PdfPages

from .. import runfolder
from ..config import Config
from ..errors import ConfigError
from ..testfield.grid import build_test_object
from ..testfield.plates import plate_layout
from ..testfield.sheet import DEFAULT_MARGIN_MM, page_figure, page_title, sheet_layout


def main(config: Config, out_path: Path, *, ids: list[int] | None = None, paper: str = "A4",
         margin_mm: float = DEFAULT_MARGIN_MM) -> Path:  # fmt: skip
    """Write the plates of `ids` (default: every target of the config's test object, 0..N-1) to the PDF
    `out_path`, true size on `paper` pages (A4, A3, letter; portrait). Returns out_path.

    The plate is the render stage's for `config.test_object.target_diameter_m` (testfield/plates.py). Raises
    ConfigError for a path that is not a .pdf, ids outside the test object, or a plate that does not fit the
    paper. The file is written atomically: an existing PDF is replaced whole or left as it was."""
    out_path = Path(out_path)
    if out_path.suffix.lower() != ".pdf":
        raise ConfigError(
            f"--out: expected a .pdf file, found {str(out_path)!r}; fix: name the sheet e.g. --out plates.pdf"
        )
    if out_path.is_dir():
        raise ConfigError(f"--out: expected a file, found the folder {out_path}; fix: name a file inside it")
    layout = plate_layout(config.test_object)
    n_targets = len(build_test_object(config.test_object).target_id)
    ids = list(range(n_targets)) if ids is None else [int(i) for i in ids]
    outside = [i for i in ids if not 0 <= i < n_targets]
    if outside:
        # the detector rejects an id outside the test object, so such a plate would never be measured
        raise ConfigError(
            f"ids: expected target ids of the test object, 0..{n_targets - 1}, found {outside[:5]}; fix: choose "
            "ids in that range or enlarge test_object"
        )
    sheet = sheet_layout(layout, ids, paper=paper, margin_mm=margin_mm)
    title = page_title(layout, sheet, 0, config.name)[0]
    # no creation date: the same config gives the same bytes
    metadata = {"Title": title, "Creator": "pipeline targets", "CreationDate": None}
    with runfolder.atomic_path(out_path, suffix=".pdf") as tmp:
        with PdfPages(tmp, metadata=metadata) as pdf:
            for page in range(sheet.n_pages):
                pdf.savefig(page_figure(layout, sheet, page, config.name))
    return out_path
