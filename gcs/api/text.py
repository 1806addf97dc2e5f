"""Free text from requests (ids, names): the character set the service accepts, and how it is written out.

Ids and names are *printable* text in Python's sense (``str.isprintable``): letters, marks, numbers,
punctuation, symbols of any script and the ASCII space; no control characters (NUL, CR, LF, ESC ...),
no format characters (the bidirectional overrides and isolates U+202A-U+202E, U+2066-U+2069, marks such
as U+200E, zero-width characters, the BOM), no other separators, surrogates, private-use or unassigned
code points. Where such text is shown it is escaped for the renderer (plotly's pseudo-HTML), and where it
names a download it goes into ``Content-Disposition`` per RFC 6266 / RFC 5987.
"""

from __future__ import annotations

import html
import re
import unicodedata
from urllib.parse import quote

_BIDI = frozenset("\u061c\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")
_KIND = {"Cc": "a control character", "Cf": "a format character", "Cs": "a surrogate",
         "Co": "a private-use character", "Cn": "an unassigned code point", "Zl": "a line separator",
         "Zp": "a paragraph separator", "Zs": "a space other than U+0020"}
RULE = "ids and names are printable text: no control, format, bidirectional or separator characters " \
       "except the space"


def describe(ch: str) -> str:
    """``U+202E RIGHT-TO-LEFT OVERRIDE (a bidirectional override)``."""
    kind = "a bidirectional control" if ch in _BIDI else _KIND.get(unicodedata.category(ch), "not printable")
    name = unicodedata.name(ch, "")
    return f"U+{ord(ch):04X}{' ' + name if name else ''} ({kind})"


def bad_character(text: str) -> str | None:
    """Why ``text`` is not an acceptable id or name (its first offending character), or None."""
    for i, ch in enumerate(text):
        if not ch.isprintable():
            return f"character {i + 1} is {describe(ch)}; {RULE}"
    return None


def markup_escaped(text: str) -> str:
    """``text`` as plotly shows it literally: its pseudo-HTML (``<b>``, ``<a href>``, entities) escaped."""
    return html.escape(text, quote=True)


_FALLBACK_UNSAFE = re.compile(r"[^A-Za-z0-9._ -]+")
_MAX_STEM = 120  # characters of the name kept in a download's file name


def download_name(stem: str, ext: str) -> str:
    """The file name of a download: the stem without path separators, at most 120 characters."""
    stem = stem.replace("/", "_").replace("\\", "_")[:_MAX_STEM]
    return f"{stem if stem.strip() else 'mission'}.{ext}"


def content_disposition(filename: str) -> str:
    """``attachment; filename="<ASCII fallback>"; filename*=UTF-8''<percent-encoded>`` (RFC 6266 section 4.3).

    The fallback keeps what ASCII can say (accents dropped by NFKD, anything else as ``_``) for clients
    that do not read ``filename*``; the header itself is pure ASCII, so it never fails to encode.
    """
    stem, dot, ext = filename.rpartition(".")
    if not dot:
        stem, ext = filename, ""
    ascii_stem = unicodedata.normalize("NFKD", stem).encode("ascii", "ignore").decode()
    ascii_stem = _FALLBACK_UNSAFE.sub("_", ascii_stem).strip(" .") or "mission"
    fallback = f"{ascii_stem}.{ext}" if ext else ascii_stem
    encoded = quote(filename, safe="!#$&+-.^_`|~")  # RFC 5987 attr-char, everything else %-encoded UTF-8
    return f"attachment; filename=\"{fallback}\"; filename*=UTF-8''{encoded}"
