r"""Printable target plates at true size: pages of plates drawn exactly as the render stage draws them.

Each page is a matplotlib figure whose size in inches is the paper's, with one axes spanning the whole page in
millimetres (1 data unit = 1 mm exactly, origin at the page's bottom-left corner, x right, y up). A plate is drawn in
its own frame (a right, b up; testfield/plates.py) translated to its place on the page: black backing
[plate_min_m, plate_max_m], white disc of radius disc_radius_m at the target point (0, 0), the marker with its white
quiet zone at marker_centre_m. Everything is a filled vector path without outline (an outline would grow a shape by
half its line width); the marker's black modules are one compound path built from `marker_texture`, the texture the
renderer maps with a nearest filter, so each module is a sharp square at its exact place in the PDF as well:

    +--------------------------------------------------+
    | title: plate design, dictionary, ids, page       |  header
    | +-----------+  +-----------+  +-----------+      |
    | | (O) [##]  |  | (O) [##]  |  | (O) [##]  |      |  plates in rows, top-left first, by id
    | +-----------+  +-----------+  +-----------+      |
    |     id 0           id 1           id 2          |  ids on the white paper below each backing
    |  ...                                             |
    | |=========| 100 mm: check with a ruler ...       |  footer: scale bar
    +--------------------------------------------------+

Pure: builds figures and returns bytes; writing the PDF is the stage's (stages/targets.py).
"""

from __future__ import annotations

import io
import math
import re
from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle, PathPatch, Rectangle
from matplotlib.path import Path as MplPath

from ..errors import ConfigError
from .plates import PlateLayout, marker_count, marker_texture

MM_PER_INCH = 25.4
MM_PER_M = 1000.0
# Portrait width x height in mm (ISO 216; US letter 8.5 x 11 in).
PAPER_SIZES_MM = {"A4": (210.0, 297.0), "A3": (297.0, 420.0), "letter": (215.9, 279.4)}
DEFAULT_MARGIN_MM = 10.0
DEFAULT_GAP_MM = 5.0
HEADER_MM = 10.0  # two 8-pt title lines above the plates
FOOTER_MM = 14.0  # scale bar, its ticks and its label below the plates
LABEL_MM = 5.0  # the id line under each backing, on the white paper
LABEL_PT = 9.0
TITLE_PT = 8.0
SCALE_BAR_MM = 100.0
SCALE_BAR_TEXT = "100 mm: check with a ruler; print at 100 % / actual size"
# More ids than any cv2.aruco dictionary has codes (the largest has 1000): a typo such as "0-99999999" is refused
# here instead of building a list of a hundred million ints.
MAX_IDS = 100_000
# Rows and columns are counted with this slack so that plates filling the width exactly (3 x 60 mm + 2 x 5 mm gaps
# in 190 mm) are not lost to float rounding.
FIT_TOL_MM = 1e-6


@dataclass(frozen=True)
class PlacedPlate:
    """One plate on a page: centre_mm (2,) is its target point (the disc centre) in page mm from the bottom-left."""

    target_id: int
    page: int
    centre_mm: tuple[float, float]


@dataclass(frozen=True)
class Sheet:
    """Where every plate goes. page_mm: (width, height) of the paper, portrait; plate_mm: (width, height) of one
    black backing; columns x rows plates per page; plates in id order, page by page, rows top first."""

    paper: str
    page_mm: tuple[float, float]
    margin_mm: float
    gap_mm: float
    plate_mm: tuple[float, float]
    columns: int
    rows: int
    plates: tuple[PlacedPlate, ...]

    @property
    def per_page(self) -> int:
        return self.columns * self.rows

    @property
    def n_pages(self) -> int:
        return max(1, math.ceil(len(self.plates) / self.per_page))

    def on_page(self, page: int) -> list[PlacedPlate]:
        return [p for p in self.plates if p.page == page]


def _repeated(ids) -> list[int]:
    """The ids that occur more than once, ascending."""
    seen: set[int] = set()
    return sorted({i for i in ids if i in seen or seen.add(i)})


def paper_size_mm(paper: str) -> tuple[float, float]:
    """(width, height) in mm of a paper name of PAPER_SIZES_MM, case-insensitive; portrait."""
    sizes = {name.lower(): size for name, size in PAPER_SIZES_MM.items()}
    if str(paper).lower() not in sizes:
        raise ConfigError(
            f"paper: expected one of {', '.join(PAPER_SIZES_MM)}, found {paper!r}; fix: pass --paper A4, A3 or letter"
        )
    return sizes[str(paper).lower()]


def plate_size_mm(layout: PlateLayout) -> tuple[float, float]:
    """(width, height) in mm of the black backing, the outline of a plate."""
    w, h = (layout.plate_max_m - layout.plate_min_m) * MM_PER_M
    return float(w), float(h)


def sheet_layout(
    layout: PlateLayout,
    ids: list[int] | np.ndarray,
    paper: str = "A4",
    margin_mm: float = DEFAULT_MARGIN_MM,
    gap_mm: float = DEFAULT_GAP_MM,
) -> Sheet:
    """Place the plates of `ids` (N,) at true size in a grid on as many pages as they need, centred across the
    page, rows from the top. Raises ConfigError when a plate (and its id line) does not fit the printable area or
    an id has no marker code."""
    ids = [int(i) for i in ids]
    _check_ids(layout, ids)
    if not (margin_mm >= 0 and gap_mm >= 0):
        raise ConfigError(
            f"sheet: expected a margin and a gap of at least 0 mm, found margin {margin_mm} mm, gap {gap_mm} mm; "
            "fix: pass non-negative lengths"
        )
    page_w, page_h = paper_size_mm(paper)
    plate_w, plate_h = plate_size_mm(layout)
    avail_w = page_w - 2 * margin_mm
    avail_h = page_h - 2 * margin_mm - HEADER_MM - FOOTER_MM
    cell_h = plate_h + LABEL_MM
    columns = math.floor((avail_w + gap_mm) / (plate_w + gap_mm) + FIT_TOL_MM) if avail_w > 0 else 0
    rows = math.floor((avail_h + gap_mm) / (cell_h + gap_mm) + FIT_TOL_MM) if avail_h > 0 else 0
    if columns < 1 or rows < 1:
        d_mm = 2 * layout.disc_radius_m * MM_PER_M
        # the largest disc whose plate fits: plate size scales with d, the id line does not
        d_max_mm = min(avail_w / plate_w * d_mm, (avail_h - LABEL_MM) / plate_h * d_mm)
        raise ConfigError(
            f"test_object.target_diameter_m: expected a plate that fits the printable area of {paper} "
            f"({avail_w:.0f} x {avail_h:.0f} mm inside {margin_mm:g} mm margins, the title and the scale bar, with "
            f"{LABEL_MM:g} mm for its id), found a {plate_w:.0f} x {plate_h:.0f} mm plate for a {d_mm:g} mm disc; "
            f"fix: a target_diameter_m of at most {max(d_max_mm, 0.0) / MM_PER_M:.4g} m, a larger paper "
            f"({', '.join(PAPER_SIZES_MM)}) or a smaller margin"
        )
    # centre the grid across the page so that the cutting lines are symmetric; rows start under the header
    x_left = margin_mm + (avail_w - (columns * plate_w + (columns - 1) * gap_mm)) / 2
    y_top = page_h - margin_mm - HEADER_MM
    a_min, _ = layout.plate_min_m * MM_PER_M
    _, b_max = layout.plate_max_m * MM_PER_M
    placed = []
    for k, target_id in enumerate(ids):
        page, slot = divmod(k, columns * rows)
        row, col = divmod(slot, columns)
        backing_left = x_left + col * (plate_w + gap_mm)
        backing_top = y_top - row * (cell_h + gap_mm)
        centre = (float(backing_left - a_min), float(backing_top - b_max))
        placed.append(PlacedPlate(target_id, page, centre))
    return Sheet(str(paper), (page_w, page_h), float(margin_mm), float(gap_mm), (plate_w, plate_h), columns, rows,
                 tuple(placed))  # fmt: skip


def _check_ids(layout: PlateLayout, ids: list[int]) -> None:
    if not ids:
        raise ConfigError("ids: expected at least one target id, found none; fix: pass e.g. --ids 0-11")
    available = marker_count(layout)
    bad = [i for i in ids if not 0 <= i < available]
    if bad:
        raise ConfigError(
            f"ids: expected target ids 0..{available - 1} ({layout.marker_dictionary} has {available} codes), "
            f"found {bad[:5]}; fix: choose ids the dictionary has"
        )
    twice = _repeated(ids)
    if twice:
        raise ConfigError(
            f"ids: expected each target id once, found {twice[:5]} more than once; fix: list each id once (the "
            "detector rejects a marker id decoded twice in one image)"
        )


# ------------------------------------------------------------------------------------------------- drawing


def page_title(layout: PlateLayout, sheet: Sheet, page: int, name: str = "") -> tuple[str, str]:
    """The two header lines of a page: the plate design, then its ids and the page number."""
    d_mm = 2 * layout.disc_radius_m * MM_PER_M
    w, h = sheet.plate_mm
    prefix = f"{name}: " if name else ""
    design = (
        f"{prefix}target plates, disc diameter {d_mm:g} mm, plate {w:g} x {h:g} mm, marker {layout.marker_dictionary} "
        f"{layout.marker_side_m * MM_PER_M:g} mm (id = target id)"
    )
    ids = [p.target_id for p in sheet.on_page(page)]
    return design, f"ids {format_ids(ids)}  |  {sheet.paper}  |  page {page + 1} / {sheet.n_pages}"


def page_figure(layout: PlateLayout, sheet: Sheet, page: int, name: str = "") -> Figure:
    """The matplotlib Figure of one page (0-based), sized to the paper, axes in page mm (1 unit = 1 mm)."""
    if not 0 <= page < sheet.n_pages:
        raise ConfigError(f"page: expected 0..{sheet.n_pages - 1}, found {page}")
    page_w, page_h = sheet.page_mm
    fig = Figure(figsize=(page_w / MM_PER_INCH, page_h / MM_PER_INCH))
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(0.0, page_w)
    ax.set_ylim(0.0, page_h)
    ax.set_axis_off()
    ax.set_autoscale_on(False)
    for plate in sheet.on_page(page):
        _draw_plate(ax, layout, plate)
        bottom = plate.centre_mm[1] + layout.plate_min_m[1] * MM_PER_M
        middle = plate.centre_mm[0] + (layout.plate_min_m[0] + layout.plate_max_m[0]) / 2 * MM_PER_M
        # on the white paper below the backing: cut off with the paper, never in the detector's window
        ax.text(middle, bottom - LABEL_MM / 2, f"id {plate.target_id}", ha="center", va="center", fontsize=LABEL_PT)
    top = page_h - sheet.margin_mm
    for k, line in enumerate(page_title(layout, sheet, page, name)):
        ax.text(sheet.margin_mm, top - k * HEADER_MM / 2, line, ha="left", va="top", fontsize=TITLE_PT)
    _draw_scale_bar(ax, sheet.margin_mm, sheet.margin_mm)
    return fig


def _fill(ax, patch) -> None:
    # no outline (it would grow the shape by half a line width) and no pixel snapping (Agg moves snapped
    # rectilinear edges to pixel centres): every edge where the geometry puts it
    patch.set_linewidth(0)
    patch.set_edgecolor("none")
    patch.set_snap(False)
    ax.add_patch(patch)


def _rect(lo_mm: np.ndarray, hi_mm: np.ndarray, color: str) -> Rectangle:
    return Rectangle((float(lo_mm[0]), float(lo_mm[1])), float(hi_mm[0] - lo_mm[0]), float(hi_mm[1] - lo_mm[1]),
                     facecolor=color)  # fmt: skip


def _draw_plate(ax, layout: PlateLayout, plate: PlacedPlate) -> None:
    """Backing, disc and marker of one plate, its frame (a, b) in m placed at plate.centre_mm on the page."""
    at = np.asarray(plate.centre_mm, dtype=float)

    def page_mm(ab_m: np.ndarray) -> np.ndarray:
        return at + np.asarray(ab_m, dtype=float) * MM_PER_M

    _fill(ax, _rect(page_mm(layout.plate_min_m), page_mm(layout.plate_max_m), "black"))
    _fill(ax, Circle(tuple(at), layout.disc_radius_m * MM_PER_M, facecolor="white"))
    quiet_lo, quiet_hi = page_mm(layout.quiet_min_m), page_mm(layout.quiet_max_m)
    _fill(ax, _rect(quiet_lo, quiet_hi, "white"))
    _fill(ax, PathPatch(marker_path_mm(layout, plate.target_id, quiet_lo[0], quiet_hi[1]), facecolor="black"))


def marker_path_mm(layout: PlateLayout, marker_id: int, left_mm: float, top_mm: float) -> MplPath:
    """One compound path of the marker's black modules, `marker_texture` (row 0 at the top, +b; column 0 at the
    left, -a) laid from the quiet zone's top-left corner (left_mm, top_mm) down and right, one module_m per texel.
    One path, not a square per module: a single fill has no seams between touching modules in any PDF viewer."""
    tex = marker_texture(layout, marker_id)
    m = layout.module_m * MM_PER_M
    rows, cols = np.nonzero(tex < 0.5)
    x0, y1 = left_mm + cols * m, top_mm - rows * m
    x1, y0 = x0 + m, y1 - m
    # counter-clockwise squares, all wound alike, so that the nonzero fill is their union
    squares = np.stack([np.column_stack(c) for c in ((x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0))], axis=1)
    codes = np.tile([MplPath.MOVETO, MplPath.LINETO, MplPath.LINETO, MplPath.LINETO, MplPath.CLOSEPOLY], len(rows))
    return MplPath(squares.reshape(-1, 2), codes)


def _draw_scale_bar(ax, x_mm: float, y_mm: float) -> None:
    """A 100 mm bar from (x_mm, y_mm) (its bottom-left) with 10 mm ticks, outer edges exactly 100 mm apart."""
    bar_mm, tick_mm, tick_w_mm = 1.5, 2.0, 0.3
    base = y_mm + tick_mm
    _fill(ax, _rect(np.array([x_mm, base]), np.array([x_mm + SCALE_BAR_MM, base + bar_mm]), "black"))
    for k in range(11):
        # end ticks flush with the bar's ends (what a ruler is laid against), the others centred on their cm
        x = x_mm + 10.0 * k - tick_w_mm * (0.0 if k == 0 else 1.0 if k == 10 else 0.5)
        _fill(ax, _rect(np.array([x, y_mm]), np.array([x + tick_w_mm, base]), "black"))
    ax.text(x_mm, base + bar_mm + 1.5, SCALE_BAR_TEXT, ha="left", va="bottom", fontsize=LABEL_PT)


def page_png(layout: PlateLayout, sheet: Sheet, page: int, dpi: float = 300.0, name: str = "") -> bytes:
    """PNG bytes of one page rasterised at `dpi` through the same figure as the PDF (a preview, and the tests'
    round trip through the detector)."""
    buf = io.BytesIO()
    page_figure(layout, sheet, page, name).savefig(buf, format="png", dpi=dpi, facecolor="white")
    return buf.getvalue()


def page_px(xy_mm: np.ndarray, dpi: float, height_px: int) -> np.ndarray:
    """(N, 2) OpenCV pixels (centres at integers, u right, v down) of page points xy_mm (N, 2) on a `dpi` raster
    of height_px rows (page_png's). The row count is needed, not the page height: Agg makes int(height x dpi)
    rows, the page's bottom on the last, and cuts the fraction off its top (A4 at 300 dpi: 3507 rows of 3507.87)."""
    xy = np.atleast_2d(np.asarray(xy_mm, dtype=float))
    px_per_mm = dpi / MM_PER_INCH
    return np.column_stack([xy[:, 0] * px_per_mm - 0.5, height_px - xy[:, 1] * px_per_mm - 0.5])


# ---------------------------------------------------------------------------------------------------- ids

_ID_ITEM = re.compile(r"^(\d+)(?:\s*-\s*(\d+))?$")


def parse_ids(text: str) -> list[int]:
    """Target ids from a list such as "0-11,15,20-22" (ranges inclusive, in the order given). Raises
    ConfigError for an empty list, an item that is not an id or a range of ids, a range that runs backwards,
    an id given twice, or more than MAX_IDS ids."""
    items = [s.strip() for s in str(text).split(",")]
    if not "".join(items):
        raise ConfigError(f"--ids: expected ids such as 0-11,15,20-22, found {text!r}; fix: list at least one id")
    ids: list[int] = []
    for item in items:
        match = _ID_ITEM.match(item)
        if match is None:
            raise ConfigError(
                f"--ids: expected non-negative integers or ranges a-b separated by commas, found {item!r} in "
                f"{text!r}; fix: e.g. --ids 0-11,15,20-22"
            )
        lo = int(match.group(1))
        hi = int(match.group(2)) if match.group(2) is not None else lo
        if hi < lo:
            raise ConfigError(f"--ids: expected a range a-b with a <= b, found {item!r}; fix: write it as {hi}-{lo}")
        if len(ids) + hi - lo + 1 > MAX_IDS:
            raise ConfigError(f"--ids: expected at most {MAX_IDS} ids, found more in {text!r}; fix: a shorter range")
        ids.extend(range(lo, hi + 1))
    twice = _repeated(ids)
    if twice:
        raise ConfigError(
            f"--ids: expected each id once, found {format_ids(twice)} more than once in {text!r}; fix: remove the "
            "overlap"
        )
    return ids


def format_ids(ids: list[int]) -> str:
    """The shortest parse_ids text of ids (in their order): runs of consecutive ids as ranges."""
    parts: list[str] = []
    k = 0
    while k < len(ids):
        j = k
        while j + 1 < len(ids) and ids[j + 1] == ids[j] + 1:
            j += 1
        parts.append(str(ids[k]) if j == k else f"{ids[k]}-{ids[j]}")
        k = j + 1
    return ",".join(parts)
