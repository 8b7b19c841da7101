"""Robust triangle-mesh reading and atomic writing.

Readers (``read_mesh``): OBJ, PLY (ascii, binary little/big endian), STL (ascii, binary) and
legacy VTK polydata are parsed here with numpy; VTP goes through VTK's XML reader after its
header counts have been checked; GLB (binary glTF, from Blender) goes through trimesh's reader
and is validated as the others. Every problem becomes a one-line :class:`MeshError` that
starts with the file name; face indices are checked in numpy before any VTK object sees them
(VTK crashes on out-of-range indices). Writers (``write_mesh``) validate the arrays first and
replace the target atomically.

Hostile files: a path must be a regular file (checked with ``stat`` before it is opened, so a
FIFO never blocks); counts must match the data (binary STL size, VTP array lengths, PLY rows);
every count a header promises is checked against the bytes that follow before anything is
allocated; text formats (OBJ, ASCII STL, ASCII PLY) are parsed in blocks of about
``_TEXT_BLOCK`` bytes with the limits checked after each, so memory follows the accepted mesh
rather than the file.
"""

from __future__ import annotations

import contextlib
import os
import re
import stat
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Literal

import numpy as np

from marble_core import meshutil
from marble_core.fileutil import OutputRefused, atomic_path
from marble_core.text import one_line

__all__ = [
    "MAX_FACES",
    "MAX_FILE_BYTES",
    "MAX_VERTICES",
    "MeshError",
    "READ_SUFFIXES",
    "TriMesh",
    "WRITE_SUFFIXES",
    "check_regular_file",
    "mesh_path_problem",
    "read_mesh",
    "read_vtp_arrays",
    "validate_mesh_arrays",
    "write_mesh",
]

MAX_FACES = 5_000_000
MAX_VERTICES = 3 * MAX_FACES
MAX_FILE_BYTES = 2 * 1024**3
READ_SUFFIXES = (".obj", ".ply", ".stl", ".vtp", ".vtk", ".glb")
WRITE_SUFFIXES = (".vtp", ".ply", ".obj", ".stl", ".glb")
_MAX_COMPONENTS = 256
_TEXT_BLOCK = 1 << 20  # bytes of text parsed at a time
_MAX_TEXT_LINE = 1 << 24
_WALK_CHUNK = 1 << 20  # byte positions walked at a time in binary PLY rows of mixed sizes


class MeshError(ValueError):
    """A mesh file or mesh arrays cannot be used; the message is one line naming the source."""

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(str(message).split()))


@dataclass(eq=False)
class TriMesh:
    """Validated triangle mesh: ``vertices`` (N, 3) float64, ``faces`` (M, 3) int64."""

    vertices: np.ndarray
    faces: np.ndarray

    @property
    def closed(self) -> bool:
        """Every edge has exactly two incident faces."""
        return meshutil.is_closed(self.faces)

    @property
    def volume(self) -> float | None:
        """Signed enclosed volume, or None when the mesh is open or inconsistently oriented."""
        if not self.closed or not meshutil.is_manifold_oriented(self.faces, check_vertices=False):
            return None
        return meshutil.signed_volume(self.vertices, self.faces)

    @property
    def area(self) -> float:
        """Total surface area."""
        return meshutil.surface_area(self.vertices, self.faces)


def _display_name(path: str | os.PathLike[str]) -> str:
    name = Path(path).name or str(path)
    return "".join(c if c.isprintable() else "?" for c in name)


def _err(source: str, problem: str) -> MeshError:
    return MeshError(f"{source}: {problem}")


def _describe(x: float) -> str:
    return "nan" if np.isnan(x) else ("inf" if x > 0 else "-inf")


def _validate(
    vertices: Any, faces: Any, *, source: str, where: str = "the mesh has"
) -> TriMesh:
    try:
        v = np.asarray(vertices)
        f = np.asarray(faces)
    except (ValueError, TypeError) as exc:
        raise _err(source, f"vertices and faces must be numeric arrays ({exc})") from None
    if v.dtype.kind not in "fiu":
        raise _err(source, f"vertices must be real numbers, got dtype {v.dtype}")
    if v.ndim != 2 or v.shape[1] != 3:
        raise _err(source, f"vertices must have shape (N, 3), got {v.shape}")
    if v.shape[0] == 0:
        raise _err(source, "the mesh has no vertices")
    if v.shape[0] > MAX_VERTICES:
        raise _err(source, f"too many vertices ({v.shape[0]}; the limit is {MAX_VERTICES})")
    v = np.ascontiguousarray(v, dtype=np.float64)
    finite = np.isfinite(v)
    if not finite.all():
        i = int(np.flatnonzero(~finite.all(axis=1))[0])
        bad = v[i][~finite[i]][0]
        raise _err(source, f"coordinates must be finite (vertex {i} has {_describe(bad)})")
    if f.dtype.kind not in "iu":
        raise _err(source, f"faces must be integer vertex indices, got dtype {f.dtype}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise _err(source, f"faces must have shape (M, 3), got {f.shape}")
    if f.shape[0] == 0:
        raise _err(source, "the mesh has no faces")
    if f.shape[0] > MAX_FACES:
        raise _err(source, f"too many faces ({f.shape[0]}; the limit is {MAX_FACES})")
    n = v.shape[0]
    bad_rows = ((f < 0) | (f >= n)).any(axis=1)
    if bad_rows.any():
        i = int(np.flatnonzero(bad_rows)[0])
        row = f[i]
        j = int(row[(row < 0) | (row >= n)][0])
        raise _err(source, f"face {i} refers to vertex {j}, but {where} {n} vertices")
    return TriMesh(v, np.ascontiguousarray(f, dtype=np.int64))


def validate_mesh_arrays(vertices: Any, faces: Any, *, source: str) -> TriMesh:
    """Check mesh arrays and return them as a :class:`TriMesh` (float64 / int64 copies).

    Parameters
    ----------
    vertices : array_like, (N, 3) real, finite, N >= 1
    faces : array_like, (M, 3) integer indices in ``[0, N)``, 1 <= M <= MAX_FACES
    source : str
        Name used at the start of the error message (a file name).

    Raises
    ------
    MeshError
        Naming ``source`` and the first problem found.
    """
    return _validate(vertices, faces, source=source)


# ---------------------------------------------------------------------------------------------
# shared parsing helpers

_WS_TABLE = bytes.maketrans(b"\t\r\f\v", b"    ")
_WS_BYTES = np.zeros(256, dtype=bool)
_WS_BYTES[list(b" \t\n\r\f\v")] = True


def _line_tokens(data: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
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


def _csr_positions(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Flat positions ``starts[i] + 0 .. counts[i]-1`` for every row, concatenated."""
    total = int(counts.sum())
    first = np.cumsum(counts) - counts
    return np.repeat(starts - first, counts) + np.arange(total, dtype=np.int64)


def _to_numbers(tokens: np.ndarray, dtype: type, source: str, what: str) -> np.ndarray:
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
            raise _err(source, f"{what}: {shown!r} is not a valid number") from None
    raise _err(source, f"{what}: numbers out of range")


def _check_polygons(
    nverts: int, flat: np.ndarray, counts: np.ndarray, source: str, what: str = "face"
) -> None:
    """Polygon sizes >= 3, indices in range, triangle count within MAX_FACES."""
    if counts.size == 0:
        raise _err(source, "the file has no faces")
    small = np.flatnonzero(counts < 3)
    if small.size:
        i = int(small[0])
        raise _err(
            source, f"{what} {i} has {int(counts[i])} vertices; a face needs at least 3"
        )
    ntri = int((counts - 2).sum())
    if ntri > MAX_FACES:
        raise _err(source, f"too many faces ({ntri} triangles; the limit is {MAX_FACES})")
    bad = np.flatnonzero((flat < 0) | (flat >= nverts))
    if bad.size:
        k = int(bad[0])
        poly = int(np.searchsorted(np.cumsum(counts), k, side="right"))
        raise _err(
            source,
            f"{what} {poly} refers to vertex {int(flat[k])}, but the file has {nverts} vertices",
        )


def _polygons_to_triangles(
    flat: np.ndarray, counts: np.ndarray, *, strips: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    tri, origin = meshutil.expand_polygons(counts, strips=strips)
    return flat[tri].reshape(-1, 3), origin


# ---------------------------------------------------------------------------------------------
# OBJ

_OBJ_COMMENT = re.compile(rb"#[^\n]*")
_OBJ_SLASH = re.compile(rb"(?<=[^\s/])/[^\s]*")
_OBJ_SLASH_FAST = re.compile(rb"/\S*")  # the same where no token starts with '/'


def _text_blocks(fh: BinaryIO, source: str, head: bytes = b"") -> Iterator[bytes]:
    """``head`` and the rest of a text file in blocks of whole lines, each of about
    ``_TEXT_BLOCK`` bytes (or one longer line).

    Parsing block by block keeps the parser's temporary token arrays (several times the text
    they come from) to one block instead of the whole file.
    """
    def read() -> bytes:
        try:
            return fh.read(block)
        except OSError as exc:
            raise _err(source, f"cannot read file ({exc.strerror or exc})") from None

    buf, eof, block = head, False, _TEXT_BLOCK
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
            if len(buf) > _MAX_TEXT_LINE:
                raise _err(source, f"a line is longer than {_MAX_TEXT_LINE} bytes")
            chunk = read()
            eof = not chunk
            buf += chunk
            continue
        cut = cut or len(buf)
        if cut > _MAX_TEXT_LINE and buf.rfind(b"\n", 0, cut - 1) < 0:
            raise _err(source, f"a line is longer than {_MAX_TEXT_LINE} bytes")
        yield buf[:cut]
        buf = buf[cut:]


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
    keep = (((c0 == ord("v")) | (c0 == ord("f"))) & _WS_BYTES[c1]) | (_WS_BYTES[c0] & (c0 != 10))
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
    tok, starts, counts, lineno = _line_tokens(text)
    lineno = kept[lineno - 1] + line0
    kw = tok[starts]
    is_v = kw == b"v"
    is_f = kw == b"f"
    short = np.flatnonzero(is_v & (counts < 4))
    if short.size:
        raise _err(source, f"line {int(lineno[short[0]])}: a vertex needs 3 coordinates")
    vs = starts[is_v]
    coords = _to_numbers(tok[vs[:, None] + np.arange(1, 4)].ravel(), np.float64, source,
                         "vertex coordinate").reshape(-1, 3)
    finite = np.isfinite(coords).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        bad = coords[i][~np.isfinite(coords[i])][0]
        raise _err(
            source,
            f"coordinates must be finite (vertex {nv0 + i + 1} on line "
            f"{int(lineno[is_v][i])} has {_describe(bad)})",
        )
    fc = counts[is_f] - 1
    flines = lineno[is_f]
    small = np.flatnonzero(fc < 3)
    if small.size:
        i = int(small[0])
        raise _err(
            source, f"line {int(flines[i])}: a face needs at least 3 vertices, found {fc[i]}"
        )
    raw = _to_numbers(tok[_csr_positions(starts[is_f] + 1, fc)], np.int64, source, "face index")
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
        raise _err(source, f"line {line}: {problem}")
    return coords, idx, fc, flines


def _parse_obj(blocks: Iterable[bytes], source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parse OBJ text given as blocks of whole lines; the vertex and face limits are checked
    after every block, so a huge file is refused once its accepted part passes them."""
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    nv = ntri = line0 = 0
    for data in blocks:
        part = _obj_block(data, source, line0, nv)
        line0 += data.count(b"\n")
        nv += part[0].shape[0]
        ntri += int((part[2] - 2).sum())
        if nv > MAX_VERTICES:
            raise _err(
                source, f"too many vertices (more than {MAX_VERTICES} by line {line0})"
            )
        if ntri > MAX_FACES:
            raise _err(
                source,
                f"too many faces (at least {ntri} triangles by line {line0}; "
                f"the limit is {MAX_FACES})",
            )
        parts.append(part)
    if nv == 0:
        if not any(p[2].size for p in parts):
            raise _err(source, "the file has no vertices or faces")
        raise _err(source, "the file has no vertices ('v' lines)")
    coords = np.concatenate([p[0] for p in parts])
    idx = np.concatenate([p[1] for p in parts])
    fc = np.concatenate([p[2] for p in parts])
    if fc.size == 0:
        raise _err(source, "the file has no faces ('f' lines)")
    bad = np.flatnonzero(idx >= nv)
    if bad.size:
        k = int(bad[0])
        flines = np.concatenate([p[3] for p in parts])
        line = int(flines[np.searchsorted(np.cumsum(fc), k, side="right")])
        raise _err(
            source, f"line {line}: face refers to vertex {int(idx[k]) + 1}, "
            f"but the file has {nv} vertices"
        )
    return coords, idx, fc


# ---------------------------------------------------------------------------------------------
# PLY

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
        raise _err(source, "not a PLY file (it must start with 'ply')")
    m = _PLY_END.search(data[: 1 << 20])
    if not m:
        raise _err(source, "PLY header has no 'end_header' line")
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
                    raise _err(source, f"unsupported PLY format {fmt!r}")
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
                        raise _err(source, f"PLY list {parts[4]!r} must have integer types")
                    elements[-1].props.append(_PlyProp(parts[4], it, ct))
                else:
                    elements[-1].props.append(_PlyProp(parts[2], np.dtype(_PLY_TYPES[parts[1]])))
            else:
                raise ValueError
        except (IndexError, KeyError, ValueError) as exc:
            if isinstance(exc, MeshError):
                raise
            raise _err(source, f"bad PLY header line {ln.strip()[:60]!r}") from None
    if fmt is None:
        raise _err(source, "PLY header has no 'format' line")
    return fmt, elements, m.end()


def _gather(buf: np.ndarray, pos: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Read one value of ``dtype`` at each (unaligned) byte position."""
    size = dtype.itemsize
    raw = np.empty((pos.size, size), dtype=np.uint8)
    for j in range(size):  # bytes of one value, not a loop over the data
        raw[:, j] = buf[pos + j]
    return raw.view(dtype).ravel()


def _chain(step: np.ndarray, valid: np.ndarray, n: int) -> np.ndarray | None:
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
    for a in range(0, rel, _WALK_CHUNK):  # chunks keep the walk's int64 temporaries small
        b = min(a + _WALK_CHUNK, rel)
        q, ok = walk(np.arange(start + a, start + b, dtype=np.int64))
        step[a:b] = np.where(ok, q - start, rel)
        valid[a:b] = ok
    step[rel] = rel
    chained = _chain(step, valid, n)
    if chained is None:
        return None
    return chained + start, int(step[chained[-1]]) + start


def _parse_ply(fh: BinaryIO, size: int, source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    head, limit = b"", min(size, 1 << 20)
    try:  # the header (at most 1 MB), a block at a time: an ASCII body is parsed in blocks
        while len(head) < limit and not _PLY_END.search(head):
            chunk = fh.read(min(_TEXT_BLOCK, limit - len(head)))
            if not chunk:
                break
            head += chunk
    except OSError as exc:
        raise _err(source, f"cannot read file ({exc.strerror or exc})") from None
    fmt, elements, body = _ply_header(head, source)
    names = [e.name for e in elements]
    if "vertex" not in names:
        raise _err(source, "PLY file has no 'vertex' element")
    if "face" not in names:
        raise _err(source, "the file has no faces (no 'face' element)")
    vel = elements[names.index("vertex")]
    fel = elements[names.index("face")]
    pnames = [p.name for p in vel.props]
    for c in "xyz":
        if c not in pnames or vel.props[pnames.index(c)].count_dtype is not None:
            raise _err(source, f"PLY vertex element needs a scalar property {c!r}")
    fprops = {p.name: p for p in fel.props}
    fp = fprops.get("vertex_indices") or fprops.get("vertex_index")
    if fp is None or fp.count_dtype is None:
        raise _err(source, "PLY face element needs a list property 'vertex_indices'")
    if vel.count > MAX_VERTICES:
        raise _err(source, f"too many vertices ({vel.count}; the limit is {MAX_VERTICES})")
    if fel.count > MAX_FACES:
        raise _err(source, f"too many faces ({fel.count}; the limit is {MAX_FACES})")
    if fel.count == 0:
        raise _err(source, "the file has no faces")
    _ply_check_sizes(elements, fmt, size - body, source)
    if fmt == "ascii":
        blocks = _text_blocks(fh, source, head[body:])
        v, flat, counts = _ply_ascii(blocks, elements, vel, fel, fp, source)
    else:
        data = head + _read_all(fh, size - len(head), source)
        v, flat, counts = _ply_binary(data, body, fmt, elements, vel, fel, fp, source)
    finite = np.isfinite(v).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        bad = v[i][~np.isfinite(v[i])][0]
        raise _err(source, f"coordinates must be finite (vertex {i} has {_describe(bad)})")
    return v, flat, counts


def _ply_check_sizes(elements: list[_PlyElement], fmt: str, avail: int, source: str) -> None:
    """Refuse element counts the data after the header cannot hold, before any allocation.

    A binary row takes at least its scalars and its lists' count fields; an ASCII row at least
    one character and one separator (or the line end) per value.
    """
    need = 0
    for el in elements:  # a handful of header elements
        if el.count and not el.props:
            raise _err(source, f"PLY element {el.name[:30]!r} has {el.count} rows but no "
                               "properties")
        if fmt == "ascii":
            row = 2 * len(el.props)
        else:
            row = sum((p.count_dtype or p.dtype).itemsize for p in el.props)
        need += el.count * row
        if need > avail + (fmt == "ascii"):  # the last ASCII line may lack its newline
            raise _err(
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
        tok, starts, counts, _ = _line_tokens(data)
        line = 0
        while line < starts.size:  # once per element that has rows in this block
            while cur < len(elements) and done == elements[cur].count:
                cur, done = cur + 1, 0
            if cur == len(elements):
                raise _err(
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
        raise _err(
            source,
            f"PLY data is truncated: element {el.name!r} needs {el.count} lines, "
            f"only {done} remain",
        )
    if not vparts or not fparts:
        raise _err(source, "PLY vertex or face data is missing")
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
            raise _err(source, f"PLY element {el.name!r} has a row with too few values")
        if pr.count_dtype is None:
            if el is vel and pr.name in "xyz" and len(pr.name) == 1:
                col = _to_numbers(tok[q], np.float64, source, "vertex coordinate")
                v = np.zeros((rs.size, 3)) if v is None else v
                v[:, "xyz".index(pr.name)] = col
            q = q + 1
            continue
        cnt = _to_numbers(tok[q], np.int64, source, f"{el.name} list length")
        if np.any(cnt < 0) or np.any(q + 1 + cnt > re_):
            raise _err(source, f"PLY element {el.name!r} has a row with too few values")
        if pr is fp:
            flat = _to_numbers(tok[_csr_positions(q + 1, cnt)], np.int64, source, "face index")
            face = (flat, cnt)
        q = q + 1 + cnt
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
                raise _err(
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
            raise _err(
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
        raise _err(
            source,
            f"PLY data has {len(data) - pos} bytes after the last element's rows (the "
            f"header's counts cover {pos - body} of the {len(data) - body} data bytes)",
        )
    if v is None or flat is None or fcounts is None:
        raise _err(source, "PLY vertex or face data is missing")
    return v, flat, fcounts


# ---------------------------------------------------------------------------------------------
# STL

_STL_VERTEX = re.compile(rb"vertex\s+(\S+)\s+(\S+)\s+(\S+)")
_STL_LOOP = re.compile(rb"outer\s+loop")
_STL_DTYPE = np.dtype([("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def _parse_stl(fh: BinaryIO, size: int, source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        head = fh.read(min(size, 1 << 16))
    except OSError as exc:
        raise _err(source, f"cannot read file ({exc.strerror or exc})") from None
    n = int(np.frombuffer(head, dtype="<u4", count=1, offset=80)[0]) if size >= 84 else -1
    if n >= 0 and 84 + 50 * n == size:
        return _stl_binary(head, fh, size, n, source)
    if head.lstrip()[:5].lower() == b"solid":
        v = _stl_ascii(_text_blocks(fh, source, head), source)
        if v is not None:
            return _stl_finish(v, source)
        if n < 0:
            raise _err(source, "the file has no faces (no ASCII facets)")
    if n >= 0:
        what = "is truncated" if size < 84 + 50 * n else "does not match its size"
        raise _err(
            source,
            f"binary STL {what}: the header announces {n} triangles "
            f"({84 + 50 * n} bytes) but the file has {size} bytes",
        )
    raise _err(source, f"not an STL file (only {size} bytes, no ASCII facets)")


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
            parts.append(_to_numbers(np.array(found, dtype=object).ravel(), np.float64, source,
                                     "vertex coordinate").reshape(-1, 3))
            nvert += len(found)
            if nvert // 3 > MAX_FACES:
                raise _err(
                    source,
                    f"too many faces (at least {nvert // 3} by line {line0}; "
                    f"the limit is {MAX_FACES})",
                )
    if not parts:
        return None
    if nvert != 3 * loops:
        raise _err(source, "ASCII STL facets must have exactly 3 vertices each")
    return np.concatenate(parts)


def _stl_binary(
    head: bytes, fh: BinaryIO, size: int, n: int, source: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if n == 0:
        raise _err(source, "the file has no faces")
    if n > MAX_FACES:
        raise _err(source, f"too many faces ({n}; the limit is {MAX_FACES})")
    data = head + _read_all(fh, size - len(head), source)
    tri = np.frombuffer(data, dtype=_STL_DTYPE, count=n, offset=84)
    return _stl_finish(tri["v"].reshape(-1, 3).astype(np.float64), source)


def _stl_finish(v: np.ndarray, source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if v.shape[0] == 0:
        raise _err(source, "the file has no faces")
    if v.shape[0] // 3 > MAX_FACES:
        raise _err(source, f"too many faces ({v.shape[0] // 3}; the limit is {MAX_FACES})")
    finite = np.isfinite(v).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        bad = v[i][~np.isfinite(v[i])][0]
        raise _err(
            source,
            f"coordinates must be finite (triangle {i // 3} vertex {i % 3} has "
            f"{_describe(bad)})",
        )
    m = v.shape[0] // 3
    return v, np.arange(3 * m, dtype=np.int64), np.full(m, 3, dtype=np.int64)


# ---------------------------------------------------------------------------------------------
# legacy VTK (parsed here: VTK's own legacy reader reads out of bounds on bad cell sizes)

_VTK_TYPES = {
    "bit": None, "unsigned_char": "u1", "char": "i1", "unsigned_short": "u2", "short": "i2",
    "unsigned_int": "u4", "int": "i4", "unsigned_long": "u8", "long": "i8", "float": "f4",
    "double": "f8", "vtktypeint64": "i8", "vtktypeuint64": "u8", "vtktypeint32": "i4",
    "vtktypeuint32": "u4",
}  # fmt: skip


_SECTIONS = (
    "POINTS", "POLYGONS", "TRIANGLE_STRIPS", "VERTICES", "LINES", "POINT_DATA", "CELL_DATA",
    "FIELD", "METADATA",
)


class _LegacyCursor:
    """Sequential reader of a legacy VTK file: keyword lines and data blocks."""

    def __init__(self, data: bytes, source: str) -> None:
        self.data = data
        self.pos = 0
        self.source = source
        self.binary = False

    def line(self) -> str | None:
        """Next non-blank line, or None at the end."""
        while self.pos < len(self.data):
            end = self.data.find(b"\n", self.pos)
            end = len(self.data) if end < 0 else end
            text = self.data[self.pos:end].decode("latin-1").strip()
            self.pos = end + 1
            if text:
                return text
        return None

    def peek(self) -> str | None:
        pos = self.pos
        text = self.line()
        self.pos = pos
        return text

    def values(self, n: int, type_name: str, what: str) -> np.ndarray:
        code = _VTK_TYPES.get(type_name.lower())
        if code is None:
            raise _err(self.source, f"unsupported VTK data type {type_name!r} for {what}")
        if n < 0:
            raise _err(self.source, f"negative size for {what}")
        if self.binary:
            dt = np.dtype(">" + code)
            need = n * dt.itemsize
            if self.pos + need > len(self.data):
                raise _err(
                    self.source,
                    f"VTK data is truncated: {what} needs {need} bytes, only "
                    f"{len(self.data) - self.pos} remain",
                )
            out = np.frombuffer(self.data, dtype=dt, count=n, offset=self.pos)
            self.pos += need
            return out.astype(np.float64 if code[0] == "f" else np.int64)
        parts = self.data[self.pos:].split(None, n)
        if len(parts) < n:
            raise _err(
                self.source, f"VTK data is truncated: {what} needs {n} values, found {len(parts)}"
            )
        self.data = parts[n] if len(parts) > n else b""
        self.pos = 0
        kind = np.float64 if code[0] == "f" else np.int64
        return _to_numbers(np.array(parts[:n], dtype=object), kind, self.source, what)


def _legacy_cells(cur: _LegacyCursor, a: int, b: int, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """Connectivity and counts of one cell section (old ``n size`` or new offsets layout)."""
    src = cur.source
    nxt = cur.peek()
    if nxt is not None and nxt.split()[0].upper() == "OFFSETS":
        t_off = cur.line().split()  # type: ignore[union-attr]
        offsets = cur.values(a, t_off[1] if len(t_off) > 1 else "", f"{kind} offsets")
        t_conn = (cur.line() or "").split()
        if not t_conn or t_conn[0].upper() != "CONNECTIVITY":
            raise _err(src, f"{kind}: expected CONNECTIVITY after OFFSETS")
        conn = cur.values(b, t_conn[1] if len(t_conn) > 1 else "", f"{kind} connectivity")
        if a == 0:
            return conn[:0], conn[:0]
        if offsets[0] != 0 or offsets[-1] != b or np.any(np.diff(offsets) < 0):
            raise _err(src, f"{kind} offsets are inconsistent with the connectivity size")
        return conn, np.diff(offsets)
    if a > MAX_FACES or b > 64 * MAX_FACES:
        raise _err(src, f"too many {kind} ({a})")
    arr = cur.values(b, "int", kind)
    if a == 0:
        return arr[:0], arr[:0]
    # legacy layout: n, i1..in, n, ... ; follow the counts by pointer doubling
    step = np.append(np.arange(b, dtype=np.int64) + 1 + np.maximum(arr, 0), b)
    valid = np.append((arr >= 0) & (step[:-1] <= b), False)
    step = np.minimum(step, b)
    rows = _chain(step, valid, a)
    if rows is None or int(step[rows[-1]]) != b:
        raise _err(src, f"{kind}: cell sizes do not add up to the declared size {b}")
    counts = arr[rows]
    return arr[_csr_positions(rows + 1, counts)], counts


def _parse_vtk_legacy(data: bytes, source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cur = _LegacyCursor(data, source)
    first = cur.line() or ""
    if not re.match(r"#\s*vtk DataFile Version", first, re.IGNORECASE):
        raise _err(source, "not a legacy VTK file (missing '# vtk DataFile Version' line)")
    # title line (may be blank): read it raw
    end = data.find(b"\n", cur.pos)
    cur.pos = len(data) if end < 0 else end + 1
    mode = (cur.line() or "").upper()
    if mode not in ("ASCII", "BINARY"):
        raise _err(source, "legacy VTK file must say ASCII or BINARY on line 3")
    cur.binary = mode == "BINARY"
    ds = (cur.line() or "").split()
    if len(ds) < 2 or ds[0].upper() != "DATASET":
        raise _err(source, "legacy VTK file has no DATASET line")
    if ds[1].upper() != "POLYDATA":
        raise _err(source, f"only POLYDATA legacy VTK files are supported, not {ds[1]}")
    points = None
    polys: list[tuple[np.ndarray, np.ndarray, bool]] = []
    other_cells = 0
    prev = None  # the section before, for a message about data its counts leave over
    while True:  # one iteration per section keyword
        text = cur.line()
        if text is None:
            break
        parts = text.split()
        key = parts[0].upper()
        try:
            if key == "POINTS":
                n = int(parts[1])
                if n > MAX_VERTICES:
                    raise _err(source, f"too many vertices ({n}; the limit is {MAX_VERTICES})")
                points = cur.values(3 * n, parts[2], "POINTS").reshape(-1, 3)
            elif key in ("POLYGONS", "TRIANGLE_STRIPS", "VERTICES", "LINES"):
                a, b = int(parts[1]), int(parts[2])
                if a < 0 or b < 0:
                    raise ValueError
                conn, counts = _legacy_cells(cur, a, b, key)
                if key in ("POLYGONS", "TRIANGLE_STRIPS"):
                    polys.append((conn, counts, key == "TRIANGLE_STRIPS"))
                else:
                    other_cells += counts.size
            elif key == "METADATA":  # skip text lines up to the next section
                while (t := cur.peek()) is not None and t.split()[0].upper() not in _SECTIONS:
                    cur.line()
            elif key in ("POINT_DATA", "CELL_DATA", "FIELD"):
                break
            elif prev is not None and not parts[0][:1].isalpha():
                raise _err(
                    source,
                    f"legacy VTK {prev} section has more data than its counts declare "
                    f"(then {parts[0][:30]!r})",
                )
            else:
                raise _err(source, f"unexpected legacy VTK section {parts[0][:30]!r}")
            prev = key
        except (IndexError, ValueError) as exc:
            if isinstance(exc, MeshError):
                raise
            raise _err(source, f"bad legacy VTK line {text[:60]!r}") from None
    if points is None or points.shape[0] == 0:
        raise _err(source, "the file has no points")
    if not polys or all(c.size == 0 for _, c, _ in polys):
        extra = f" (only {other_cells} vertex/line cells)" if other_cells else ""
        raise _err(source, f"the file has no polygons{extra}")
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        bad = points[i][~np.isfinite(points[i])][0]
        raise _err(source, f"coordinates must be finite (vertex {i} has {_describe(bad)})")
    faces = []
    for conn, counts, strips in polys:  # at most two sections
        if counts.size == 0:
            continue
        what = "strip" if strips else "polygon"
        _check_polygons(points.shape[0], conn, counts, source, what)
        faces.append(_polygons_to_triangles(conn, counts, strips=strips)[0])
    tri = np.concatenate(faces)
    return points, tri.ravel(), np.full(tri.shape[0], 3, dtype=np.int64)


# ---------------------------------------------------------------------------------------------
# VTP (VTK XML reader, header counts checked first: huge counts make VTK abort)

_VTP_ATTR = re.compile(rb'\b(NumberOf\w+|header_type)\s*=\s*"([^"]*)"')


def _check_vtp_header(data: bytes, source: str) -> dict[bytes, int]:
    cut = data.find(b"<AppendedData")
    head = data if cut < 0 else data[:cut]
    if b"<VTKFile" not in head[:4096]:
        raise _err(source, "not a VTK XML file (no <VTKFile> element)")
    if not re.search(rb'<VTKFile[^>]*type\s*=\s*"PolyData"', head[:4096]):
        raise _err(source, "not a VTK XML PolyData file")
    totals: dict[bytes, int] = {}
    for key, value in _VTP_ATTR.findall(head):  # one per XML attribute, not per vertex
        if key == b"header_type":
            if value not in (b"UInt32", b"UInt64"):
                raise _err(source, f"unsupported header_type {value.decode('latin-1')!r}")
            continue
        if not value.isdigit() or len(value) > 12:
            raise _err(source, f"bad {key.decode()}={value[:20].decode('latin-1')!r}")
        if key == b"NumberOfComponents":  # per array: keep the largest
            totals[key] = max(totals.get(key, 0), int(value))
        else:  # per piece: add up
            totals[key] = totals.get(key, 0) + int(value)
    limits = {b"NumberOfPoints": MAX_VERTICES, b"NumberOfComponents": _MAX_COMPONENTS}
    for key, total in totals.items():
        limit = limits.get(key, MAX_FACES)
        if total > limit:
            raise _err(source, f"{key.decode()} is too large ({total}; the limit is {limit})")
    return _check_vtp_blocks(data, head, source)


def _xml_attrs(tag: bytes) -> dict[bytes, bytes]:
    return dict(re.findall(rb'(\w+)\s*=\s*"([^"]*)"', tag))


def _b64_prefix(text: bytes, n: int) -> bytes | None:
    """First ``n`` decoded bytes of base64 ``text`` (whitespace ignored), None if invalid."""
    import base64
    import binascii

    chars = re.sub(rb"\s+", b"", text[: 4 * ((n + 2) // 3) * 2 + 4096])[: 4 * ((n + 2) // 3)]
    try:
        out = base64.b64decode(chars + b"=" * (-len(chars) % 4))
    except (binascii.Error, ValueError):
        return None
    return out[:n] if len(out) >= n else None


_VTP_ITEM_BYTES = {
    b"Int8": 1, b"UInt8": 1, b"Int16": 2, b"UInt16": 2, b"Int32": 4, b"UInt32": 4,
    b"Int64": 8, b"UInt64": 8, b"Float32": 4, b"Float64": 8,
}  # fmt: skip
_VTP_CELLS = (b"Verts", b"Lines", b"Strips", b"Polys")
_VTP_TAG = re.compile(
    rb"<(/?)(Piece|Points|PointData|CellData|FieldData|Verts|Lines|Strips|Polys|DataArray)\b"
    rb"([^>]*)>"
)


def _count_tokens(data: bytes, start: int, end: int) -> int:
    """Number of whitespace-separated tokens in ``data[start:end]``, counted in chunks."""
    n = 0
    prev_ws = True
    step = 1 << 24
    for a in range(start, end, step):  # chunks of 16 MB, not a loop over the text
        ws = _WS_BYTES[np.frombuffer(data, np.uint8, min(step, end - a), a)]
        n += int(np.count_nonzero(ws[:-1] & ~ws[1:])) + (prev_ws and not ws[0])
        prev_ws = bool(ws[-1])
    return n


def _check_vtp_blocks(data: bytes, head: bytes, source: str) -> dict[bytes, int]:
    """Check every data array against its piece's counts before VTK reads the file.

    Binary size headers are checked first (VTK aborts on absurd ones); then each array's
    length (tokens of ASCII arrays, decoded size of binary ones) must be what the piece's
    ``NumberOf...`` attributes imply: VTK itself reads only that many values and silently
    drops the rest. Returns the connectivity lengths of each cell kind, summed over pieces,
    for the caller to compare with what VTK read.
    """
    root = re.search(rb"<VTKFile\b[^>]*>", head)
    attrs = _xml_attrs(root.group(0)) if root else {}
    hdt = np.dtype("<u8" if attrs.get(b"header_type") == b"UInt64" else "<u4")
    if attrs.get(b"byte_order") == b"BigEndian":
        hdt = hdt.newbyteorder(">")
    compressed = bool(attrs.get(b"compressor"))
    size = len(data)
    appended = re.search(rb"<AppendedData\b([^>]*)>\s*_", data)
    app_start = appended.end() if appended else -1
    app_b64 = appended is not None and \
        _xml_attrs(appended.group(1)).get(b"encoding") == b"base64"
    bad = _err(source, "corrupt binary data header in a VTP data array")
    conn_totals = dict.fromkeys(_VTP_CELLS, 0)
    piece: dict[bytes, int] = {}
    npiece = 0
    section: bytes | None = None
    for m in _VTP_TAG.finditer(head):  # one per XML element, not per value
        closing, name, rest = m.group(1), m.group(2), m.group(3)
        if name == b"Piece":
            if not closing:
                a = _xml_attrs(rest)
                piece = {k: int(v) for k, v in a.items() if k.startswith(b"NumberOf")
                         and v.isdigit() and len(v) <= 12}
                npiece += 1
            section = None
            continue
        if name != b"DataArray":
            section = None if closing else name
            continue
        if closing or section is None:
            continue
        a = _xml_attrs(rest)
        fmt = a.get(b"format", b"ascii")
        item = _VTP_ITEM_BYTES.get(a.get(b"type", b""))  # None: strings, bits (not counted)
        if fmt == b"ascii":
            if item is None:
                continue
            if rest.endswith(b"/"):
                values = 0
            else:
                close = head.find(b"<", m.end())  # values end at the next tag
                values = _count_tokens(head, m.end(), len(head) if close < 0 else close)
        else:
            if fmt == b"appended":
                off = a.get(b"offset", b"")
                if app_start < 0 or not off.isdigit() or app_start + int(off) >= size:
                    raise bad
                pos, b64 = app_start + int(off), app_b64
            elif fmt == b"binary":
                pos, b64 = m.end(), True
            else:
                raise _err(source, f"unknown DataArray format {fmt[:20].decode('latin-1')!r}")

            def read(n_items: int, pos: int = pos, b64: bool = b64) -> np.ndarray:
                n = n_items * hdt.itemsize
                raw = _b64_prefix(data[pos:], n) if b64 else data[pos:pos + n]
                if raw is None or len(raw) < n:
                    raise bad
                return np.frombuffer(raw, dtype=hdt).astype(np.int64)

            if not compressed:
                nbytes = int(read(1)[0])
                if nbytes > size:
                    raise bad
            else:
                nblocks, blocksize, last = (int(x) for x in read(3))
                if nblocks > size or blocksize > (1 << 30) or last > blocksize or (
                    nblocks and blocksize == 0
                ):
                    raise bad
                sizes = read(3 + nblocks)[3:]
                if int(sizes.sum()) > size:
                    raise bad
                nbytes = nblocks * blocksize - (blocksize - last if nblocks and last else 0)
            if item is None:
                continue
            if nbytes % item:
                raise bad
            values = nbytes // item
        _check_vtp_length(source, npiece, section, a, piece, values, conn_totals)
    return conn_totals


def _check_vtp_length(
    source: str,
    npiece: int,
    section: bytes,
    attrs: dict[bytes, bytes],
    piece: dict[bytes, int],
    values: int,
    conn_totals: dict[bytes, int],
) -> None:
    """One data array's length against its piece's ``NumberOf...`` counts."""
    comps_text = attrs.get(b"NumberOfComponents", b"1")
    comps = int(comps_text) if comps_text.isdigit() else 1
    name = attrs.get(b"Name", b"").decode("latin-1")[:40]
    npts = piece.get(b"NumberOfPoints", 0)
    if section in (b"Points", b"PointData"):
        key, rows = "NumberOfPoints", npts
    elif section == b"CellData":
        key = "NumberOfVerts+Lines+Strips+Polys"
        rows = sum(piece.get(b"NumberOf" + k, 0) for k in _VTP_CELLS)
    elif section in _VTP_CELLS:
        if name == "connectivity":
            conn_totals[section] += values
            return
        if name != "offsets":
            return
        key, rows, comps = f"NumberOf{section.decode()}", piece.get(b"NumberOf" + section, 0), 1
    else:
        return
    if values != rows * comps:
        where = f"piece {npiece} {section.decode()} array {name!r}" if name else \
            f"piece {npiece} {section.decode()} array"
        per = f" ({comps} components each)" if comps != 1 else ""
        raise _err(
            source,
            f"{where} has {values} values, but {key}={rows} needs {rows * comps}{per} "
            f"(the counts must match the data)",
        )


@contextlib.contextmanager
def _vtk_capture(*objects: Any) -> Iterator[list[str]]:
    """Capture VTK error text instead of printing it; yields the list of messages.

    The messages of ``objects`` arrive via observers; anything else VTK reports meanwhile is
    collected by a string output window (and kept off the terminal) and added on exit.
    """
    from vtkmodules.util.misc import calldata_type
    from vtkmodules.vtkCommonCore import (
        VTK_STRING,
        vtkLogger,
        vtkOutputWindow,
        vtkStringOutputWindow,
    )

    messages: list[str] = []

    @calldata_type(VTK_STRING)
    def on_error(_obj: Any, _event: str, calldata: Any = None) -> None:
        messages.append(str(calldata))

    for obj in objects:
        obj.AddObserver("ErrorEvent", on_error)
    prev_window = vtkOutputWindow.GetInstance()
    prev_verbosity = vtkLogger.GetCurrentVerbosityCutoff()
    sink = vtkStringOutputWindow()
    vtkOutputWindow.SetInstance(sink)
    vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_OFF)
    try:
        yield messages
    finally:
        vtkOutputWindow.SetInstance(prev_window)
        vtkLogger.SetStderrVerbosity(prev_verbosity)
        if sink.GetOutput().strip():
            messages.append(sink.GetOutput())


def _vtk_detail(messages: list[str], default: str) -> str:
    """Short readable text of the first VTK error message."""
    for text in messages:
        for line in text.splitlines():
            m = re.match(r"\s*\w+ \(0x[0-9a-fA-F]+\): (.+)", line)
            if m:
                return m.group(1).strip()[:200]
    return default


def _vtk_array(arr: Any) -> np.ndarray:
    from vtkmodules.util import numpy_support

    return np.array(numpy_support.vtk_to_numpy(arr), copy=True)


def _read_vtp_raw(
    path: Path, data: bytes, source: str, with_arrays: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Vertices, triangles, origin cell per triangle, point arrays and cell arrays of a VTP."""
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

    conn_totals = _check_vtp_header(data, source)
    reader = vtkXMLPolyDataReader()
    with _vtk_capture(reader) as messages:
        reader.SetFileName(str(path))
        reader.Update()
    out = reader.GetOutput()
    if reader.GetErrorCode() != 0 or messages:
        raise _err(source, f"cannot read VTP file ({_vtk_detail(messages, 'VTK reader failed')})")
    if out is None or out.GetPoints() is None or out.GetNumberOfPoints() == 0:
        raise _err(source, "the file has no points")
    v = _vtk_array(out.GetPoints().GetData()).astype(np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise _err(source, "points must have 3 components")
    finite = np.isfinite(v).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        bad = v[i][~np.isfinite(v[i])][0]
        raise _err(source, f"coordinates must be finite (vertex {i} has {_describe(bad)})")
    for kind, cells in zip(
        _VTP_CELLS, (out.GetVerts(), out.GetLines(), out.GetStrips(), out.GetPolys()), strict=True
    ):
        used = int(cells.GetNumberOfConnectivityIds())
        if used != conn_totals[kind]:  # VTK reads only what the offsets use
            raise _err(
                source,
                f"{kind.decode()} connectivity has {conn_totals[kind]} values, but the "
                f"offsets use {used} (the counts must match the data)",
            )
    base = out.GetNumberOfVerts() + out.GetNumberOfLines()
    tris, origins = [], []
    for cells, strips in ((out.GetPolys(), False), (out.GetStrips(), True)):
        n = cells.GetNumberOfCells()
        if n:
            offsets = _vtk_array(cells.GetOffsetsArray()).astype(np.int64)
            conn = _vtk_array(cells.GetConnectivityArray()).astype(np.int64)
            if offsets[0] != 0 or offsets[-1] != conn.size or np.any(np.diff(offsets) < 0):
                raise _err(source, "cell offsets are inconsistent with the connectivity")
            counts = np.diff(offsets)
            _check_polygons(v.shape[0], conn, counts, source, "strip" if strips else "polygon")
            t, o = _polygons_to_triangles(conn, counts, strips=strips)
            tris.append(t)
            origins.append(o + base)
        base += n
    if not tris:
        other = out.GetNumberOfVerts() + out.GetNumberOfLines()
        extra = f" (only {other} vertex/line cells)" if other else ""
        raise _err(source, f"the file has no polygons{extra}")
    faces = np.concatenate(tris)
    origin = np.concatenate(origins)
    pa: dict[str, np.ndarray] = {}
    ca: dict[str, np.ndarray] = {}
    if with_arrays:
        for attrs, store, n_expected in (
            (out.GetPointData(), pa, v.shape[0]),
            (out.GetCellData(), ca, out.GetNumberOfCells()),
        ):
            for i in range(attrs.GetNumberOfArrays()):  # loop over named arrays
                arr = attrs.GetArray(i)
                if arr is None or not arr.GetName():
                    continue
                values = _vtk_array(arr)
                if values.shape[0] != n_expected:
                    raise _err(source, f"array {arr.GetName()!r} has the wrong length")
                store[arr.GetName()] = values
        ca = {k: a[origin] for k, a in ca.items()}
    return v, faces, origin, pa, ca


# ---------------------------------------------------------------------------------------------
# reading entry points


_PATH_KINDS = (
    (stat.S_ISDIR, "is a directory, not a mesh file"),
    (stat.S_ISFIFO, "is a FIFO (named pipe), not a regular file"),
    (stat.S_ISCHR, "is a character device, not a regular file"),
    (stat.S_ISBLK, "is a block device, not a regular file"),
    (stat.S_ISSOCK, "is a socket, not a regular file"),
)


def mesh_path_problem(path: str | os.PathLike[str]) -> str | None:
    """Why ``path`` cannot be read as a mesh file, or None for an existing regular file.

    Uses ``stat`` only: a FIFO or device is never opened (opening a FIFO blocks).

    Returns
    -------
    str or None
        A phrase such as ``"file not found"`` or ``"is a FIFO (named pipe), not a regular
        file"``, meant to follow the file's name.
    """
    try:
        st = os.stat(path)
    except FileNotFoundError:
        with contextlib.suppress(OSError, ValueError):
            if os.path.islink(path):
                return "is a broken symbolic link (its target does not exist)"
        return "file not found"
    except NotADirectoryError:
        return "file not found (a folder on its path is a file)"
    except PermissionError:
        return "cannot be accessed (permission denied)"
    except OSError as exc:
        return f"cannot be accessed ({exc.strerror or exc})"
    except ValueError as exc:  # an embedded NUL character
        return f"has an invalid name ({exc})"
    for test, phrase in _PATH_KINDS:
        if test(st.st_mode):
            return phrase
    if not stat.S_ISREG(st.st_mode):
        return "is not a regular file"
    return None


def check_regular_file(path: str | os.PathLike[str], shown: str) -> None:
    """Raise a one-line :class:`MeshError` (``shown: problem``) unless ``path`` is a regular
    file; see :func:`mesh_path_problem`."""
    problem = mesh_path_problem(path)
    if problem is not None:
        raise _err(shown, problem)


def _open_mesh(path: str | os.PathLike[str], source: str) -> tuple[Path, str, BinaryIO, int]:
    """Check suffix, kind and size, then open: (path, lower-case suffix, binary file, size)."""
    p = Path(path)
    check_regular_file(p, source)  # first: "/dev/zero is a device" says more than its suffix
    suffix = p.suffix.lower()
    if suffix not in READ_SUFFIXES:
        shown = suffix or "(none)"
        raise _err(
            source, f"unsupported file type {shown!r} (supported: {', '.join(READ_SUFFIXES)})"
        )
    try:
        # O_NONBLOCK: if the path was swapped for a FIFO since the check, open must not hang
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise _err(source, f"cannot read file ({exc.strerror or exc})") from None
    fh = os.fdopen(fd, "rb")
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise _err(source, "is not a regular file")
        if st.st_size > MAX_FILE_BYTES:
            raise _err(
                source, f"file is too large ({st.st_size} bytes; the limit is {MAX_FILE_BYTES})"
            )
        if st.st_size == 0:
            raise _err(source, "the file is empty")
    except BaseException:
        fh.close()
        raise
    return p, suffix, fh, st.st_size


def _read_all(fh: BinaryIO, size: int, source: str) -> bytes:
    try:
        data = fh.read(size + 1)
    except OSError as exc:
        raise _err(source, f"cannot read file ({exc.strerror or exc})") from None
    if len(data) != size:
        raise _err(source, f"the file changed while it was read ({size} bytes expected)")
    return data


def _parse_glb(data: bytes, source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Binary glTF 2.0, as Blender exports it: the triangles of every mesh of the scene, placed
    by the node transforms.

    Parsed by trimesh (a dependency already): its reader takes the JSON chunk with ``json`` and
    views the accessors on the binary chunk (no allocation past the file's own bytes); the
    counts are capped and the arrays validated here afterwards, as for every format.
    """
    import io

    import trimesh

    if len(data) < 20 or data[:4] != b"glTF":
        raise _err(source, "not a binary glTF file (no 'glTF' header)")
    try:
        mesh = trimesh.load(io.BytesIO(data), file_type="glb", force="mesh", process=False)
    except Exception as exc:  # noqa: BLE001 - a hostile file raises assorted errors
        raise _err(source, f"invalid binary glTF ({one_line(exc)})") from None
    v = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    f = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    if len(f) == 0:
        raise _err(source, "the glTF file has no triangles")
    return v, f.ravel(), np.full(len(f), 3, dtype=np.int64)


def _whole(
    parse: Callable[[bytes, str], tuple[np.ndarray, np.ndarray, np.ndarray]],
) -> Callable[[BinaryIO, int, str], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    def read(fh: BinaryIO, size: int, source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return parse(_read_all(fh, size, source), source)

    return read


_PARSERS: dict[str, Callable[[BinaryIO, int, str], tuple[np.ndarray, np.ndarray, np.ndarray]]] = {
    ".obj": lambda fh, size, source: _parse_obj(_text_blocks(fh, source), source),
    ".ply": _parse_ply,
    ".stl": _parse_stl,
    ".vtk": _whole(_parse_vtk_legacy),
    ".glb": _whole(_parse_glb),
}


def _guarded(source: str, fn: Callable[[], Any], verb: str = "read") -> Any:
    try:
        return fn()
    except MeshError:
        raise
    except MemoryError:
        raise _err(source, f"not enough memory to {verb} this mesh") from None
    except Exception as exc:  # never let a parser error escape as another type
        raise _err(source, f"cannot {verb} mesh ({type(exc).__name__}: {exc})") from None


def read_mesh(path: str | os.PathLike[str]) -> TriMesh:
    """Read a triangle mesh from OBJ, PLY, STL, VTP, legacy VTK or GLB (suffix, any case).

    Polygons are fan-triangulated (strips unrolled), then exactly coincident vertices are
    welded, unreferenced vertices and degenerate or duplicate faces dropped.

    Raises
    ------
    MeshError
        One line starting with the file name, for any unreadable or invalid file.
    """
    source = _display_name(path)

    def run() -> TriMesh:
        p, suffix, fh, size = _open_mesh(path, source)
        with fh:
            if suffix == ".vtp":
                data = _read_all(fh, size, source)
                v, faces, _, _, _ = _read_vtp_raw(p, data, source, with_arrays=False)
            else:
                v, flat, counts = _PARSERS[suffix](fh, size, source)
                _check_polygons(v.shape[0], flat, counts, source)
                faces, _ = _polygons_to_triangles(flat, counts)
        mesh = _validate(v, faces, source=source, where="the file has")
        wv, wf = meshutil.weld_vertices(mesh.vertices, mesh.faces)
        if wf.shape[0] == 0:
            raise _err(source, "all faces are degenerate")
        return TriMesh(wv, wf)

    return _guarded(source, run)


def read_vtp_arrays(
    path: str | os.PathLike[str],
) -> tuple[TriMesh, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Read a VTP file with its point and cell arrays, without welding.

    Returns
    -------
    mesh : TriMesh
        Points as stored; polygons triangulated.
    point_arrays : dict
        Every named point array, dtype and values as stored, shape (N,) or (N, k).
    cell_arrays : dict
        Every named cell array, one row per returned triangle (values of its polygon).
    """
    source = _display_name(path)

    def run() -> tuple[TriMesh, dict[str, np.ndarray], dict[str, np.ndarray]]:
        p, suffix, fh, size = _open_mesh(path, source)
        with fh:
            if suffix != ".vtp":
                raise _err(source, "read_vtp_arrays needs a .vtp file")
            data = _read_all(fh, size, source)
        v, faces, _, pa, ca = _read_vtp_raw(p, data, source, with_arrays=True)
        return _validate(v, faces, source=source, where="the file has"), pa, ca

    return _guarded(source, run)


# ---------------------------------------------------------------------------------------------
# writing


def _check_colors(colors: Any, n: int, source: str) -> np.ndarray:
    c = np.asarray(colors)
    if c.ndim != 2 or c.shape[0] != n or c.shape[1] not in (3, 4):
        raise _err(source, f"colors must have shape ({n}, 3) or ({n}, 4), got {c.shape}")
    if c.dtype == np.uint8:
        return np.ascontiguousarray(c)
    if c.dtype.kind == "f":
        if not np.isfinite(c).all() or c.min() < 0 or c.max() > 1:
            raise _err(source, "float colors must be finite and within [0, 1]")
        return np.round(c * 255).astype(np.uint8)
    if c.dtype.kind in "iu":
        if c.min() < 0 or c.max() > 255:
            raise _err(source, "integer colors must be within [0, 255]")
        return c.astype(np.uint8)
    raise _err(source, f"colors have unsupported dtype {c.dtype}")


def _check_arrays(
    arrays: Mapping[str, Any] | None, n: int, kind: str, source: str
) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for name, arr in (arrays or {}).items():  # loop over named arrays
        if not isinstance(name, str) or not name or not name.isprintable():
            raise _err(source, f"{kind} array names must be non-empty printable strings")
        a = np.asarray(arr)
        if a.dtype.kind not in "iuf" or a.dtype.itemsize not in (1, 2, 4, 8) or (
            a.dtype.kind == "f" and a.dtype.itemsize < 4
        ):
            raise _err(source, f"{kind} array {name!r} has unsupported dtype {a.dtype}")
        if a.ndim not in (1, 2) or a.shape[0] != n or (a.ndim == 2 and not a.shape[1]):
            raise _err(
                source, f"{kind} array {name!r} must have shape ({n},) or ({n}, k), got {a.shape}"
            )
        if a.ndim == 2 and a.shape[1] > _MAX_COMPONENTS:
            raise _err(source, f"{kind} array {name!r} has too many components")
        out[name] = np.ascontiguousarray(a)
    return out


def _atomic_write(target: Path, source: str, produce: Callable[[Path], None]) -> None:
    """Run ``produce(tmp)`` on :func:`~marble_core.fileutil.atomic_path`'s temporary file."""
    try:
        with atomic_path(target) as tmp:
            produce(tmp)
    except OutputRefused as exc:
        raise _err(source, str(exc.strerror)) from None
    except MeshError:
        raise
    except Exception as exc:
        detail = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        raise _err(source, f"cannot write file ({type(exc).__name__}: {detail})") from None


def _write_bytes(payload: bytes) -> Callable[[Path], None]:
    def produce(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            fh.write(payload)

    return produce


def _ply_bytes(v: np.ndarray, f: np.ndarray, colors: np.ndarray | None) -> bytes:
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


def _obj_bytes(v: np.ndarray, f: np.ndarray, colors: np.ndarray | None) -> bytes:
    if colors is None:
        vtext = ("v %.17g %.17g %.17g\n" * v.shape[0]) % tuple(v.ravel())
    else:
        rows = np.concatenate([v, colors[:, :3] / 255.0], axis=1)
        vtext = ("v %.17g %.17g %.17g %.6g %.6g %.6g\n" * v.shape[0]) % tuple(rows.ravel())
    ftext = ("f %d %d %d\n" * f.shape[0]) % tuple((f + 1).ravel())
    return ("# written by marble\n" + vtext + ftext).encode("ascii")


def _stl_bytes(v: np.ndarray, f: np.ndarray) -> bytes:
    tri = np.zeros(f.shape[0], dtype=_STL_DTYPE)
    tri["n"] = meshutil.face_normals(v, f)
    tri["v"] = v[f]
    header = b"binary STL written by marble".ljust(80, b" ")
    return header + np.uint32(f.shape[0]).tobytes() + tri.tobytes()


def _glb_bytes(v: np.ndarray, f: np.ndarray, colors: np.ndarray | None) -> bytes:
    import trimesh

    mesh = trimesh.Trimesh(vertices=v, faces=f, vertex_colors=colors, process=False)
    data = mesh.export(file_type="glb")
    assert isinstance(data, bytes)
    return data


def _vtp_producer(
    v: np.ndarray, f: np.ndarray, pa: dict[str, np.ndarray], ca: dict[str, np.ndarray]
) -> Callable[[Path], None]:
    def produce(tmp: Path) -> None:
        from vtkmodules.util import numpy_support
        from vtkmodules.vtkCommonCore import vtkPoints
        from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
        from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter

        poly = vtkPolyData()
        pts = vtkPoints()
        pts.SetData(numpy_support.numpy_to_vtk(v, deep=True))
        poly.SetPoints(pts)
        cells = vtkCellArray()
        offsets = np.arange(0, 3 * f.shape[0] + 1, 3, dtype=np.int64)
        cells.SetData(
            numpy_support.numpy_to_vtkIdTypeArray(offsets, deep=True),
            numpy_support.numpy_to_vtkIdTypeArray(f.ravel().astype(np.int64), deep=True),
        )
        poly.SetPolys(cells)
        for store, arrays in ((poly.GetPointData(), pa), (poly.GetCellData(), ca)):
            for name, arr in arrays.items():  # loop over named arrays
                va = numpy_support.numpy_to_vtk(arr, deep=True)
                va.SetName(name)
                store.AddArray(va)
        writer = vtkXMLPolyDataWriter()
        with _vtk_capture(writer) as messages:
            writer.SetFileName(str(tmp))
            writer.SetInputData(poly)
            writer.SetHeaderTypeToUInt64()
            writer.SetDataModeToAppended()
            writer.EncodeAppendedDataOff()
            writer.SetCompressorTypeToZLib()
            ok = writer.Write()
        if ok != 1 or writer.GetErrorCode() != 0 or messages:
            detail = _vtk_detail(messages, "writer failed")
            raise OSError(0, f"VTK could not write the file: {detail}")

    return produce


def write_mesh(
    path: str | os.PathLike[str],
    vertices: Any,
    faces: Any,
    *,
    colors: Any = None,
    point_arrays: Mapping[str, Any] | None = None,
    cell_arrays: Mapping[str, Any] | None = None,
) -> None:
    """Write a triangle mesh atomically; the format follows the suffix (any case).

    ``.vtp`` keeps every point and cell array with its exact dtype (colours become the uint8
    point array ``color``); ``.ply`` (binary, float64 coordinates) and ``.obj`` store vertex
    colours; ``.stl`` is binary; ``.glb`` stores vertex colours. Formats other than ``.vtp``
    ignore ``point_arrays`` and ``cell_arrays``.

    Parameters
    ----------
    path : path-like
    vertices, faces : array_like
        Checked like :func:`validate_mesh_arrays`.
    colors : array_like, optional
        (N, 3) or (N, 4) uint8, integers in [0, 255] or floats in [0, 1].
    point_arrays, cell_arrays : mapping of name to array, optional
        Shapes (N,) / (N, k) and (M,) / (M, k); integer or float32/float64 dtypes.

    Raises
    ------
    MeshError
        Bad arrays, unsupported suffix or a failed write; the target is then unchanged.
    """
    target = Path(path)
    source = _display_name(path)
    suffix = target.suffix.lower()
    if suffix not in WRITE_SUFFIXES:
        shown = suffix or "(none)"
        raise _err(
            source, f"unsupported file type {shown!r} (supported: {', '.join(WRITE_SUFFIXES)})"
        )
    mesh = _validate(vertices, faces, source=source)
    v, f = mesh.vertices, mesh.faces
    c = None if colors is None else _check_colors(colors, v.shape[0], source)
    if target.is_dir():
        raise _err(source, "is a directory")
    if suffix == ".vtp":
        pa = _check_arrays(point_arrays, v.shape[0], "point", source)
        ca = _check_arrays(cell_arrays, f.shape[0], "cell", source)
        if c is not None:
            if "color" in pa:
                raise _err(source, "give colours either as colors= or as point array 'color'")
            pa["color"] = c
        produce = _vtp_producer(v, f, pa, ca)
    elif suffix == ".ply":
        produce = _write_bytes(_ply_bytes(v, f, c))
    elif suffix == ".obj":
        produce = _write_bytes(_obj_bytes(v, f, c))
    elif suffix == ".stl":
        produce = _write_bytes(_stl_bytes(v, f))
    else:
        produce = _write_bytes(_guarded(source, lambda: _glb_bytes(v, f, c), "write"))
    _atomic_write(target, source, produce)
