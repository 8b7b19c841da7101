"""Text from files and command lines made safe to show on a terminal or in a one-line message.

A session's title, an object's name or a file name can hold terminal control sequences
(``ESC [ 2 J`` clears the screen, ``ESC ] 0 ; ... BEL`` sets the window title, the C1 ``CSI``
``\\x9b`` does the same as ``ESC [`` on some terminals) and line breaks that fake output lines.
:func:`printable` escapes all of them; every human-readable output and error message goes
through it.

>>> printable("a\\x1b[2Jb\\nc\\x9bd\\u2028")
'a\\\\x1b[2Jb\\\\x0ac\\\\x9bd\\\\u2028'
>>> printable("Überraschung ✓")
'Überraschung ✓'
"""

from __future__ import annotations

import re

__all__ = ["one_line", "printable"]

# C0 and C1 controls and DEL; line and paragraph separators; the bidirectional controls that
# reorder what a terminal shows ("Trojan Source"); lone surrogates (from undecodable file
# names: printing them would raise).
_UNSAFE = re.compile(
    "[\x00-\x1f\x7f-\x9f\u061c\u200e\u200f\u2028\u2029\u202a-\u202e\u2066-\u2069"
    "\ud800-\udfff]"
)


def _escape(match: re.Match[str]) -> str:
    code = ord(match.group())
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def printable(text: object) -> str:
    """``str(text)`` with every control, line-break and bidi character escaped (``\\x1b``).

    The result is one line that shows on a terminal exactly as it reads; other characters
    (accents, CJK, emoji) are kept.
    """
    return _UNSAFE.sub(_escape, str(text))


def one_line(message: object) -> str:
    """An error or text as one line: whitespace runs (line breaks included) become one space;
    an exception without a message gives its type's name.

    >>> one_line(ValueError("bad   value "))
    'bad value'
    >>> one_line(KeyError())
    'KeyError'
    """
    text = " ".join(str(message).split())
    return text or (type(message).__name__ if isinstance(message, BaseException) else "")
