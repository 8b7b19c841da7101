"""VTK XML polydata (VTP): the header counts and array lengths are checked here first (huge
counts make VTK abort), then VTK's XML reader reads it; written by VTK's XML writer with
every point and cell array."""

from __future__ import annotations

import contextlib
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from marble_core.mesh_io import limits
from marble_core.mesh_io.base import check_polygons, describe, err, polygons_to_triangles
from marble_core.mesh_io.text import WS_BYTES

_VTP_ATTR = re.compile(rb'\b(NumberOf\w+|header_type)\s*=\s*"([^"]*)"')


def _check_vtp_header(data: bytes, source: str) -> dict[bytes, int]:
    cut = data.find(b"<AppendedData")
    head = data if cut < 0 else data[:cut]
    if b"<VTKFile" not in head[:4096]:
        raise err(source, "not a VTK XML file (no <VTKFile> element)")
    if not re.search(rb'<VTKFile[^>]*type\s*=\s*"PolyData"', head[:4096]):
        raise err(source, "not a VTK XML PolyData file")
    totals: dict[bytes, int] = {}
    for key, value in _VTP_ATTR.findall(head):  # one per XML attribute, not per vertex
        if key == b"header_type":
            if value not in (b"UInt32", b"UInt64"):
                raise err(source, f"unsupported header_type {value.decode('latin-1')!r}")
            continue
        if not value.isdigit() or len(value) > 12:
            raise err(source, f"bad {key.decode()}={value[:20].decode('latin-1')!r}")
        if key == b"NumberOfComponents":  # per array: keep the largest
            totals[key] = max(totals.get(key, 0), int(value))
        else:  # per piece: add up
            totals[key] = totals.get(key, 0) + int(value)
    caps = {b"NumberOfPoints": limits.MAX_VERTICES, b"NumberOfComponents": limits.MAX_COMPONENTS}
    for key, total in totals.items():
        limit = caps.get(key, limits.MAX_FACES)
        if total > limit:
            raise err(source, f"{key.decode()} is too large ({total}; the limit is {limit})")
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
        ws = WS_BYTES[np.frombuffer(data, np.uint8, min(step, end - a), a)]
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
    bad = err(source, "corrupt binary data header in a VTP data array")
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
                raise err(source, f"unknown DataArray format {fmt[:20].decode('latin-1')!r}")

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
        raise err(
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


def read_raw(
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
        raise err(source, f"cannot read VTP file ({_vtk_detail(messages, 'VTK reader failed')})")
    if out is None or out.GetPoints() is None or out.GetNumberOfPoints() == 0:
        raise err(source, "the file has no points")
    v = _vtk_array(out.GetPoints().GetData()).astype(np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise err(source, "points must have 3 components")
    finite = np.isfinite(v).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        bad = v[i][~np.isfinite(v[i])][0]
        raise err(source, f"coordinates must be finite (vertex {i} has {describe(bad)})")
    for kind, cells in zip(
        _VTP_CELLS, (out.GetVerts(), out.GetLines(), out.GetStrips(), out.GetPolys()), strict=True
    ):
        used = int(cells.GetNumberOfConnectivityIds())
        if used != conn_totals[kind]:  # VTK reads only what the offsets use
            raise err(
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
                raise err(source, "cell offsets are inconsistent with the connectivity")
            counts = np.diff(offsets)
            check_polygons(v.shape[0], conn, counts, source, "strip" if strips else "polygon")
            t, o = polygons_to_triangles(conn, counts, strips=strips)
            tris.append(t)
            origins.append(o + base)
        base += n
    if not tris:
        other = out.GetNumberOfVerts() + out.GetNumberOfLines()
        extra = f" (only {other} vertex/line cells)" if other else ""
        raise err(source, f"the file has no polygons{extra}")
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
                    raise err(source, f"array {arr.GetName()!r} has the wrong length")
                store[arr.GetName()] = values
        ca = {k: a[origin] for k, a in ca.items()}
    return v, faces, origin, pa, ca


def producer(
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
