"""Markdown building blocks shared by the reports: numbers, lengths in a unit that keeps their digits
significant, counts, and the verdicts' colour classes."""

from __future__ import annotations

import math

import numpy as np


def number(v: float | None, nd: int = 2) -> str:
    """v with nd decimals; an en dash for a missing value (None or NaN)."""
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{nd}f}"


def counts_text(n) -> str:
    """Per-plane counts as "a/b/c"; an en dash for none."""
    return "/".join(str(int(x)) for x in n) if n is not None else "–"


def significant(v: float | None, digits: int = 3) -> str:
    """v in fixed notation with `digits` significant digits (0.00612 -> "0.00612", 7.518 -> "7.52", 1234.5 ->
    "1235": never an exponent, never a digit dropped before the point); an en dash for None or NaN."""
    if v is None or not math.isfinite(v):
        return "–"
    if v == 0:
        return "0"
    decimals = max(0, digits - 1 - math.floor(math.log10(abs(v))))
    text = f"{v:.{decimals}f}"
    # rounding can carry into a new digit (9.996 -> "10.00"): one decimal less keeps the count
    if decimals and len(text.lstrip("-").replace(".", "").lstrip("0")) > digits:
        text = f"{v:.{decimals - 1}f}"
    return text


# Lengths below this many mm are shown in µm: σ of a few µm printed as "0.003 mm" has one significant digit.
MICRON_BELOW_MM = 0.1


def _flat(values) -> list[float]:
    if isinstance(values, list | tuple):
        return [x for item in values for x in _flat(item)]
    return np.ravel(np.asarray(values, dtype=float)).tolist()


def length_unit(values_mm) -> tuple[str, float]:
    """(unit, factor from mm) for a group of lengths (a number, an array or nested sequences of them): µm when
    its largest finite |value| is below MICRON_BELOW_MM, else mm."""
    v = np.abs(np.array(_flat(values_mm), dtype=float))
    v = v[np.isfinite(v)]
    return ("µm", 1e3) if v.size and v.max() < MICRON_BELOW_MM else ("mm", 1.0)


def lengths(values_mm, factor: float, digits: int = 3) -> str:
    """A triple such as X / Y / Z in the unit of `factor` (length_unit's), `digits` significant each."""
    return " / ".join(significant(float(x) * factor, digits) for x in values_mm)


def sigma_um_px(sigma_um: float | None, pitch_um: float) -> str:
    """An image σ in µm with the same σ in pixels beside it: "0.0151 µm (0.00050 px)"."""
    if sigma_um is None or not math.isfinite(sigma_um):
        return "–"
    return f"{significant(sigma_um)} µm ({significant(sigma_um / pitch_um, 2)} px)"


CONSISTENT = "consistent"  # compare.statistics.Verdict.words of a case that passes the joint test
OK_CLASS, BAD_CLASS = "verdict-ok", "verdict-bad"
# the words of a failing verdict (Verdict.words) and of a summary that counts failures (report/headline.py)
_BAD_STARTS = ("inconsistent", "worse than predicted", "better than predicted")


def verdict_class(text: str) -> str | None:
    """The CSS class of a verdict text: OK_CLASS for "consistent…", BAD_CLASS for a failing verdict, None for
    any other text (a cell that is no verdict stays unstyled)."""
    if text.startswith(CONSISTENT):
        return OK_CLASS
    if text.startswith(_BAD_STARTS):
        return BAD_CLASS
    return None
