"""The report's headline: per noise mode how many cases the measurement calls consistent with the rigorous
prediction, and the ratio measured / predicted least consistent with it, with its 95 % interval."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import AXES
from .markdown import CONSISTENT

MODES = ("comparator", "image")  # the order of the report's verdict sections
MODE_NAMES = {"comparator": "comparator mode (N(0, σ) on the detected film coordinates)",
              "image": "image mode (the detections as they are)"}  # fmt: skip


@dataclass(frozen=True)
class ModeSummary:
    """One mode over the cases: n_consistent of n_cases pass the joint test; the worst ratio is the one with the
    smallest two-sided p-value over every case and axis (the farthest out of its own interval, which a ratio
    farthest from 1 need not be: intervals differ from case to case), with its per-axis 95 % interval."""

    mode: str
    n_cases: int
    n_consistent: int
    worst_case: str
    worst_axis: str
    worst_ratio: float
    worst_lo: float
    worst_hi: float
    worst_p: float
    inconsistent: tuple[str, ...]  # the names of the cases that fail the joint test

    @property
    def verdict(self) -> str:
        """markdown.verdict_class words: "consistent" or "inconsistent in k of n cases"."""
        bad = self.n_cases - self.n_consistent
        return CONSISTENT if bad == 0 else f"inconsistent in {bad} of {self.n_cases} cases"


def summarise(mode: str, names: list[str], verdicts) -> ModeSummary:
    """The summary of one mode from the cases' names and compare.statistics.Verdicts (each with ratio, lo, hi,
    p_value (3,) and words). Raises ValueError without cases."""
    if not names:
        raise ValueError(f"{mode} mode: no case to summarise")
    p = np.array([v.p_value for v in verdicts], dtype=float)  # (C, 3)
    c, a = np.unravel_index(int(np.argmin(p)), p.shape)
    v = verdicts[c]
    ok = [v.words == CONSISTENT for v in verdicts]
    return ModeSummary(mode=mode, n_cases=len(names), n_consistent=int(sum(ok)), worst_case=names[c],
                       worst_axis=AXES[a], worst_ratio=float(v.ratio[a]), worst_lo=float(v.lo[a]),
                       worst_hi=float(v.hi[a]), worst_p=float(p[c, a]),
                       inconsistent=tuple(n for n, good in zip(names, ok) if not good))  # fmt: skip


def mode_summaries(outcomes) -> list[ModeSummary]:
    """A summary per mode that has finished cases, in MODES order (outcomes: stages.case.CaseOutcome list)."""
    out = []
    for mode in MODES:
        rows = [o for o in outcomes if o.ok and mode in o.modes]
        if rows:
            out.append(summarise(mode, [o.name for o in rows], [o.modes[mode].verdict for o in rows]))
    return out


def overall_verdict(summaries: list[ModeSummary]) -> str:
    """One line over every mode: "consistent in every case of both modes" or "inconsistent: …" naming where."""
    if all(s.n_consistent == s.n_cases for s in summaries):
        return f"{CONSISTENT} in every case of {'both modes' if len(summaries) == 2 else 'the mode'}"
    where = "; ".join(f"{s.mode} mode case {', '.join(s.inconsistent)}" for s in summaries if s.inconsistent)
    return f"inconsistent: {where}"


def headline_markdown(outcomes, element_id: str = "headline") -> list[str]:
    """The headline section: the overall verdict in bold (coloured in the HTML), a table per mode, the failed
    cases' count. Empty when no case finished."""
    summaries = mode_summaries(outcomes)
    if not summaries:
        return []
    out = [f"## Headline {{#{element_id}}}", "",
           f"Measured against the rigorous (covariance) prediction: **{overall_verdict(summaries)}**.", ""]  # fmt: skip
    out.append(
        "| mode | cases consistent | worst measured / predicted (case, axis) | its 95 % interval | p | verdict |"
    )
    out.append("|---|---|---|---|---|---|")
    for s in summaries:
        out.append(
            f"| {MODE_NAMES[s.mode]} | {s.n_consistent} of {s.n_cases} | {s.worst_ratio:.3f} (case {s.worst_case}, "
            f"{s.worst_axis}) | {s.worst_lo:.3f}–{s.worst_hi:.3f} | {s.worst_p:.2g} | {s.verdict} |"
        )
    out.append("")
    failed = [o.name for o in outcomes if not o.ok]
    if failed:
        out.append(f"{len(failed)} of {len(outcomes)} cases failed and are not counted: {', '.join(failed)} "
                   "(Failed cases, below).")  # fmt: skip
        out.append("")
    out.append("Worst = the smallest two-sided p-value over the cases and axes; a case is consistent when it passes "
               "the joint 95 % test over its three axes (Verdicts, below).")  # fmt: skip
    out.append("")
    return out
