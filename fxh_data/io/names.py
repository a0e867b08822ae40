"""Names from the outside world (file names, archive members) made safe to record and print.

A member name can carry terminal escape codes, and a file name bytes that are not UTF-8 (the OS
and ``tarfile`` hand those over as lone surrogates, which no UTF-8 JSON can hold). Both become
explicit escapes: ``\\xNN`` for a byte that is not UTF-8 or a control character, ``\\uNNNN`` for
other invisible format characters (bidirectional overrides, line separators). Everything else,
non-ASCII letters included, is kept as it is.
"""

from __future__ import annotations

import unicodedata

_ESCAPED_CATEGORIES = ("Cc", "Cf", "Cs", "Zl", "Zp")


def _escape(ch: str) -> str:
    o = ord(ch)
    if 0xDC80 <= o <= 0xDCFF:  # a byte the OS or tarfile could not decode as UTF-8
        return f"\\x{o - 0xDC00:02x}"
    return f"\\x{o:02x}" if o < 0x100 else f"\\u{o:04x}"


def safe_text(text: str) -> str:
    """``text`` with undecodable bytes and control/format characters escaped (see the module)."""
    if text.isprintable():  # the common case, and cheap
        return text
    return "".join(_escape(ch) if unicodedata.category(ch) in _ESCAPED_CATEGORIES else ch for ch in text)
