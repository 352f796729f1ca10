"""User text in the page's markdown renders as that text: no HTML, no markdown.

The page renders markdown with raw HTML (viser); these tests render with markdown-it (CommonMark
with raw HTML on, plus GFM tables and strikethrough) and check the result is one paragraph holding
exactly the text. ``test_browser.py`` checks the same in the real page.
"""

from __future__ import annotations

import html
import re
from types import SimpleNamespace

from hypothesis import given, settings
from hypothesis import strategies as st
from markdown_it import MarkdownIt

from endonav.web.app import objective_markdown, rejection_markdown, status_markdown
from endonav.web.session import JobStatus
from endonav.web.text import SPLIT, md_code_block, md_text

MD = MarkdownIt("commonmark", {"html": True}).enable(["table", "strikethrough"])

NASTY = [
    """<iframe srcdoc="<script>parent.document.title='x'</script>">""",
    "<style>body { display: none }</style>",
    "<img src=x onerror=alert(1)>",
    '<b id="injected">bold</b>',
    "**bold** _em_ `code` ~~gone~~ [link](http://evil.example) ![img](x.png)",
    "# heading", "1. list", "- item", "> quote", "    indented code", "| a | b |\n|---|---|",
    "line one\n\nline two\n# heading after a newline",
    "&lt;b&gt; is not a tag, &amp; is not an ampersand",
    "back\\slash \\* \\<", "www.evil.example http://evil.example a@b.example",
    "<!-- comment --> <?php ?> <![CDATA[x]]>",
]


def shown(markdown: str, own: tuple = ()) -> str:
    """The text a reader sees: one paragraph, no element in it but the ``own`` tags the page wrote (else fail)."""
    out = MD.render(markdown)
    m = re.fullmatch(r"<p>(.*)</p>\n", out, flags=re.S)
    assert m is not None, f"not a single paragraph: {out!r}"
    inner = m.group(1).replace(SPLIT, "")  # the page's own empty comments (they stop GFM autolinks)
    for tag in own:
        inner = inner.replace(f"<{tag}>", "").replace(f"</{tag}>", "")
    assert "<" not in inner, f"markup in the rendered text: {out!r}"
    return html.unescape(inner)


def literal(text: str) -> str:
    """What the browser shows for ``text`` (whitespace runs collapse to one space)."""
    return re.sub(r"\s+", " ", text).strip()


def test_nasty_text_renders_literally():
    for text in NASTY:
        assert shown(md_text(text)).strip() == literal(text), text


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cc", "Cs", "Zl", "Zp")), min_size=1))
def test_any_text_renders_literally(text):
    if not text.strip():
        return
    assert literal(shown("x " + md_text(text))) == literal("x " + text)


def test_urls_and_addresses_are_split_where_gfm_would_link_them():
    # GFM links these after decoding escapes (the browser test checks the real renderer links nothing)
    out = md_text("http://evil.example WWW.evil.example a@b.example mailto:a@b.example")
    assert "http\\:" + SPLIT in out and "WWW" + SPLIT + "\\." in out and "a" + SPLIT + "\\@" in out


def test_text_stays_on_one_line_and_drops_control_characters():
    assert "\n" not in md_text("a\n\n# b\r\nc")
    assert md_text("a\x00b\x1bc") == "abc"


def test_code_block_fence_outlasts_the_body():
    body = 'x ``` y ```` z'
    block = md_code_block(body, "json")
    assert block.startswith("`````json\n") and block.endswith("\n`````")
    out = MD.render(block)
    assert html.unescape(re.search(r"<code[^>]*>(.*)</code>", out, flags=re.S).group(1)) == body + "\n"


def test_status_rejection_and_objective_markdown_escape_what_they_quote():
    text = """plan '<iframe srcdoc="<script>x</script>">'"""
    status = JobStatus(running=text, message=f"{text}: started", queued=(f"{text} 2",), error=f"did not understand {text}",
                       notice=f"{text} was not queued")
    parts = [shown(part, own=("strong",)) for part in status_markdown(status).split("\n\n")]
    assert parts == [f"Running: {text}", f"{text}: started", f"waiting: {text} 2", f"Error: did not understand {text}",
                     f"Not run: {text} was not queued"]
    assert shown(rejection_markdown(text), own=("strong",)) == f"Rejected: {text}"
    objective = SimpleNamespace(describe=lambda: "<b>x</b>", to_json=lambda: {"text": "</code>```<b>"})
    out = MD.render(objective_markdown([objective]))
    assert "<b>" not in out and "&lt;b&gt;x&lt;/b&gt;" in out
    assert "&lt;/code&gt;```&lt;b&gt;" in out  # the JSON stays inside its code block
