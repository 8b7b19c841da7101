"""PLY: ascii and binary (little and big endian) with any element layout; every row count of
the header is checked against the bytes that follow before anything is allocated. Written
as binary little endian with float64 coordinates and optional uchar colours."""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from typing import BinaryIO, Literal

import numpy as np

from marble_core.mesh_io import limits
from marble_core.mesh_io.base import MeshError, describe, err, read_all
from marble_core.mesh_io.text import csr_positions, line_tokens, text_blocks, to_numbers

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


@dataclass
class _PlyProp:
    name: str
    dtype: np.dtype  # scalar type, or list item type
    count_dtype: np.dtype | None = None  # set for list properties


@dataclass
class _PlyElement:
    name: str
    count: int
    props: list[_PlyProp]


_PLY_END = re.compile(rb"\nend_header[ \t]*\r?\n")


def _ply_header(data: bytes, source: str) -> tuple[str, list[_PlyElement], int]:
    if not re.match(rb"ply[ \t]*\r?\n", data):
        raise err(source, "not a PLY file (it must start with 'ply')")
    m = _PLY_END.search(data[: 1 << 20])
    if not m:
        raise err(source, "PLY header has no 'end_header' line")
    lines = data[: m.start()].decode("ascii", "replace").splitlines()[1:]
    fmt = None
    elements: list[_PlyElement] = []
    for ln in lines:  # header lines, not mesh data
        parts = ln.split()
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        try:
            if parts[0] == "format":
                fmt = parts[1]
                if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
                    raise err(source, f"unsupported PLY format {fmt!r}")
            elif parts[0] == "element":
                count = int(parts[2])
                if count < 0:
                    raise ValueError
                elements.append(_PlyElement(parts[1], count, []))
            elif parts[0] == "property":
                if not elements:
                    raise ValueError
                if parts[1] == "list":
                    ct, it = np.dtype(_PLY_TYPES[parts[2]]), np.dtype(_PLY_TYPES[parts[3]])
                    if ct.kind not in "iu" or it.kind not in "iu":
                        raise err(source, f"PLY list {parts[4]!r} must have integer types")
                    elements[-1].props.append(_PlyProp(parts[4], it, ct))
                else:
                    elements[-1].props.append(_PlyProp(parts[2], np.dtype(_PLY_TYPES[parts[1]])))
            else:
                raise ValueError
        except (IndexError, KeyError, ValueError) as exc:
            if isinstance(exc, MeshError):
                raise
            raise err(source, f"bad PLY header line {ln.strip()[:60]!r}") from None
    if fmt is None:
        raise err(source, "PLY header has no 'format' line")
    return fmt, elements, m.end()


def _gather(buf: np.ndarray, pos: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Read one value of ``dtype`` at each (unaligned) byte position."""
    size = dtype.itemsize
    raw = np.empty((pos.size, size), dtype=np.uint8)
    for j in range(size):  # bytes of one value, not a loop over the data
        raw[:, j] = buf[pos + j]
    return raw.view(dtype).ravel()


def chain(step: np.ndarray, valid: np.ndarray, n: int) -> np.ndarray | None:
    """Positions ``0, step[0], step[step[0]], ...`` (n of them) by pointer doubling.

    ``step`` has a sentinel last entry pointing to itself; None if the chain leaves the
    valid positions before n steps.
    """
    pos = np.zeros(1, dtype=np.int64)
    jump = step
    while pos.size < n:
        pos = np.concatenate([pos, jump[pos]])
        jump = jump[jump]
    pos = pos[:n]
    return pos if bool(valid[pos].all()) else None


def _ply_binary_rows(
    buf: np.ndarray, start: int, el: _PlyElement, endian: Literal["<", ">"]
) -> tuple[np.ndarray, int] | None:
    """Row start positions (absolute) of a binary element with list properties, and its end."""
    n = el.count
    if n == 0:
        return np.empty(0, np.int64), start
    size = buf.size

    def walk(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = p.copy()
        ok = np.ones(p.size, dtype=bool)
        for pr in el.props:
            if pr.count_dtype is None:
                q = q + pr.dtype.itemsize
                continue
            cs = pr.count_dtype.itemsize
            ok &= q + cs <= size
            cnt = _gather(buf, np.where(ok, q, 0), pr.count_dtype.newbyteorder(endian))
            cnt = cnt.astype(np.int64)
            ok &= cnt >= 0
            q = q + cs + np.where(ok, cnt, 0) * pr.dtype.itemsize
        return q, ok & (q <= size)

    end1, ok1 = walk(np.array([start], dtype=np.int64))
    if not ok1[0]:
        return None
    rowsize = int(end1[0]) - start
    if start + n * rowsize <= size:  # fast path: all rows like the first one
        rows = start + np.arange(n, dtype=np.int64) * rowsize
        ends, ok = walk(rows)
        if ok.all() and np.array_equal(ends, rows + rowsize):
            return rows, start + n * rowsize
    # rows of different sizes: the row that would start at every byte, then pointer doubling
    rel = size - start
    step = np.empty(rel + 1, dtype=np.int32 if rel < 2**31 - 1 else np.int64)
    valid = np.zeros(rel + 1, dtype=bool)
    for a in range(0, rel, limits.WALK_CHUNK):  # chunks keep the walk's int64 temporaries small
        b = min(a + limits.WALK_CHUNK, rel)
        q, ok = walk(np.arange(start + a, start + b, dtype=np.int64))
        step[a:b] = np.where(ok, q - start, rel)
        valid[a:b] = ok
    step[rel] = rel
    chained = chain(step, valid, n)
    if chained is None:
        return None
    return chained + start, int(step[chained[-1]]) + start


def read(fh: BinaryIO, size: int, source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    head, limit = b"", min(size, 1 << 20)
    try:  # the header (at most 1 MB), a block at a time: an ASCII body is parsed in blocks
        while len(head) < limit and not _PLY_END.search(head):
            chunk = fh.read(min(limits.TEXT_BLOCK, limit - len(head)))
            if not chunk:
                break
            head += chunk
    except OSError as exc:
        raise err(source, f"cannot read file ({exc.strerror or exc})") from None
    fmt, elements, body = _ply_header(head, source)
    names = [e.name for e in elements]
    if "vertex" not in names:
        raise err(source, "PLY file has no 'vertex' element")
    if "face" not in names:
        raise err(source, "the file has no faces (no 'face' element)")
    vel = elements[names.index("vertex")]
    fel = elements[names.index("face")]
    pnames = [p.name for p in vel.props]
    for c in "xyz":
        if c not in pnames or vel.props[pnames.index(c)].count_dtype is not None:
            raise err(source, f"PLY vertex element needs a scalar property {c!r}")
    fprops = {p.name: p for p in fel.props}
    fp = fprops.get("vertex_indices") or fprops.get("vertex_index")
    if fp is None or fp.count_dtype is None:
        raise err(source, "PLY face element needs a list property 'vertex_indices'")
    if vel.count > limits.MAX_VERTICES:
        raise err(source, f"too many vertices ({vel.count}; the limit is {limits.MAX_VERTICES})")
    if fel.count > limits.MAX_FACES:
        raise err(source, f"too many faces ({fel.count}; the limit is {limits.MAX_FACES})")
    if fel.count == 0:
        raise err(source, "the file has no faces")
    _ply_check_sizes(elements, fmt, size - body, source)
    if fmt == "ascii":
        blocks = text_blocks(fh, source, head[body:])
        v, flat, counts = _ply_ascii(blocks, elements, vel, fel, fp, source)
    else:
        data = head + read_all(fh, size - len(head), source)
        v, flat, counts = _ply_binary(data, body, fmt, elements, vel, fel, fp, source)
    finite = np.isfinite(v).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        bad = v[i][~np.isfinite(v[i])][0]
        raise err(source, f"coordinates must be finite (vertex {i} has {describe(bad)})")
    return v, flat, counts


def _ply_check_sizes(elements: list[_PlyElement], fmt: str, avail: int, source: str) -> None:
    """Refuse element counts the data after the header cannot hold, before any allocation.

    A binary row takes at least its scalars and its lists' count fields; an ASCII row at least
    one character and one separator (or the line end) per value.
    """
    need = 0
    for el in elements:  # a handful of header elements
        if el.count and not el.props:
            raise err(source, f"PLY element {el.name[:30]!r} has {el.count} rows but no "
                               "properties")
        if fmt == "ascii":
            row = 2 * len(el.props)
        else:
            row = sum((p.count_dtype or p.dtype).itemsize for p in el.props)
        need += el.count * row
        if need > avail + (fmt == "ascii"):  # the last ASCII line may lack its newline
            raise err(
                source,
                f"PLY data is truncated: the header promises {el.count} rows of element "
                f"{el.name[:30]!r} (at least {row} bytes each, {need} bytes up to its end), "
                f"but only {avail} bytes follow the header",
            )


def _ply_ascii(
    blocks: Iterable[bytes],
    elements: list[_PlyElement],
    vel: _PlyElement,
    fel: _PlyElement,
    fp: _PlyProp,
    source: str,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parse ASCII PLY data given as blocks of whole lines: one row per non-blank line."""
    vparts: list[np.ndarray] = []
    fparts: list[tuple[np.ndarray, np.ndarray]] = []
    cur, done, total = 0, 0, 0  # element index, its rows read so far, all rows read
    for data in blocks:
        tok, starts, counts, _ = line_tokens(data)
        line = 0
        while line < starts.size:  # once per element that has rows in this block
            while cur < len(elements) and done == elements[cur].count:
                cur, done = cur + 1, 0
            if cur == len(elements):
                raise err(
                    source,
                    f"PLY data has more lines than the header's element counts ({total})",
                )
            el = elements[cur]
            k = min(el.count - done, starts.size - line)
            if el is vel or el is fel:
                rs = starts[line:line + k]
                vpart, fpart = _ply_ascii_rows(tok, rs, rs + counts[line:line + k], el, vel,
                                               fp, source)
                if vpart is not None:
                    vparts.append(vpart)
                if fpart is not None:
                    fparts.append(fpart)
            line += k
            done += k
            total += k
    while cur < len(elements) and done == elements[cur].count:
        cur, done = cur + 1, 0
    if cur < len(elements):
        el = elements[cur]
        raise err(
            source,
            f"PLY data is truncated: element {el.name!r} needs {el.count} lines, "
            f"only {done} remain",
        )
    if not vparts or not fparts:
        raise err(source, "PLY vertex or face data is missing")
    v = np.concatenate(vparts)
    flat = np.concatenate([f for f, _ in fparts])
    return v, flat, np.concatenate([c for _, c in fparts])


def _ply_ascii_rows(
    tok: np.ndarray,
    rs: np.ndarray,
    re_: np.ndarray,
    el: _PlyElement,
    vel: _PlyElement,
    fp: _PlyProp,
    source: str,
) -> tuple[np.ndarray | None, tuple[np.ndarray, np.ndarray] | None]:
    """Vertex coordinates or face lists of some ASCII rows (token ranges ``rs``..``re_``)."""
    v = face = None
    q = rs.copy()
    for pr in el.props:  # a handful of properties; rows are handled vectorised
        if np.any(q >= re_):
            raise err(source, f"PLY element {el.name!r} has a row with too few values")
        if pr.count_dtype is None:
            if el is vel and pr.name in "xyz" and len(pr.name) == 1:
                col = to_numbers(tok[q], np.float64, source, "vertex coordinate")
                v = np.zeros((rs.size, 3)) if v is None else v
                v[:, "xyz".index(pr.name)] = col
            q = q + 1
            continue
        cnt = to_numbers(tok[q], np.int64, source, f"{el.name} list length")
        if np.any(cnt < 0) or np.any(q + 1 + cnt > re_):
            raise err(source, f"PLY element {el.name!r} has a row with too few values")
        if pr is fp:
            flat = to_numbers(tok[csr_positions(q + 1, cnt)], np.int64, source, "face index")
            face = (flat, cnt)
        q = q + 1 + cnt
    if np.any(q < re_):  # a value the header does not declare: the rows are misread
        raise err(source, f"PLY element {el.name!r} has a row with more values than its "
                  "properties")
    return v, face


def _ply_binary(
    data: bytes,
    body: int,
    fmt: str,
    elements: list[_PlyElement],
    vel: _PlyElement,
    fel: _PlyElement,
    fp: _PlyProp,
    source: str,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    endian: Literal["<", ">"] = "<" if fmt == "binary_little_endian" else ">"
    buf = np.frombuffer(data, dtype=np.uint8)
    pos = body
    v = flat = fcounts = None
    for el in elements:  # a handful of elements; rows are handled vectorised
        if all(p.count_dtype is None for p in el.props):
            dt = np.dtype([(f"p{i}", p.dtype.newbyteorder(endian)) for i, p in
                           enumerate(el.props)])
            need = el.count * dt.itemsize
            if pos + need > len(data):
                raise err(
                    source,
                    f"PLY data is truncated: element {el.name!r} needs {need} bytes, "
                    f"only {len(data) - pos} remain",
                )
            rows = np.frombuffer(data, dtype=dt, count=el.count, offset=pos)
            if el is vel:
                cols = [f"p{[p.name for p in el.props].index(c)}" for c in "xyz"]
                v = np.stack([rows[c].astype(np.float64) for c in cols], axis=1)
            pos += need
            continue
        found = _ply_binary_rows(buf, pos, el, endian)
        if found is None:
            raise err(
                source, f"PLY data is truncated or corrupt in element {el.name!r}"
            )
        starts, pos = found
        q = starts
        for pr in el.props:
            if pr.count_dtype is None:
                if el is vel and pr.name in ("x", "y", "z"):
                    col = _gather(buf, q, pr.dtype.newbyteorder(endian)).astype(np.float64)
                    v = np.zeros((el.count, 3)) if v is None else v
                    v[:, "xyz".index(pr.name)] = col
                q = q + pr.dtype.itemsize
                continue
            cnt = _gather(buf, q, pr.count_dtype.newbyteorder(endian)).astype(np.int64)
            items = q + pr.count_dtype.itemsize
            if pr is fp:
                isz = pr.dtype.itemsize
                first = np.cumsum(cnt) - cnt
                k = np.arange(int(cnt.sum()), dtype=np.int64) - np.repeat(first, cnt)
                ipos = np.repeat(items, cnt) + k * isz
                flat = _gather(buf, ipos, pr.dtype.newbyteorder(endian)).astype(np.int64)
                fcounts = cnt
            q = items + cnt * pr.dtype.itemsize
    if pos != len(data):
        raise err(
            source,
            f"PLY data has {len(data) - pos} bytes after the last element's rows (the "
            f"header's counts cover {pos - body} of the {len(data) - body} data bytes)",
        )
    if v is None or flat is None or fcounts is None:
        raise err(source, "PLY vertex or face data is missing")
    return v, flat, fcounts


def to_bytes(v: np.ndarray, f: np.ndarray, colors: np.ndarray | None) -> bytes:
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    header = [
        "ply", "format binary_little_endian 1.0", "comment written by marble",
        f"element vertex {v.shape[0]}",
        "property double x", "property double y", "property double z",
    ]  # fmt: skip
    if colors is not None:
        names = ["red", "green", "blue", "alpha"][: colors.shape[1]]
        fields += [(c, "u1") for c in names]
        header += [f"property uchar {c}" for c in names]
    header += [f"element face {f.shape[0]}", "property list uchar int vertex_indices",
               "end_header"]
    vert = np.empty(v.shape[0], dtype=fields)
    for i, c in enumerate("xyz"):
        vert[c] = v[:, i]
    if colors is not None:
        for i, c in enumerate(["red", "green", "blue", "alpha"][: colors.shape[1]]):
            vert[c] = colors[:, i]
    face = np.empty(f.shape[0], dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"] = 3
    face["i"] = f
    return ("\n".join(header) + "\n").encode("ascii") + vert.tobytes() + face.tobytes()
