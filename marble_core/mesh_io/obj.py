"""Wavefront OBJ: ``v`` and ``f`` lines (``1/2/3`` corners, negative indices), other keywords
ignored; written with ``%.17g`` coordinates and optional vertex colours."""

from __future__ import annotations

import re
from collections.abc import Iterable

import numpy as np

from marble_core.mesh_io import limits
from marble_core.mesh_io.base import describe, err
from marble_core.mesh_io.text import WS_BYTES, csr_positions, line_tokens, to_numbers

_OBJ_COMMENT = re.compile(rb"#[^\n]*")
_OBJ_SLASH = re.compile(rb"(?<=[^\s/])/[^\s]*")
_OBJ_SLASH_FAST = re.compile(rb"/\S*")  # the same where no token starts with '/'


def _obj_vf_lines(data: bytes) -> tuple[bytes, np.ndarray]:
    """The lines of ``data`` that can matter to the OBJ reader ('v' and 'f' lines, and lines
    that start with blanks), and their 1-based line numbers in ``data``.

    Comments, blank lines and other keywords ('vn', 'vt', 'g', ...) are dropped here with a
    few array operations, so that a file made mostly of them is not tokenised.
    """
    buf = np.frombuffer(data, dtype=np.uint8)
    nl = np.flatnonzero(buf == 10)
    starts = np.r_[0, nl + 1]
    ends = np.r_[nl + 1, buf.size]
    padded = np.r_[buf, np.uint8(10), np.uint8(10)]  # a first and second byte for every line
    c0, c1 = padded[starts], padded[starts + 1]
    keep = (((c0 == ord("v")) | (c0 == ord("f"))) & WS_BYTES[c1]) | (WS_BYTES[c0] & (c0 != 10))
    kept = np.flatnonzero(keep)
    if kept.size == starts.size:
        return data, kept + 1
    return buf[np.repeat(keep, ends - starts)].tobytes(), kept + 1


def _obj_block(
    data: bytes, source: str, line0: int, nv0: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Parse one block of whole OBJ lines starting at line ``line0 + 1``, after ``nv0``
    vertices: coordinates, 0-based face indices (negative ones resolved), vertex counts and
    line numbers of the faces. Indices past the end are checked by the caller."""
    text, kept = _obj_vf_lines(data)
    if b"#" in text:
        text = _OBJ_COMMENT.sub(b"", text)
    if b"/" in text:  # "1/2/3" -> "1"; a token that starts with '/' is kept (and refused)
        starts_with_slash = b" /" in text or b"\t/" in text or b"\n/" in text or text[:1] == b"/"
        text = (_OBJ_SLASH if starts_with_slash else _OBJ_SLASH_FAST).sub(b"", text)
    tok, starts, counts, lineno = line_tokens(text)
    lineno = kept[lineno - 1] + line0
    kw = tok[starts]
    is_v = kw == b"v"
    is_f = kw == b"f"
    short = np.flatnonzero(is_v & (counts < 4))
    if short.size:
        raise err(source, f"line {int(lineno[short[0]])}: a vertex needs 3 coordinates")
    vs = starts[is_v]
    coords = to_numbers(tok[vs[:, None] + np.arange(1, 4)].ravel(), np.float64, source,
                         "vertex coordinate").reshape(-1, 3)
    finite = np.isfinite(coords).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        bad = coords[i][~np.isfinite(coords[i])][0]
        raise err(
            source,
            f"coordinates must be finite (vertex {nv0 + i + 1} on line "
            f"{int(lineno[is_v][i])} has {describe(bad)})",
        )
    fc = counts[is_f] - 1
    flines = lineno[is_f]
    small = np.flatnonzero(fc < 3)
    if small.size:
        i = int(small[0])
        raise err(
            source, f"line {int(flines[i])}: a face needs at least 3 vertices, found {fc[i]}"
        )
    raw = to_numbers(tok[csr_positions(starts[is_f] + 1, fc)], np.int64, source, "face index")
    before = nv0 + np.repeat(np.cumsum(is_v)[is_f], fc)  # vertices defined before each face
    idx = np.where(raw > 0, raw - 1, before + raw)
    bad = np.flatnonzero((raw == 0) | (idx < 0))
    if bad.size:
        k = int(bad[0])
        line = int(flines[np.searchsorted(np.cumsum(fc), k, side="right")])
        r = int(raw[k])
        if r == 0:
            problem = "face index 0 is invalid (OBJ indices start at 1)"
        else:
            problem = f"face refers to vertex {r}, but only {int(before[k])} vertices precede it"
        raise err(source, f"line {line}: {problem}")
    return coords, idx, fc, flines


def read(blocks: Iterable[bytes], source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parse OBJ text given as blocks of whole lines; the vertex and face limits are checked
    after every block, so a huge file is refused once its accepted part passes them."""
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    nv = ntri = line0 = 0
    for data in blocks:
        part = _obj_block(data, source, line0, nv)
        line0 += data.count(b"\n")
        nv += part[0].shape[0]
        ntri += int((part[2] - 2).sum())
        if nv > limits.MAX_VERTICES:
            raise err(
                source, f"too many vertices (more than {limits.MAX_VERTICES} by line {line0})"
            )
        if ntri > limits.MAX_FACES:
            raise err(
                source,
                f"too many faces (at least {ntri} triangles by line {line0}; "
                f"the limit is {limits.MAX_FACES})",
            )
        parts.append(part)
    if nv == 0:
        if not any(p[2].size for p in parts):
            raise err(source, "the file has no vertices or faces")
        raise err(source, "the file has no vertices ('v' lines)")
    coords = np.concatenate([p[0] for p in parts])
    idx = np.concatenate([p[1] for p in parts])
    fc = np.concatenate([p[2] for p in parts])
    if fc.size == 0:
        raise err(source, "the file has no faces ('f' lines)")
    bad = np.flatnonzero(idx >= nv)
    if bad.size:
        k = int(bad[0])
        flines = np.concatenate([p[3] for p in parts])
        line = int(flines[np.searchsorted(np.cumsum(fc), k, side="right")])
        raise err(
            source, f"line {line}: face refers to vertex {int(idx[k]) + 1}, "
            f"but the file has {nv} vertices"
        )
    return coords, idx, fc


def to_bytes(v: np.ndarray, f: np.ndarray, colors: np.ndarray | None) -> bytes:
    if colors is None:
        vtext = ("v %.17g %.17g %.17g\n" * v.shape[0]) % tuple(v.ravel())
    else:
        rows = np.concatenate([v, colors[:, :3] / 255.0], axis=1)
        vtext = ("v %.17g %.17g %.17g %.6g %.6g %.6g\n" * v.shape[0]) % tuple(rows.ravel())
    ftext = ("f %d %d %d\n" * f.shape[0]) % tuple((f + 1).ravel())
    return ("# written by marble\n" + vtext + ftext).encode("ascii")
