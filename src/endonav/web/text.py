"""Text for the page's markdown: user words shown literally, never as markup.

viser renders every GUI markdown element with GitHub-flavoured markdown *and
raw HTML* (``rehypeRawDom``, unsanitized), so a command, a file name or an
error message that quotes them would otherwise be markup on every open tab:
``<script>`` runs, ``<style>`` restyles the page, ``**`` bolds, ``[a](b)``
links.  Every piece of text the page did not write itself goes through
:func:`md_text` before it is put into markdown.
"""

from __future__ import annotations

import re
import string

#: characters that start HTML (tags, entities, attribute values): written as character references
_HTML_ENTITIES = {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;"}
#: the rest of ASCII punctuation, every character CommonMark/GFM may treat as markup; CommonMark lets
#: any ASCII punctuation be backslash-escaped, so escaping all of it needs no list of what is active
_MD_PUNCTUATION = frozenset(string.punctuation) - frozenset(_HTML_ENTITIES)
_ESCAPE = {**_HTML_ENTITIES, **{c: "\\" + c for c in _MD_PUNCTUATION}}
_WHITESPACE = re.compile(r"\s+")
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")
#: An empty HTML comment: it splits a text node and shows nothing. GFM finds literal autolinks
#: (``http://…``, ``www.…``, ``a@b.c``) in the text *after* escapes are decoded, so escaping alone
#: does not stop them; splitting the text at ``:``, ``@`` and ``www|.`` does.
SPLIT = "<!-- -->"
_AUTOLINK_START = re.compile(r"(?<=www)(?=\.)|(?<=:)|(?=@)", re.IGNORECASE)


def md_text(value: object) -> str:
    r"""``str(value)`` as markdown that renders as exactly that text, on one line.

    Parameters
    ----------
    value : object
        User text (a command, a file name, an error message quoting them) or anything with a ``str``.

    Returns
    -------
    str
        HTML-special characters as character references, every other ASCII punctuation
        character backslash-escaped. Whitespace runs (newlines included) become one space,
        as the browser would show them anyway, so the text cannot start a new markdown block
        (heading, list, code block, table); other control characters are dropped. An empty
        HTML comment (:data:`SPLIT`) after each ``:``, before each ``@`` and between ``www``
        and ``.`` keeps GFM from turning URLs and e-mail addresses into links.

    Examples
    --------
    >>> md_text("plan '<b>x</b>'")
    'plan &#39;&lt;b&gt;x&lt;\\/b&gt;&#39;'
    >>> md_text("**bold** [link](x)")
    '\\*\\*bold\\*\\* \\[link\\]\\(x\\)'
    """
    text = _CONTROL.sub("", _WHITESPACE.sub(" ", str(value)))
    pieces = _AUTOLINK_START.split(text)
    return SPLIT.join("".join(_ESCAPE.get(c, c) for c in piece) for piece in pieces)


def md_code_block(body: str, language: str = "") -> str:
    """A fenced code block showing ``body`` literally (fence longer than any backtick run in it).

    Parameters
    ----------
    body : str
        Text shown verbatim (inside a code block markdown and HTML are not interpreted).
    language : str
        Info string after the opening fence (e.g. ``"json"``).
    """
    runs = [len(m) for m in re.findall(r"`+", body)]
    fence = "`" * max(3, max(runs, default=0) + 1)
    return f"{fence}{language}\n{body}\n{fence}"


__all__ = ["md_text", "md_code_block", "SPLIT"]
