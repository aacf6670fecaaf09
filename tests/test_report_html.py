"""The report page's elements: ids on sections and figures from `{#id}`, verdict classes on cells and bold text
(pipeline/report/elements.py through html.markdown_to_html)."""

import re

import pytest

from pipeline.report.elements import strip_ids
from pipeline.report.html import markdown_to_html
from pipeline.report.markdown import verdict_class

MD = """# Title {#top}

## First {#first}

| case | verdict |
|---|---|
| a | consistent |
| b | worse than predicted in Y |
| c | 1.00 |

### Inner {#inner}

inner text

## Second

**consistent in every case** and **inconsistent: image mode case b**

![a caption & more](figures/f.png){#fig-f}
"""


def _section(page: str, element_id: str) -> str:
    """The HTML inside <section id=...> (sections nest, so the match counts opening and closing tags)."""
    start = page.index(f'<section id="{element_id}">')
    depth, pos = 0, start
    for m in re.finditer(r"<(/?)section\b", page[start:]):
        depth += -1 if m.group(1) else 1
        if depth == 0:
            pos = start + m.start()
            break
    return page[start:pos]


def test_heading_ids_wrap_the_section_up_to_the_next_heading_of_its_level():
    page = markdown_to_html(MD, {"f.png": b"\x89PNG"}, "t", classify=verdict_class)
    first = _section(page, "first")
    assert "<h2>First</h2>" in first and "<table>" in first and "inner text" in _section(page, "inner")
    assert "inner text" in first  # a subsection lies inside its section
    assert "<h2>Second</h2>" not in first  # ... and the next heading of the same level ends it
    assert "<h2>Second</h2>" in _section(page, "top")  # a level-1 section holds the whole page
    assert "{#" not in page
    assert page.count("<section") == page.count("</section>") == 3


def test_an_image_id_makes_a_figure_with_its_caption():
    page = markdown_to_html(MD, {"f.png": b"\x89PNG"}, "t")
    fig = re.search(r'<figure id="fig-f">(.*?)</figure>', page, re.S)
    assert fig is not None
    assert 'src="data:image/png;base64,iVBORw=="' in fig.group(1)
    assert "<figcaption>a caption &amp; more</figcaption>" in fig.group(1)


def test_verdict_cells_and_bold_verdicts_get_their_class_and_other_text_none():
    page = markdown_to_html(MD, {}, "t", classify=verdict_class)
    assert '<td class="verdict-ok">consistent</td>' in page
    assert '<td class="verdict-bad">worse than predicted in Y</td>' in page
    assert "<td>1.00</td>" in page and "<td>a</td>" in page
    assert '<strong class="verdict-ok">consistent in every case</strong>' in page
    assert '<strong class="verdict-bad">inconsistent: image mode case b</strong>' in page
    assert "class=" not in markdown_to_html(MD, {}, "t").split("<body>", 1)[1]  # no classify, no class


def test_ids_only_from_heading_and_image_lines_and_text_stays_escaped():
    md = "para {#not-an-id}\n\n| a |\n|---|\n| x {#nor-this} |\n\n## <b>x</b> {#h}\n"
    page = markdown_to_html(md, {}, "t")
    assert "para {#not-an-id}" in page and "x {#nor-this}" in page
    assert '<section id="h">' in page and "&lt;b&gt;x&lt;/b&gt;" in page and "<b>" not in page


def test_an_id_given_twice_or_on_a_line_without_image_is_refused():
    with pytest.raises(ValueError, match="given twice"):
        strip_ids("## a {#x}\n\n## b {#x}\n")
    with pytest.raises(ValueError, match="without an image"):
        markdown_to_html("![](a.png) text\n\n![not an image {#y}\n", {}, "t")
    assert strip_ids("## a {#x}\n![c](f.png){#fig}\n") == ("## a\n![c](f.png)\n", {0: "x", 1: "fig"})
