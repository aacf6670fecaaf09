"""Markdown → a self-contained HTML page through markdown-it-py (CommonMark with tables), the report's figures
inlined as data URIs so that the file can be mailed or archived alone; element ids and verdict classes from
report/elements.py."""

from __future__ import annotations

import base64
import html
from collections.abc import Callable

from markdown_it import MarkdownIt

from .elements import apply_classes, apply_ids, strip_ids

# Numbers never wrap inside a cell (an interval "0.85–1.16" broken after its dash reads as two numbers): a table
# wider than the page scrolls instead. Verdicts carry their colour in a class (markdown.verdict_class).
STYLE = (
    "body{font-family:system-ui,sans-serif;margin:1.5em;color:#222}p,li{max-width:1100px}"
    "table{border-collapse:collapse;margin:1em 0;font-size:12px;display:block;overflow-x:auto;max-width:100%}"
    "th,td{border:1px solid #ccc;padding:2px 6px;text-align:right}th{background:#f0f0f0}"
    "td{white-space:nowrap}td:first-child,th:first-child{text-align:left}img{max-width:100%}"
    "figure{margin:1.5em 0}figcaption{font-size:13px;color:#555;margin-top:.3em}"
    ".verdict-ok{color:#0a6b2a;background:#e3f4e8;font-weight:600}"
    ".verdict-bad{color:#a1001c;background:#fbe3e6;font-weight:600}"
    "strong.verdict-ok,strong.verdict-bad{padding:1px 4px;border-radius:3px}"
)


def markdown_to_html(
    markdown: str, images: dict[str, bytes], title: str, classify: Callable[[str], str | None] | None = None
) -> str:
    """The page of `markdown`; an image `figures/NAME` (or `NAME`) is replaced by images[NAME] (PNG bytes).
    Raw HTML in the Markdown is escaped, not passed through (report text can carry user-given names). A heading
    or image line ending in `{#id}` gets that id (elements.py); classify(text) -> CSS class or None colours
    table cells and bold text."""
    md = MarkdownIt("commonmark", {"html": False}).enable("table")
    source, ids = strip_ids(markdown)
    tokens = md.parse(source)
    for token in tokens:
        for child in token.children or ():
            if child.type == "image":
                name = str(child.attrGet("src") or "").removeprefix("figures/")
                if name in images:
                    data = base64.b64encode(images[name]).decode("ascii")
                    child.attrSet("src", f"data:image/png;base64,{data}")
    if classify is not None:
        apply_classes(tokens, classify)
    body = md.renderer.render(apply_ids(tokens, ids), md.options, {})
    return (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
        f"<style>{STYLE}</style></head><body>\n{body}</body></html>\n"
    )
