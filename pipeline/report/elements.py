"""Report elements on the parsed Markdown (markdown-it-py tokens): stable ids and classes, so that a browser, a
test or a reader's link can find each element of the page.

A heading or an image line may end in a Pandoc / kramdown attribute `{#id}`. A heading's id goes on a <section>
that holds the heading and everything up to the next heading of the same or a higher level (the table or list
under it included); an image's id goes on a <figure> around it, with its alt text as the caption. Table cells and
bold text get a class from `classify(text)` (the verdicts' colours).
"""

from __future__ import annotations

import html
import re
from collections.abc import Callable

from markdown_it.token import Token

# a trailing {#id} on a heading line or an image line; ids are HTML- and CSS-safe words
_ATTR = re.compile(r"\s*\{#([A-Za-z][A-Za-z0-9_-]*)\}\s*$")
_HEADING = re.compile(r"^ {0,3}#{1,6}\s")
_IMAGE = re.compile(r"^ {0,3}!\[")


def strip_ids(markdown: str) -> tuple[str, dict[int, str]]:
    """The Markdown without the `{#id}` of its heading and image lines, and {line index: id} of those lines.
    Raises ValueError for an id given twice (a page with two equal ids makes getElementById ambiguous)."""
    lines = markdown.split("\n")
    ids: dict[int, str] = {}
    for i, line in enumerate(lines):
        if not (_HEADING.match(line) or _IMAGE.match(line)):
            continue
        m = _ATTR.search(line)
        if m is None:
            continue
        if m.group(1) in ids.values():
            raise ValueError(f"report element id {m.group(1)!r} is given twice; each id names one element")
        ids[i] = m.group(1)
        lines[i] = line[: m.start()]
    return "\n".join(lines), ids


def _html_block(content: str) -> Token:
    return Token("html_block", "", 0, content=content, block=True)


def apply_ids(tokens: list[Token], ids: dict[int, str]) -> list[Token]:
    """tokens with a <section id> around each identified heading's part and a <figure id> around each identified
    image paragraph (ids: strip_ids's map of source lines). Returns a new token list."""
    out: list[Token] = []
    open_levels: list[int] = []  # heading levels of the sections still open, innermost last
    for k, tok in enumerate(tokens):
        line = tok.map[0] if tok.map else None
        if tok.type == "heading_open":
            level = int(tok.tag[1])
            while open_levels and open_levels[-1] >= level:
                open_levels.pop()
                out.append(_html_block("</section>\n"))
            if line in ids:
                out.append(_html_block(f'<section id="{ids[line]}">\n'))
                open_levels.append(level)
        elif tok.type == "paragraph_open" and line in ids:
            _as_figure(tokens, k, ids[line])
        out.append(tok)
    out.extend(_html_block("</section>\n") for _ in open_levels)
    return out


def _as_figure(tokens: list[Token], k: int, element_id: str) -> None:
    """Paragraph tokens[k] (open), [k + 1] (inline), [k + 2] (close) as <figure id> with a <figcaption>."""
    inline = tokens[k + 1]
    images = [c for c in inline.children or () if c.type == "image"]
    if not images:
        raise ValueError(f"report element id {element_id!r} is on a line without an image")
    tokens[k].tag = tokens[k + 2].tag = "figure"
    tokens[k].attrSet("id", element_id)
    caption = html.escape(images[0].content)
    inline.children = [
        *(inline.children or []),
        Token("html_inline", "", 0, content=f"<figcaption>{caption}</figcaption>"),
    ]


def apply_classes(tokens: list[Token], classify: Callable[[str], str | None]) -> None:
    """Set class=classify(text) on each table cell (th/td) and bold span whose text classify names; in place."""
    for k, tok in enumerate(tokens):
        if tok.type in ("td_open", "th_open") and k + 1 < len(tokens) and tokens[k + 1].type == "inline":
            _set_class(tok, classify(tokens[k + 1].content.strip()))
        for j, child in enumerate(tok.children or ()):
            if child.type == "strong_open":
                text = "".join(c.content for c in _until(tok.children[j + 1 :], "strong_close"))
                _set_class(child, classify(text.strip()))


def _until(children: list[Token], end: str) -> list[Token]:
    out = []
    for c in children:
        if c.type == end:
            break
        out.append(c)
    return out


def _set_class(tok: Token, name: str | None) -> None:
    if name:
        tok.attrSet("class", name)
