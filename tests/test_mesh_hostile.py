"""Hostile mesh files (issue 16): counts that disagree with the data, headers that promise
more rows than the file holds, huge text files, and paths that are not regular files."""

from __future__ import annotations

import json
import os
import re
import socket
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from marble_core import mesh_io as mio
from marble_core.session import SessionError, loads_session

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = Path(__file__).resolve().parent / "data" / "sessions" / "rose.marble.json"
TRI = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float32)


def read_error(path: Path) -> str:
    with pytest.raises(mio.MeshError) as exc:
        mio.read_mesh(path)
    return str(exc.value)


# =========================================================================== not regular files


def not_regular(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """name -> (path, expected message after 'NAME: ')."""
    cases = {}
    (tmp_path / "dir.obj").mkdir()
    cases["directory"] = (tmp_path / "dir.obj", "is a directory, not a mesh file")
    os.mkfifo(tmp_path / "pipe.obj")
    cases["fifo"] = (tmp_path / "pipe.obj", "is a FIFO (named pipe), not a regular file")
    (tmp_path / "zero.stl").symlink_to("/dev/zero")
    cases["device"] = (tmp_path / "zero.stl", "is a character device, not a regular file")
    (tmp_path / "broken.ply").symlink_to(tmp_path / "gone.ply")
    cases["broken-link"] = (
        tmp_path / "broken.ply", "is a broken symbolic link (its target does not exist)"
    )
    sock = tmp_path / "s.vtp"
    with socket.socket(socket.AF_UNIX) as s:
        s.bind(str(sock))
    cases["socket"] = (sock, "is a socket, not a regular file")
    cases["missing"] = (tmp_path / "nothere.obj", "file not found")
    return cases


def test_paths_that_are_not_regular_files_say_what_they_are(tmp_path: Path) -> None:
    cases = not_regular(tmp_path)
    for path, expected in cases.values():  # before: a FIFO or device was "empty"
        assert read_error(path) == f"{path.name}: {expected}"
    for path, expected in cases.values():
        assert mio.mesh_path_problem(path) == expected
    assert read_error(Path("/dev/zero")) == "zero: is a character device, not a regular file"
    with pytest.raises(mio.MeshError, match=r"^x: is a FIFO"):
        mio.check_regular_file(tmp_path / "pipe.obj", "x")
    assert mio.mesh_path_problem(EXAMPLE) is None


def test_a_fifo_is_never_opened(tmp_path: Path) -> None:
    """Opening a FIFO with no writer blocks: the read must refuse it from stat alone."""
    os.mkfifo(tmp_path / "pipe.obj")
    code = ("import sys\nfrom marble_core import mesh_io\n"
            "try:\n    mesh_io.read_mesh(sys.argv[1])\n"
            "except mesh_io.MeshError as e:\n    print(e)\n")
    res = subprocess.run([sys.executable, "-c", code, str(tmp_path / "pipe.obj")], cwd=ROOT,
                         capture_output=True, text=True, timeout=60,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert res.stdout.strip() == "pipe.obj: is a FIFO (named pipe), not a regular file"


def test_session_mesh_path_says_what_it_is(tmp_path: Path) -> None:
    cases = not_regular(tmp_path)
    for name, (path, expected) in cases.items():
        doc = json.loads(EXAMPLE.read_text(encoding="utf-8"))
        doc["steps"] = [{"type": "object", "shape": {"kind": "mesh", "path": path.name}}]
        with pytest.raises(SessionError) as exc:
            # allowed outside: a link to /dev/zero leaves the folder (tested on its own)
            loads_session(json.dumps(doc), source="s.marble.json", base_dir=tmp_path,
                          allow_outside=True)
        text = str(exc.value)
        assert "steps[0].shape.path" in text, name
        # the path as the session spells it, never the resolved one
        assert str(tmp_path) not in text
        if name == "missing":
            assert f'mesh file not found: "{path.name}"' in text
        else:
            assert f'mesh file "{path.name}" {expected}' in text, text


# =========================================================================== counts vs data


def stl(n_declared: int, n_written: int) -> bytes:
    tri = np.zeros(n_written, dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    tri["v"] = TRI
    tri["v"][:, :, 2] = np.arange(n_written)[:, None]  # distinct triangles
    return b"\0" * 80 + struct.pack("<I", n_declared) + tri.tobytes()


def test_binary_stl_count_must_match_the_file_size(tmp_path: Path) -> None:
    path = tmp_path / "more.stl"
    path.write_bytes(stl(2, 4))
    assert read_error(path) == (
        "more.stl: binary STL does not match its size: the header announces 2 triangles "
        "(184 bytes) but the file has 284 bytes"
    )
    path.write_bytes(stl(4, 2))
    assert "binary STL is truncated: the header announces 4 triangles (284 bytes) but the " \
        "file has 184 bytes" in read_error(path)
    path.write_bytes(b"solid binary header".ljust(80) + stl(2, 2)[80:])
    assert mio.read_mesh(path).faces.shape == (2, 3)  # 'solid' header, exact size: binary


def ply(fmt: str, nf: int, faces: int, extra_header: str = "", extra_body: bytes = b"") -> bytes:
    """A PLY triangle (3 vertices) with ``faces`` copies of face (0 1 2), ``nf`` declared."""
    head = (f"ply\nformat {fmt} 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {nf}\nproperty list uchar int vertex_indices\n"
            f"{extra_header}end_header\n").encode()
    if fmt == "ascii":
        return head + b"0 0 0\n1 0 0\n0 1 0\n" + b"3 0 1 2\n" * faces + extra_body
    body = TRI.astype("<f4").tobytes() + struct.pack("<B3i", 3, 0, 1, 2) * faces
    return head + body + extra_body


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
def test_ply_counts_must_match_the_data(tmp_path: Path, fmt: str) -> None:
    path = tmp_path / "more.ply"
    path.write_bytes(ply(fmt, 2, 4))
    msg = read_error(path)
    if fmt == "ascii":
        assert msg == "more.ply: PLY data has more lines than the header's element counts (5)"
    else:
        assert msg == ("more.ply: PLY data has 26 bytes after the last element's rows (the "
                       "header's counts cover 62 of the 88 data bytes)")
    path.write_bytes(ply(fmt, 4, 4))
    assert mio.read_mesh(path).faces.shape == (1, 3)  # duplicates dropped, but all were read
    if fmt == "ascii":  # enough bytes for the header's counts, too few lines
        path.write_bytes(ply(fmt, 3, 1, extra_body=b" " * 40 + b"\n"))
        assert read_error(path) == ("more.ply: PLY data is truncated: element 'face' needs 3 "
                                    "lines, only 1 remain")
    path.write_bytes(ply(fmt, 1, 1, "element nothing 5\n"))
    assert read_error(path) == "more.ply: PLY element 'nothing' has 5 rows but no properties"


MEMORY_SCRIPT = r"""
import resource, sys, tracemalloc
resource.setrlimit(resource.RLIMIT_AS, (int(sys.argv[2]), int(sys.argv[2])))
from marble_core import mesh_io
for item in sys.argv[3:]:  # NAME=INT: module settings for this run
    name, value = item.split("=")
    setattr(mesh_io.limits, name, int(value))
tracemalloc.start()
try:
    mesh = mesh_io.read_mesh(sys.argv[1])
    print(f"{mesh.faces.shape[0]} faces")
except mesh_io.MeshError as exc:
    print(exc)
print(tracemalloc.get_traced_memory()[1])
"""


def read_capped(path: Path, *settings: str, limit: int = 1 << 30) -> tuple[str, int]:
    """Read ``path`` in a process limited to ``limit`` bytes of address space, with mesh_io
    settings ``NAME=INT``: (result line, peak bytes traced by tracemalloc)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1",
           "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    res = subprocess.run([sys.executable, "-c", MEMORY_SCRIPT, str(path), str(limit),
                          *settings], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    msg, peak = res.stdout.strip().splitlines()
    return msg, int(peak)


@pytest.mark.parametrize("fmt", ["binary_little_endian", "ascii"])
@pytest.mark.parametrize("rows", [100_000_000, 300_000_000])
def test_ply_header_cannot_promise_more_rows_than_the_file_holds(
    tmp_path: Path, fmt: str, rows: int
) -> None:
    """The 1.3 KB file of the issue: an extra element of list properties with 1e8 / 3e8 rows
    allocated 2.1 / 8.4 GB; it must be refused from the header, allocating nothing."""
    extra = f"element edge {rows}\nproperty list uchar int vertex_indices\n"
    filler = "".join(f"comment padding line {i}\n" for i in range(50))
    path = tmp_path / "edges.ply"
    path.write_bytes(ply(fmt, 1, 1, filler + extra, extra_body=b"\x02\x00\x00\x00\x00" * 3))
    assert 1000 < path.stat().st_size < 2000
    msg, peak = read_capped(path)
    row = 1 if fmt != "ascii" else 2
    assert msg.startswith(f"edges.ply: PLY data is truncated: the header promises {rows} rows "
                          f"of element 'edge' (at least {row} bytes each"), msg
    assert peak < 4 << 20, peak


def vtk_polydata_file(path: Path, mode: str, compress: bool, arrays: bool = True) -> None:
    """Four triangles (with a point and a cell array), written by VTK's own XML writer."""
    from vtkmodules.util import numpy_support
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
    from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    f = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    poly = vtkPolyData()
    pts = vtkPoints()
    pts.SetData(numpy_support.numpy_to_vtk(v, deep=True))
    poly.SetPoints(pts)
    cells = vtkCellArray()
    cells.SetData(numpy_support.numpy_to_vtkIdTypeArray(np.arange(0, 13, 3), deep=True),
                  numpy_support.numpy_to_vtkIdTypeArray(f.ravel(), deep=True))
    poly.SetPolys(cells)
    for store, n in ((poly.GetPointData(), 4), (poly.GetCellData(), 4)) if arrays else ():
        arr = numpy_support.numpy_to_vtk(np.arange(n, dtype=np.float32), deep=True)
        arr.SetName("w")
        store.AddArray(arr)
    w = vtkXMLPolyDataWriter()
    w.SetFileName(str(path))
    w.SetInputData(poly)
    {"ascii": w.SetDataModeToAscii, "binary": w.SetDataModeToBinary,
     "appended": w.SetDataModeToAppended}[mode]()
    if compress:
        w.SetCompressorTypeToZLib()
    else:
        w.SetCompressorTypeToNone()
    assert w.Write() == 1


VTP_MODES = [("ascii", False), ("binary", False), ("binary", True), ("appended", False),
             ("appended", True)]


@pytest.mark.parametrize(("mode", "compress"), VTP_MODES)
def test_vtp_counts_must_match_the_arrays(tmp_path: Path, mode: str, compress: bool) -> None:
    path = tmp_path / "t.vtp"
    vtk_polydata_file(path, mode, compress)
    good = path.read_bytes()
    assert mio.read_mesh(path).faces.shape == (4, 3)
    path.write_bytes(good.replace(b'NumberOfPolys="4"', b'NumberOfPolys="2"'))
    msg = read_error(path)  # before: read as 2 faces without notice
    # the cell array 'w' comes first in the file; either way the message names the mismatch
    assert re.fullmatch(r"t\.vtp: piece 1 \w+ array '\w+' has 4 values, but NumberOf\S*Polys=2 "
                        r"needs 2 \(the counts must match the data\)", msg), msg
    path.write_bytes(good.replace(b'NumberOfPoints="4"', b'NumberOfPoints="3"'))
    assert read_error(path) == ("t.vtp: piece 1 PointData array 'w' has 4 values, but "
                                "NumberOfPoints=3 needs 3 (the counts must match the data)")
    vtk_polydata_file(path, mode, compress, arrays=False)
    good = path.read_bytes()
    path.write_bytes(good.replace(b'NumberOfPoints="4"', b'NumberOfPoints="3"'))
    assert read_error(path) == ("t.vtp: piece 1 Points array 'Points' has 12 values, but "
                                "NumberOfPoints=3 needs 9 (3 components each) (the counts "
                                "must match the data)")
    path.write_bytes(good.replace(b'NumberOfPolys="4"', b'NumberOfPolys="5"'))
    assert read_error(path) == ("t.vtp: piece 1 Polys array 'offsets' has 4 values, but "
                                "NumberOfPolys=5 needs 5 (the counts must match the data)")


def test_vtp_connectivity_must_match_the_offsets(tmp_path: Path) -> None:
    path = tmp_path / "t.vtp"
    vtk_polydata_file(path, "ascii", False)
    good = path.read_bytes()
    conn = good.rindex(b'Name="connectivity"')  # the Polys section comes last
    close = good.index(b"</DataArray>", conn)
    path.write_bytes(good[:close] + b" 0 1 2" + good[close:])  # a 5th triangle, not in offsets
    assert read_error(path) == ("t.vtp: Polys connectivity has 15 values, but the offsets use "
                                "12 (the counts must match the data)")
    conn = good.index(b'Name="connectivity"')  # the Verts section comes first
    close = good.index(b"</DataArray>", conn)
    path.write_bytes(good[:close] + b" 0 1 2" + good[close:])
    assert read_error(path) == ("t.vtp: Verts connectivity has 3 values, but the offsets use "
                                "0 (the counts must match the data)")


# =========================================================================== text formats


TEXT_BYTES = 8 << 20
SMALL_BLOCK = "TEXT_BLOCK=65536"


def many_faces(suffix: str) -> bytes:
    """About TEXT_BYTES of faces (a few vertices) in OBJ or ASCII STL."""
    if suffix == ".obj":
        return b"v 0 0 0\nv 1 0 0\nv 0 1 0\n" + b"f 1 2 3\n" * (TEXT_BYTES // 8)
    facet = (b"facet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n"
             b"endloop\nendfacet\n")
    return b"solid s\n" + facet * (TEXT_BYTES // len(facet)) + b"endsolid s\n"


@pytest.mark.parametrize("suffix", [".obj", ".stl"])
def test_text_face_limit_is_checked_while_reading(tmp_path: Path, suffix: str) -> None:
    """Before: the whole text was read and tokenised (about 5x its size) before the limit
    was looked at; now the limit stops the read a block after it is passed."""
    path = tmp_path / f"big{suffix}"
    path.write_bytes(many_faces(suffix))
    msg, peak = read_capped(path, SMALL_BLOCK, "MAX_FACES=1000")
    assert peak < TEXT_BYTES // 4, peak
    assert re.fullmatch(rf"big\{suffix}: too many faces \(at least \d+ (triangles )?by line \d+; "
                        r"the limit is 1000\)", msg), msg


@pytest.mark.parametrize("filler", [b"\n", b"# a comment line, as exporters write them\n",
                                    b"vn 0 0 1\n"])
def test_sparse_obj_takes_memory_for_its_elements_not_its_size(
    tmp_path: Path, filler: bytes
) -> None:
    path = tmp_path / "sparse.obj"
    path.write_bytes(b"v 0 0 0\nv 1 0 0\n" + filler * (TEXT_BYTES // len(filler)) +
                     b"v 0 1 0\nf 1 2 -1\n")
    msg, peak = read_capped(path, SMALL_BLOCK)
    assert msg == "1 faces"
    assert peak < TEXT_BYTES // 2, peak  # before: at least the whole file, then its tokens


def test_ascii_ply_takes_memory_for_its_elements(tmp_path: Path) -> None:
    """An ASCII PLY whose rows are padded with blanks: memory follows the rows, not the
    bytes (before: every token and blank of the whole body was held at once)."""
    n = 4000
    rows = b"".join(b"%d 0 0%s\n" % (i, b" " * 2000) for i in range(n))
    faces = b"".join(b"3 0 %d %d\n" % (i, i + 1) for i in range(1, n - 1))
    head = (f"ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {n - 2}\nproperty list uchar int vertex_indices\n"
            "end_header\n").encode()
    path = tmp_path / "padded.ply"
    path.write_bytes(head + rows + faces)
    assert path.stat().st_size > TEXT_BYTES * 0.95
    msg, peak = read_capped(path, SMALL_BLOCK)
    assert msg == f"{n - 2} faces"
    assert peak < TEXT_BYTES // 4, peak


MODELS = Path(__file__).resolve().parent / "data" / "models"


def test_small_blocks_read_the_same_meshes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Block boundaries fall inside every kind of line; the result must not depend on them."""
    src = mio.read_mesh(MODELS / "spot.obj")
    mio.write_mesh(tmp_path / "spot.stl", src.vertices, src.faces)
    stl_text = ["solid s"]
    for t in src.vertices[src.faces]:  # test data, written once
        stl_text += ["facet normal 0 0 0", "outer loop", *(f"vertex {a} {b} {c}"
                     for a, b, c in t.tolist()), "endloop", "endfacet"]
    (tmp_path / "spot_ascii.stl").write_text("\n".join([*stl_text, "endsolid s"]) + "\n")
    n, m = src.vertices.shape[0], src.faces.shape[0]
    ply = [f"ply\nformat ascii 1.0\nelement vertex {n}\nproperty double x\nproperty double y\n"
           f"property double z\nelement face {m}\nproperty list uchar int vertex_indices\n"
           "end_header"]
    ply += [f"{a} {b} {c}" for a, b, c in src.vertices.tolist()]
    ply += [f"3 {a} {b} {c}" for a, b, c in src.faces]
    (tmp_path / "spot.ply").write_text("\n".join(ply) + "\n")
    paths = [MODELS / "spot.obj", tmp_path / "spot_ascii.stl", tmp_path / "spot.ply"]
    whole = [mio.read_mesh(p) for p in paths]
    monkeypatch.setattr(mio.limits, "TEXT_BLOCK", 997)
    for p, ref in zip(paths, whole, strict=True):
        got = mio.read_mesh(p)
        np.testing.assert_array_equal(got.vertices, ref.vertices, err_msg=p.name)
        np.testing.assert_array_equal(got.faces, ref.faces, err_msg=p.name)
    assert whole[0].faces.shape == whole[1].faces.shape == whole[2].faces.shape


def test_obj_across_blocks_keeps_line_numbers_and_relative_indices(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(mio.limits, "TEXT_BLOCK", 64)
    lines = ["# header comment", "v 0 0 0", "vn 0 0 1", "", "v 1 0 0", "v 0 1 0"]
    lines += ["# padding"] * 40 + ["f -3 -2 -1", "v 0 0 1", "f 1/1/1 2//2 4", "g part"]
    path = tmp_path / "m.obj"
    path.write_text("\n".join(lines) + "\n")
    mesh = mio.read_mesh(path)
    assert mesh.faces.shape == (2, 3)
    path.write_text("\n".join([*lines[:-1], "f 1 2 9", "v 2 2 2"]) + "\n")
    assert read_error(path) == ("m.obj: line 50: face refers to vertex 9, but the file has 5 "
                                "vertices")
    path.write_text("\n".join([*lines[:-1], "f -9 1 2", "f 1 2 3"]) + "\n")
    assert read_error(path) == ("m.obj: line 50: face refers to vertex -9, but only 4 vertices "
                                "precede it")
    path.write_text("\n".join([*lines, "v 1 nan 1", "f 1 2 3"]) + "\n")
    assert read_error(path) == ("m.obj: coordinates must be finite (vertex 5 on line 51 has "
                                "nan)")
    path.write_text("\n".join([*lines, "f /1 2 3"]) + "\n")
    assert read_error(path) == "m.obj: face index: '/1' is not a valid number"


def test_a_line_longer_than_the_limit_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(mio.limits, "TEXT_BLOCK", 64)
    monkeypatch.setattr(mio.limits, "MAX_TEXT_LINE", 1000)
    path = tmp_path / "long.obj"
    path.write_bytes(b"v 0 0 0\nv 1 0 0\nv 0 1 0\n# " + b"x" * 2000 + b"\nf 1 2 3\n")
    assert read_error(path) == "long.obj: a line is longer than 1000 bytes"
    path.write_bytes(b"v 0 0 0\nv 1 0 0\nv 0 1 0\n# " + b"x" * 900 + b"\nf 1 2 3")
    assert mio.read_mesh(path).faces.shape == (1, 3)  # long, within the limit, no last newline


def test_binary_ply_rows_of_mixed_sizes_in_chunks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Triangles and quads mixed (rows of 13 and 17 bytes), walked a few bytes at a time."""
    rng = np.random.default_rng(3)
    v = rng.random((50, 3)).astype("<f4")
    polys = [list(rng.choice(50, size=int(k), replace=False)) for k in rng.integers(3, 5, 200)]
    head = (b"ply\nformat binary_little_endian 1.0\nelement vertex 50\nproperty float x\n"
            b"property float y\nproperty float z\nelement face 200\n"
            b"property list uchar int vertex_indices\nend_header\n")
    body = b"".join(struct.pack(f"<B{len(p)}i", len(p), *p) for p in polys)
    path = tmp_path / "mixed.ply"
    path.write_bytes(head + v.tobytes() + body)
    ref = mio.read_mesh(path)
    assert 0.9 * sum(len(p) - 2 for p in polys) < ref.faces.shape[0]  # few repeats dropped
    monkeypatch.setattr(mio.limits, "WALK_CHUNK", 7)
    got = mio.read_mesh(path)
    np.testing.assert_array_equal(got.vertices, ref.vertices)
    np.testing.assert_array_equal(got.faces, ref.faces)
    path.write_bytes(head + v.tobytes() + body[:-3])
    assert "truncated or corrupt in element 'face'" in read_error(path)


def legacy_vtk(mode: str, npts: int, npolys: int, points: np.ndarray, cells: list[int]) -> bytes:
    head = f"# vtk DataFile Version 3.0\nx\n{mode}\nDATASET POLYDATA\nPOINTS {npts} float\n"
    size = npolys * 4
    if mode == "ASCII":
        pts = " ".join(map(str, points.ravel().tolist()))
        return (head + pts + f"\nPOLYGONS {npolys} {size}\n" + " ".join(map(str, cells)) +
                "\n").encode()
    return (head.encode() + points.astype(">f4").tobytes() + f"\nPOLYGONS {npolys} {size}\n"
            .encode() + np.array(cells, ">i4").tobytes() + b"\n")


@pytest.mark.parametrize("mode", ["ASCII", "BINARY"])
def test_legacy_vtk_counts_must_match_the_data(tmp_path: Path, mode: str) -> None:
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], dtype=float)
    two = [3, 0, 1, 2, 3, 1, 3, 2]
    path = tmp_path / "m.vtk"
    path.write_bytes(legacy_vtk(mode, 4, 2, pts, two))
    assert mio.read_mesh(path).faces.shape == (2, 3)
    path.write_bytes(legacy_vtk(mode, 4, 1, pts, two))
    assert read_error(path).startswith(
        "m.vtk: legacy VTK POLYGONS section has more data than its counts declare (then ")
    path.write_bytes(legacy_vtk(mode, 3, 2, pts, two))
    assert read_error(path).startswith(
        "m.vtk: legacy VTK POINTS section has more data than its counts declare (then ")
