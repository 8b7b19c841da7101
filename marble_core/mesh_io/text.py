"""Block-wise reading and vectorised tokenising of text formats (OBJ, ASCII PLY, ASCII STL).

A file is read in blocks of whole lines of about ``limits.TEXT_BLOCK`` bytes, so the token
arrays (several times the text they come from) never hold more than one block."""

from __future__ import annotations

from collections.abc import Iterator
from typing import BinaryIO

import numpy as np

from marble_core.mesh_io import limits
from marble_core.mesh_io.base import err

_WS_TABLE = bytes.maketrans(b"\t\r\f\v", b"    ")
WS_BYTES = np.zeros(256, dtype=bool)
WS_BYTES[list(b" \t\n\r\f\v")] = True


def line_tokens(data: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Whitespace tokens of non-blank lines.

    Returns ``tokens`` (object array of bytes), and per non-blank line its first token index,
    its token count and its 1-based line number.
    """
    if b"\x01" in data:  # garbage, but \x01 marks the line ends below
        text = data.translate(_WS_TABLE).replace(b"\n", b" \n ")
        tok = np.array(text.split(b" "), dtype=object)
        tok = tok[tok != b""]
        nl = tok == b"\n"
    else:  # split() drops runs of blanks without making an empty token for each
        tok = np.array(data.replace(b"\n", b" \x01 ").split(), dtype=object)
        nl = tok == b"\x01"
    line = np.cumsum(nl)
    tok, line = tok[~nl], line[~nl]
    if tok.size == 0:
        e = np.empty(0, np.int64)
        return tok, e, e, e
    starts = np.flatnonzero(np.r_[True, line[1:] != line[:-1]])
    counts = np.diff(np.r_[starts, tok.size])
    return tok, starts, counts, line[starts] + 1


def csr_positions(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Flat positions ``starts[i] + 0 .. counts[i]-1`` for every row, concatenated."""
    total = int(counts.sum())
    first = np.cumsum(counts) - counts
    return np.repeat(starts - first, counts) + np.arange(total, dtype=np.int64)


def to_numbers(tokens: np.ndarray, dtype: type, source: str, what: str) -> np.ndarray:
    try:
        return tokens.astype(dtype)
    except (ValueError, OverflowError, TypeError):
        pass
    conv = float if dtype is np.float64 else int
    for t in tokens:  # error path only: find the offending token for the message
        try:
            conv(t)
        except (ValueError, OverflowError, TypeError):
            shown = t[:20].decode("ascii", "replace")
            raise err(source, f"{what}: {shown!r} is not a valid number") from None
    raise err(source, f"{what}: numbers out of range")


def text_blocks(fh: BinaryIO, source: str, head: bytes = b"") -> Iterator[bytes]:
    """``head`` and the rest of a text file in blocks of whole lines, each of about
    ``limits.TEXT_BLOCK`` bytes (or one longer line).

    Parsing block by block keeps the parser's temporary token arrays (several times the text
    they come from) to one block instead of the whole file.
    """
    def read() -> bytes:
        try:
            return fh.read(block)
        except OSError as exc:
            raise err(source, f"cannot read file ({exc.strerror or exc})") from None

    buf, eof, block = head, False, limits.TEXT_BLOCK
    while True:
        if not eof and len(buf) <= block:
            chunk = read()
            eof = not chunk
            buf += chunk
            continue
        if eof and len(buf) <= block:
            if buf:
                yield buf
            return
        cut = buf.rfind(b"\n", 0, block) + 1 or buf.find(b"\n", block) + 1
        if cut == 0 and not eof:  # a line longer than a block: read on
            if len(buf) > limits.MAX_TEXT_LINE:
                raise err(source, f"a line is longer than {limits.MAX_TEXT_LINE} bytes")
            chunk = read()
            eof = not chunk
            buf += chunk
            continue
        cut = cut or len(buf)
        if cut > limits.MAX_TEXT_LINE and buf.rfind(b"\n", 0, cut - 1) < 0:
            raise err(source, f"a line is longer than {limits.MAX_TEXT_LINE} bytes")
        yield buf[:cut]
        buf = buf[cut:]
