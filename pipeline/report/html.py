"""Markdown → a self-contained HTML page through markdown-it-py (CommonMark with tables), the report's figures
inlined as data URIs so that the file can be mailed or archived alone."""

from __future__ import annotations

import base64
import html

from markdown_it import MarkdownIt

STYLE = (
    "body{font-family:system-ui,sans-serif;margin:2em;max-width:1400px;color:#222}"
    "table{border-collapse:collapse;margin:1em 0;font-size:13px}"
    "th,td{border:1px solid #ccc;padding:3px 7px;text-align:right}th{background:#f0f0f0}"
    "td:first-child,th:first-child{text-align:left}img{max-width:100%}"
)


def markdown_to_html(markdown: str, images: dict[str, bytes], title: str) -> str:
    """The page of `markdown`; an image `figures/NAME` (or `NAME`) is replaced by images[NAME] (PNG bytes).
    Raw HTML in the Markdown is escaped, not passed through (report text can carry user-given names)."""
    md = MarkdownIt("commonmark", {"html": False}).enable("table")
    tokens = md.parse(markdown)
    for token in tokens:
        for child in token.children or ():
            if child.type == "image":
                name = str(child.attrGet("src") or "").removeprefix("figures/")
                if name in images:
                    data = base64.b64encode(images[name]).decode("ascii")
                    child.attrSet("src", f"data:image/png;base64,{data}")
    body = md.renderer.render(tokens, md.options, {})
    return (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
        f"<style>{STYLE}</style></head><body>\n{body}</body></html>\n"
    )
