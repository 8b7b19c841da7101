"""STL: binary (its size must match its triangle count) and ascii; written as binary."""

from __future__ import annotations

import re
from collections.abc import Iterable
from typing import BinaryIO

import numpy as np

from marble_core import meshutil
from marble_core.mesh_io import limits
from marble_core.mesh_io.base import describe, err, read_all
from marble_core.mesh_io.text import text_blocks, to_numbers

_STL_VERTEX = re.compile(rb"vertex\s+(\S+)\s+(\S+)\s+(\S+)")
_STL_LOOP = re.compile(rb"outer\s+loop")
_STL_DTYPE = np.dtype([("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def read(fh: BinaryIO, size: int, source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        head = fh.read(min(size, 1 << 16))
    except OSError as exc:
        raise err(source, f"cannot read file ({exc.strerror or exc})") from None
    n = int(np.frombuffer(head, dtype="<u4", count=1, offset=80)[0]) if size >= 84 else -1
    if n >= 0 and 84 + 50 * n == size:
        return _stl_binary(head, fh, size, n, source)
    if head.lstrip()[:5].lower() == b"solid":
        v = _stl_ascii(text_blocks(fh, source, head), source)
        if v is not None:
            return _stl_finish(v, source)
        if n < 0:
            raise err(source, "the file has no faces (no ASCII facets)")
    if n >= 0:
        what = "is truncated" if size < 84 + 50 * n else "does not match its size"
        raise err(
            source,
            f"binary STL {what}: the header announces {n} triangles "
            f"({84 + 50 * n} bytes) but the file has {size} bytes",
        )
    raise err(source, f"not an STL file (only {size} bytes, no ASCII facets)")


def _stl_ascii(blocks: Iterable[bytes], source: str) -> np.ndarray | None:
    """Corner coordinates of ASCII STL text (blocks of whole lines); None without facets.

    The face limit is checked after every block, so memory stays in proportion to the
    accepted triangles, not to the file.
    """
    parts: list[np.ndarray] = []
    nvert = loops = 0
    line0 = 0
    for data in blocks:
        found = _STL_VERTEX.findall(data)
        loops += len(_STL_LOOP.findall(data))
        line0 += data.count(b"\n")
        if found:
            parts.append(to_numbers(np.array(found, dtype=object).ravel(), np.float64, source,
                                     "vertex coordinate").reshape(-1, 3))
            nvert += len(found)
            if nvert // 3 > limits.MAX_FACES:
                raise err(
                    source,
                    f"too many faces (at least {nvert // 3} by line {line0}; "
                    f"the limit is {limits.MAX_FACES})",
                )
    if not parts:
        return None
    if nvert != 3 * loops:
        raise err(source, "ASCII STL facets must have exactly 3 vertices each")
    return np.concatenate(parts)


def _stl_binary(
    head: bytes, fh: BinaryIO, size: int, n: int, source: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if n == 0:
        raise err(source, "the file has no faces")
    if n > limits.MAX_FACES:
        raise err(source, f"too many faces ({n}; the limit is {limits.MAX_FACES})")
    data = head + read_all(fh, size - len(head), source)
    tri = np.frombuffer(data, dtype=_STL_DTYPE, count=n, offset=84)
    return _stl_finish(tri["v"].reshape(-1, 3).astype(np.float64), source)


def _stl_finish(v: np.ndarray, source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if v.shape[0] == 0:
        raise err(source, "the file has no faces")
    if v.shape[0] // 3 > limits.MAX_FACES:
        raise err(source, f"too many faces ({v.shape[0] // 3}; the limit is {limits.MAX_FACES})")
    finite = np.isfinite(v).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        bad = v[i][~np.isfinite(v[i])][0]
        raise err(
            source,
            f"coordinates must be finite (triangle {i // 3} vertex {i % 3} has "
            f"{describe(bad)})",
        )
    m = v.shape[0] // 3
    return v, np.arange(3 * m, dtype=np.int64), np.full(m, 3, dtype=np.int64)


def to_bytes(v: np.ndarray, f: np.ndarray) -> bytes:
    tri = np.zeros(f.shape[0], dtype=_STL_DTYPE)
    tri["n"] = meshutil.face_normals(v, f)
    tri["v"] = v[f]
    header = b"binary STL written by marble".ljust(80, b" ")
    return header + np.uint32(f.shape[0]).tobytes() + tri.tobytes()
