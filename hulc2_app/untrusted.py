"""Text the app did not write itself (from a file, the annotation store, a model folder, a planner, a user),
made safe to show: as literal text in the browser's markdown, as inert text in a terminal.

The browser renders markdown with raw HTML allowed (viser's markdown element: a `<img onerror=...>` would run
in the page) and viser inlines any `![..](local/path)` image as a data URL read from disk on the server
(a file's bytes in the page, or a FIFO that blocks). A terminal obeys escape sequences (`ESC[2J` clears it,
OSC 52 writes the clipboard). So every such string goes through `markdown_text` before it is put into
markdown, and through `terminal_text` before the command line prints it; `text_problem` says why a string a
person saves (an instruction) is refused.
"""

from __future__ import annotations

import unicodedata

# CommonMark's backslash escapes cover every ASCII punctuation character; these are the ones markdown
# (and the GFM tables, strikethrough and autolinks the browser renders) gives a meaning to.
_MARKDOWN_SPECIAL = set("\\`*_{}[]()#+-.!|~:")
_HTML = {"<": "&lt;", ">": "&gt;", "&": "&amp;", '"': "&quot;"}
# Characters that reorder or hide text without showing themselves (a name that reads as another): the bidi
# embeddings, overrides and isolates, and the zero-width characters.
BIDI_AND_INVISIBLE = frozenset("\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069\u200b\u200c\u200d\u200e"
                               "\u200f\u2060\ufeff")


def _is_control(char: str) -> bool:
    """C0 and C1 control characters, DEL, lone surrogates and the bidi/invisible formatting characters."""
    return unicodedata.category(char) in ("Cc", "Cs") or char in BIDI_AND_INVISIBLE


def visible(char: str) -> str:
    """One character as a person can read it in a message: itself if printable, else its escape (\\x1b, \\u202e)."""
    if not _is_control(char):
        return char
    code = ord(char)
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def terminal_text(value: object) -> str:
    """Any value as text a terminal shows and never obeys: control characters (ESC, BEL, CR, C1, bidi
    overrides, lone surrogates) written as escapes; tabs and newlines kept."""
    text = str(value)
    if not any(_is_control(c) for c in text):
        return text
    return "".join(c if c in "\n\t" else visible(c) for c in text)


def markdown_text(value: object) -> str:
    """Any value as markdown that shows exactly its characters: markdown syntax backslash-escaped, HTML
    escaped, line breaks as spaces (one line: a table cell stays a cell) and control characters as escapes."""
    out = []
    for char in str(value):
        if char in _HTML:
            out.append(_HTML[char])
        elif char in _MARKDOWN_SPECIAL:
            out.append("\\" + char)
        elif char in "\r\n\t":
            out.append(" ")
        else:
            out.append(visible(char))
    return "".join(out)


def text_problem(text: str) -> str | None:
    """Why a text a person saves (an instruction, a name) is refused, None if it is fine: NUL and other control
    characters, lone surrogates, bidi overrides and invisible characters would store text that reads as other
    text than it is."""
    bad = sorted({c for c in text if _is_control(c) and c not in "\t"})
    if not bad:
        return None
    names = ", ".join(f"{visible(c)} ({unicodedata.name(c, 'control character')})" for c in bad[:5])
    return f"it contains characters that do not show or that reorder the text: {names}; type it again without them"


def code_points(text: str) -> str:
    """A name with every non-ASCII character written as U+XXXX after it, so look-alikes tell apart in a message:
    "сlose" (a Cyrillic es) -> "с(U+0441)lose"."""
    return "".join(c if c.isascii() and c.isprintable() else f"{visible(c)}(U+{ord(c):04X})" for c in text)
