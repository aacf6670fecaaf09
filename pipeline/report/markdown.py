"""Markdown building blocks shared by the reports: numbers and counts as table cells."""

from __future__ import annotations

import math


def number(v: float | None, nd: int = 2) -> str:
    """v with nd decimals; an en dash for a missing value (None or NaN)."""
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{nd}f}"


def counts_text(n) -> str:
    """Per-plane counts as "a/b/c"; an en dash for none."""
    return "/".join(str(int(x)) for x in n) if n is not None else "–"
