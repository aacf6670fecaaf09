"""The report's number formatting: significant digits, the unit of a group of lengths, σ in µm and px, verdict
classes, and the headline's summary of the verdicts (pipeline/report/markdown.py, headline.py)."""

from types import SimpleNamespace

import numpy as np
import pytest

from pipeline.compare.statistics import judge
from pipeline.report.headline import headline_markdown, overall_verdict, summarise
from pipeline.report.markdown import length_unit, lengths, sigma_um_px, significant, verdict_class


@pytest.mark.parametrize(
    ("value", "text"),
    [(0.00612, "0.00612"), (7.518, "7.52"), (25.36, "25.4"), (0.015, "0.0150"), (9.996, "10.0"), (-0.0234, "-0.0234"),
     (1234.5, "1234"), (0.0, "0"), (float("nan"), "–"), (None, "–")],
)  # fmt: skip
def test_significant_keeps_three_digits_without_exponent(value, text):
    assert significant(value) == text


def test_a_group_of_small_lengths_is_given_in_micrometres_and_keeps_its_digits():
    assert length_unit([np.array([0.0063, 0.025]), [0.0099]]) == ("µm", 1e3)
    assert length_unit([np.array([0.0063, 0.025]), [1.9]]) == ("mm", 1.0)  # one unit for a column that mixes
    assert length_unit([np.nan, 0.05]) == ("µm", 1e3)  # a missing value does not decide
    unit, factor = length_unit(np.array([0.00628, 0.0254, 0.00991]))
    # the "0.006 / 0.025 / 0.010 mm": one or two significant digits; in µm three each
    assert lengths(np.array([0.00628, 0.0254, 0.00991]), factor) == "6.28 / 25.4 / 9.91" and unit == "µm"


def test_sigma_is_given_in_pixels_beside_micrometres():
    assert sigma_um_px(5.0, 30.0) == "5.00 µm (0.17 px)"
    assert sigma_um_px(0.0154, 30.0) == "0.0154 µm (0.00051 px)"
    assert sigma_um_px(float("nan"), 30.0) == "–"


def test_verdict_classes():
    assert verdict_class("consistent") == "verdict-ok"
    for bad in ("worse than predicted in Y", "better than predicted in XZ", "inconsistent in 1 of 2 cases"):
        assert verdict_class(bad) == "verdict-bad"
    assert verdict_class("1.017") is None and verdict_class("yes") is None


def _verdict(ratio, nu=200.0):
    """A real verdict of measured / predicted = ratio (3,) with nu degrees of freedom per axis."""
    return judge(np.asarray(ratio, dtype=float), np.ones(3), np.full(3, nu))


def test_the_worst_ratio_is_the_least_consistent_one_not_the_farthest_from_one():
    wide = judge(np.array([1.0, 1.30, 1.0]), np.ones(3), np.array([200.0, 4.0, 200.0]))  # 1.30 inside its interval
    tight = _verdict([1.0, 1.0, 1.2])  # 1.2 far outside an interval of +-0.1
    s = summarise("image", ["wide", "tight"], [wide, tight])
    assert (s.worst_case, s.worst_axis) == ("tight", "Z")
    assert s.worst_ratio == pytest.approx(1.2) and (s.worst_lo, s.worst_hi) == (tight.lo[2], tight.hi[2])
    assert s.worst_p == tight.p_value[2] < 0.05
    assert (s.n_cases, s.n_consistent, s.inconsistent) == (2, 1, ("tight",))
    assert s.verdict == "inconsistent in 1 of 2 cases" and verdict_class(s.verdict) == "verdict-bad"
    good = summarise("comparator", ["a"], [_verdict([1.0, 1.01, 0.99])])
    assert good.verdict == "consistent"
    assert overall_verdict([good]) == "consistent in every case of the mode"
    assert overall_verdict([good, s]) == "inconsistent: image mode case tight"
    with pytest.raises(ValueError):
        summarise("image", [], [])


def _outcome(name, ok, verdicts=None):
    modes = {m: SimpleNamespace(verdict=v) for m, v in (verdicts or {}).items()}
    return SimpleNamespace(name=name, ok=ok, modes=modes)


def test_headline_counts_each_mode_and_names_the_failed_cases():
    outcomes = [_outcome("1", True, {"image": _verdict([1, 1, 1]), "comparator": _verdict([1, 1, 1])}),
                _outcome("2", True, {"image": _verdict([1.2, 1, 1]), "comparator": _verdict([1, 1.01, 1])}),
                _outcome("3", False)]  # fmt: skip
    md = "\n".join(headline_markdown(outcomes))
    assert md.startswith("## Headline {#headline}")
    assert "**inconsistent: image mode case 2**" in md
    rows = [line for line in md.splitlines() if line.startswith("| comparator") or line.startswith("| image")]
    assert rows[0].split(" | ")[1] == "2 of 2" and rows[0].endswith("| consistent |")  # comparator first
    assert rows[1].split(" | ")[1] == "1 of 2" and "(case 2, X)" in rows[1]
    assert rows[1].endswith("| inconsistent in 1 of 2 cases |")
    assert "1 of 3 cases failed and are not counted: 3" in md
    assert headline_markdown([_outcome("3", False)]) == []
