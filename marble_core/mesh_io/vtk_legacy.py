"""Legacy VTK polydata (ascii and binary), parsed here: VTK's own legacy reader reads out of
bounds on bad cell sizes."""

from __future__ import annotations

import re

import numpy as np

from marble_core.mesh_io import limits
from marble_core.mesh_io.base import MeshError, check_polygons, describe, err, polygons_to_triangles
from marble_core.mesh_io.ply import chain
from marble_core.mesh_io.text import csr_positions, to_numbers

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
            raise err(self.source, f"unsupported VTK data type {type_name!r} for {what}")
        if n < 0:
            raise err(self.source, f"negative size for {what}")
        if self.binary:
            dt = np.dtype(">" + code)
            need = n * dt.itemsize
            if self.pos + need > len(self.data):
                raise err(
                    self.source,
                    f"VTK data is truncated: {what} needs {need} bytes, only "
                    f"{len(self.data) - self.pos} remain",
                )
            out = np.frombuffer(self.data, dtype=dt, count=n, offset=self.pos)
            self.pos += need
            return out.astype(np.float64 if code[0] == "f" else np.int64)
        parts = self.data[self.pos:].split(None, n)
        if len(parts) < n:
            raise err(
                self.source, f"VTK data is truncated: {what} needs {n} values, found {len(parts)}"
            )
        self.data = parts[n] if len(parts) > n else b""
        self.pos = 0
        kind = np.float64 if code[0] == "f" else np.int64
        return to_numbers(np.array(parts[:n], dtype=object), kind, self.source, what)


def _legacy_cells(cur: _LegacyCursor, a: int, b: int, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """Connectivity and counts of one cell section (old ``n size`` or new offsets layout)."""
    src = cur.source
    nxt = cur.peek()
    if nxt is not None and nxt.split()[0].upper() == "OFFSETS":
        t_off = cur.line().split()  # type: ignore[union-attr]
        offsets = cur.values(a, t_off[1] if len(t_off) > 1 else "", f"{kind} offsets")
        t_conn = (cur.line() or "").split()
        if not t_conn or t_conn[0].upper() != "CONNECTIVITY":
            raise err(src, f"{kind}: expected CONNECTIVITY after OFFSETS")
        conn = cur.values(b, t_conn[1] if len(t_conn) > 1 else "", f"{kind} connectivity")
        if a == 0:
            return conn[:0], conn[:0]
        if offsets[0] != 0 or offsets[-1] != b or np.any(np.diff(offsets) < 0):
            raise err(src, f"{kind} offsets are inconsistent with the connectivity size")
        return conn, np.diff(offsets)
    if a > limits.MAX_FACES or b > 64 * limits.MAX_FACES:
        raise err(src, f"too many {kind} ({a})")
    arr = cur.values(b, "int", kind)
    if a == 0:
        return arr[:0], arr[:0]
    # legacy layout: n, i1..in, n, ... ; follow the counts by pointer doubling
    step = np.append(np.arange(b, dtype=np.int64) + 1 + np.maximum(arr, 0), b)
    valid = np.append((arr >= 0) & (step[:-1] <= b), False)
    step = np.minimum(step, b)
    rows = chain(step, valid, a)
    if rows is None or int(step[rows[-1]]) != b:
        raise err(src, f"{kind}: cell sizes do not add up to the declared size {b}")
    counts = arr[rows]
    return arr[csr_positions(rows + 1, counts)], counts


def read(data: bytes, source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cur = _LegacyCursor(data, source)
    first = cur.line() or ""
    if not re.match(r"#\s*vtk DataFile Version", first, re.IGNORECASE):
        raise err(source, "not a legacy VTK file (missing '# vtk DataFile Version' line)")
    # title line (may be blank): read it raw
    end = data.find(b"\n", cur.pos)
    cur.pos = len(data) if end < 0 else end + 1
    mode = (cur.line() or "").upper()
    if mode not in ("ASCII", "BINARY"):
        raise err(source, "legacy VTK file must say ASCII or BINARY on line 3")
    cur.binary = mode == "BINARY"
    ds = (cur.line() or "").split()
    if len(ds) < 2 or ds[0].upper() != "DATASET":
        raise err(source, "legacy VTK file has no DATASET line")
    if ds[1].upper() != "POLYDATA":
        raise err(source, f"only POLYDATA legacy VTK files are supported, not {ds[1]}")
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
                if n > limits.MAX_VERTICES:
                    raise err(
                        source, f"too many vertices ({n}; the limit is {limits.MAX_VERTICES})"
                    )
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
                raise err(
                    source,
                    f"legacy VTK {prev} section has more data than its counts declare "
                    f"(then {parts[0][:30]!r})",
                )
            else:
                raise err(source, f"unexpected legacy VTK section {parts[0][:30]!r}")
            prev = key
        except (IndexError, ValueError) as exc:
            if isinstance(exc, MeshError):
                raise
            raise err(source, f"bad legacy VTK line {text[:60]!r}") from None
    if points is None or points.shape[0] == 0:
        raise err(source, "the file has no points")
    if not polys or all(c.size == 0 for _, c, _ in polys):
        extra = f" (only {other_cells} vertex/line cells)" if other_cells else ""
        raise err(source, f"the file has no polygons{extra}")
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        bad = points[i][~np.isfinite(points[i])][0]
        raise err(source, f"coordinates must be finite (vertex {i} has {describe(bad)})")
    faces = []
    for conn, counts, strips in polys:  # at most two sections
        if counts.size == 0:
            continue
        what = "strip" if strips else "polygon"
        check_polygons(points.shape[0], conn, counts, source, what)
        faces.append(polygons_to_triangles(conn, counts, strips=strips)[0])
    tri = np.concatenate(faces)
    return points, tri.ravel(), np.full(tri.shape[0], 3, dtype=np.int64)
