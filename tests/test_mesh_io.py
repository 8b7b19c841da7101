"""Tests for marble_core.mesh_io: round trips, real models, crafted bad files, atomic writes."""

from __future__ import annotations

import math
import os
import signal
import struct
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from marble_core import mesh_io as mio
from marble_core import meshutil as mu

ROOT = Path(__file__).resolve().parents[1]
MODELS = Path(__file__).resolve().parent / "data" / "models"


def cube() -> tuple[np.ndarray, np.ndarray]:
    v = np.array(
        [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
        dtype=float,
    )
    q = np.array([[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [2, 3, 7, 6], [1, 2, 6, 5],
                  [0, 4, 7, 3]])
    return v, mu.triangulate_polygons(q)


CUBE_QUADS = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [2, 3, 7, 6], [1, 2, 6, 5], [0, 4, 7, 3]]


def sphere_mesh() -> tuple[np.ndarray, np.ndarray]:
    """Closed, outward-oriented convex mesh with irregular float coordinates."""
    from scipy.spatial import ConvexHull

    p = np.random.default_rng(7).normal(size=(200, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    f = ConvexHull(p).simplices.copy()
    n = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    inward = np.einsum("ij,ij->i", n, p[f].mean(axis=1)) < 0
    f[inward] = f[inward][:, [0, 2, 1]]
    return p * 3.7 + [1.5, -2.0, 0.25], f


def same_triangles(
    v1: np.ndarray, f1: np.ndarray, v2: np.ndarray, f2: np.ndarray, tol: float = 1e-6
) -> bool:
    """Same triangles (corner coordinates up to rotation of the corners) to ``tol``."""
    from scipy.spatial import cKDTree

    t1, t2 = v1[f1], v2[f2]
    if t1.shape != t2.shape:
        return False
    _, idx = cKDTree(t2.mean(axis=1)).query(t1.mean(axis=1))
    if np.unique(idx).size != idx.size:
        return False
    shifted = [np.roll(t2[idx], r, axis=1) for r in range(3)]
    err = np.min([np.abs(t1 - t).max(axis=(1, 2)) for t in shifted], axis=0)
    return bool(np.all(err <= tol))


# =========================================================================== writing + reading


@pytest.mark.parametrize("suffix", [".vtp", ".ply", ".obj", ".stl", ".VTP", ".Ply"])
def test_round_trip(tmp_path: Path, suffix: str) -> None:
    v, f = sphere_mesh()
    path = tmp_path / f"mesh{suffix}"
    mio.write_mesh(path, v, f)
    m = mio.read_mesh(path)
    assert m.faces.shape == f.shape
    assert same_triangles(v, f, m.vertices, m.faces)
    if suffix.lower() != ".stl":  # these keep vertex order and float64 precision
        np.testing.assert_allclose(m.vertices, v, atol=1e-6)
        np.testing.assert_array_equal(m.faces, f)
    assert m.volume == pytest.approx(mu.signed_volume(v, f), rel=1e-6)
    assert sorted(os.listdir(tmp_path)) == [path.name]


def test_round_trip_colours_ply_obj_glb(tmp_path: Path) -> None:
    import trimesh

    v, f = sphere_mesh()
    colors = np.random.default_rng(3).integers(0, 256, size=(len(v), 3), dtype=np.uint8)
    for suffix in (".ply", ".glb"):
        path = tmp_path / f"c{suffix}"
        mio.write_mesh(path, v, f, colors=colors)
        loaded = trimesh.load(path, process=False, force="mesh")  # independent reader
        assert loaded.faces.shape == f.shape
        np.testing.assert_allclose(loaded.vertices, v, atol=1e-6)
        np.testing.assert_array_equal(loaded.visual.vertex_colors[:, :3], colors)
    path = tmp_path / "c.obj"
    mio.write_mesh(path, v, f, colors=colors / 255.0)
    rows = [ln.split() for ln in path.read_text().splitlines() if ln.startswith("v ")]
    rgb = np.array([r[4:7] for r in rows], dtype=float)
    np.testing.assert_allclose(rgb * 255, colors, atol=0.01)
    np.testing.assert_allclose(mio.read_mesh(path).vertices, v, atol=1e-12)


def test_vtp_arrays_exact_dtypes(tmp_path: Path) -> None:
    v, f = sphere_mesh()
    n, m = len(v), len(f)
    rng = np.random.default_rng(0)
    point_arrays = {
        "rest_position": v * 2.0,
        "object_id": rng.integers(0, 5, n).astype(np.int32),
        "weight32": rng.random(n).astype(np.float32),
        "big": rng.integers(-(2**40), 2**40, n).astype(np.int64),
        "small": rng.integers(-100, 100, n).astype(np.int8),
        "u16": rng.integers(0, 60000, (n, 2)).astype(np.uint16),
    }
    cell_arrays = {"object_id": np.arange(m, dtype=np.int32), "uv": rng.random((m, 2))}
    colors = rng.integers(0, 256, (n, 3)).astype(np.uint8)
    path = tmp_path / "scene.vtp"
    mio.write_mesh(path, v, f, colors=colors, point_arrays=point_arrays, cell_arrays=cell_arrays)
    mesh, pa, ca = mio.read_vtp_arrays(path)
    np.testing.assert_array_equal(mesh.vertices, v)
    np.testing.assert_array_equal(mesh.faces, f)
    assert set(pa) == set(point_arrays) | {"color"}
    for name, arr in {**point_arrays, "color": colors}.items():
        assert pa[name].dtype == arr.dtype, name
        np.testing.assert_array_equal(pa[name], arr)
    assert set(ca) == set(cell_arrays)
    for name, arr in cell_arrays.items():
        assert ca[name].dtype == arr.dtype, name
        np.testing.assert_array_equal(ca[name], arr)


def test_vtp_from_vtk_with_quads_and_strips(tmp_path: Path) -> None:
    """A VTP written by VTK itself (independent writer): polygons and strips, cell data."""
    from vtkmodules.util import numpy_support as ns
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
    from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter

    v, _ = cube()
    pts = vtkPoints()
    pts.SetData(ns.numpy_to_vtk(v, deep=True))
    polys = vtkCellArray()
    for q in CUBE_QUADS[:4]:
        polys.InsertNextCell(4, q)
    strips = vtkCellArray()  # the last two cube faces as 4-point strips
    for q in CUBE_QUADS[4:]:
        strips.InsertNextCell(4, [q[1], q[2], q[0], q[3]])
    lines = vtkCellArray()
    lines.InsertNextCell(2, [0, 6])
    pd = vtkPolyData()
    pd.SetPoints(pts)
    pd.SetPolys(polys)
    pd.SetStrips(strips)
    pd.SetLines(lines)
    cid = ns.numpy_to_vtk(np.array([100, 0, 1, 2, 3, 4, 5], dtype=np.int32), deep=True)
    cid.SetName("cid")
    pd.GetCellData().AddArray(cid)
    w = vtkXMLPolyDataWriter()
    w.SetFileName(str(tmp_path / "q.vtp"))
    w.SetInputData(pd)
    assert w.Write() == 1
    m = mio.read_mesh(tmp_path / "q.vtp")
    assert m.faces.shape == (12, 3)
    assert m.closed
    assert m.volume == pytest.approx(1.0)
    mesh, _, ca = mio.read_vtp_arrays(tmp_path / "q.vtp")
    # cells are ordered lines, polys, strips: the line (100) is not a triangle
    np.testing.assert_array_equal(ca["cid"], np.repeat([0, 1, 2, 3, 4, 5], 2))


@pytest.mark.parametrize("binary", [False, True])
@pytest.mark.parametrize("version", [42, 51])
def test_legacy_vtk_from_vtk_writer(tmp_path: Path, binary: bool, version: int) -> None:
    from vtkmodules.util import numpy_support as ns
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
    from vtkmodules.vtkIOLegacy import vtkPolyDataWriter

    v, _ = cube()
    pts = vtkPoints()
    pts.SetData(ns.numpy_to_vtk(v * 2.0 - 0.3, deep=True))
    polys = vtkCellArray()
    for q in CUBE_QUADS[:5]:
        polys.InsertNextCell(4, q)
    q = CUBE_QUADS[5]
    polys.InsertNextCell(3, q[:3])
    polys.InsertNextCell(3, [q[0], q[2], q[3]])
    pd = vtkPolyData()
    pd.SetPoints(pts)
    pd.SetPolys(polys)
    arr = ns.numpy_to_vtk(np.arange(8, dtype=np.float32), deep=True)
    arr.SetName("scalar")
    pd.GetPointData().AddArray(arr)
    w = vtkPolyDataWriter()
    w.SetFileName(str(tmp_path / "c.vtk"))
    w.SetInputData(pd)
    w.SetFileVersion(version)
    if binary:
        w.SetFileTypeToBinary()
    assert w.Write() == 1
    m = mio.read_mesh(tmp_path / "c.vtk")
    assert m.faces.shape == (12, 3)
    assert m.closed
    assert m.volume == pytest.approx(8.0)
    np.testing.assert_allclose(m.vertices, v * 2.0 - 0.3, atol=1e-6)


def test_obj_parser_features(tmp_path: Path) -> None:
    text = """# cube with the usual OBJ furniture
mtllib cube.mtl
o Cube
v 0 0 0
v 1 0 0
v 1 1 0 1.0
v 0 1 0 0.5 0.5 0.5
vt 0 0
vt 1 0
vn 0 0 1
g bottom
usemtl stone
s off
f 1/1 4/2 3/1 2/2
v 0 0 1
v 1 0 1
v 1 1 1
v 0 1 1
f -4//1 -3//1 -2//1 -1//1  # top, relative indices
f 1/1/1 2/2/1 6/2/1 5/1/1
f 3 4 8 7
f 2 3 7
f 2 7 6
f 1 5 8 4
"""
    path = tmp_path / "cube.obj"
    path.write_text(text)
    m = mio.read_mesh(path)
    v, _ = cube()
    np.testing.assert_array_equal(m.vertices, v)
    assert m.faces.shape == (12, 3)
    assert m.closed and m.volume == pytest.approx(1.0)
    assert m.area == pytest.approx(6.0)


def test_ply_written_by_trimesh(tmp_path: Path) -> None:
    import trimesh

    v, f = sphere_mesh()
    for encoding in ("ascii", "binary"):
        path = tmp_path / f"t_{encoding}.ply"
        path.write_bytes(trimesh.Trimesh(v, f, process=False).export(
            file_type="ply", encoding=encoding))
        m = mio.read_mesh(path)
        np.testing.assert_allclose(m.vertices, v, atol=1e-6)
        np.testing.assert_array_equal(m.faces, f)


def ply_binary(
    v: np.ndarray,
    polys: list[list[int]],
    endian: str = "<",
    *,
    nv: int | None = None,
    nf: int | None = None,
    extra: bool = False,
) -> bytes:
    """Binary PLY with float32 x y z (+ float nx), uchar-count int lists (+ uchar flag)."""
    fmt = "binary_little_endian" if endian == "<" else "binary_big_endian"
    head = ["ply", f"format {fmt} 1.0", "comment crafted", f"element vertex {nv or len(v)}",
            "property float x", "property float y", "property float z"]
    if extra:
        head.append("property float nx")
    head += [f"element face {len(polys) if nf is None else nf}",
             "property list uchar int vertex_indices"]
    if extra:
        head.append("property uchar flag")
    body = b""
    for p in v:
        body += struct.pack(f"{endian}3f", *p) + (struct.pack(f"{endian}f", 9.0) if extra else b"")
    for poly in polys:
        body += struct.pack(f"{endian}B{len(poly)}i", len(poly), *poly)
        body += b"\x07" if extra else b""
    return ("\n".join([*head, "end_header"]) + "\n").encode() + body


def ply_ascii(v: list[str], polys: list[str], nv: int | None = None, nf: int | None = None,
              fmt: str = "ascii") -> bytes:
    head = ["ply", f"format {fmt} 1.0", f"element vertex {len(v) if nv is None else nv}",
            "property float x", "property float y", "property float z",
            f"element face {len(polys) if nf is None else nf}",
            "property list uchar int vertex_indices", "end_header"]
    return ("\n".join(head + v + polys) + "\n").encode()


@pytest.mark.parametrize("endian", ["<", ">"])
@pytest.mark.parametrize("extra", [False, True])
def test_ply_binary_mixed_polygons(tmp_path: Path, endian: str, extra: bool) -> None:
    v, _ = cube()
    q = CUBE_QUADS
    polys = [q[0], q[1], q[2][:3], [q[2][0], q[2][2], q[2][3]], q[3], q[4], q[5]]
    path = tmp_path / "mixed.ply"
    path.write_bytes(ply_binary(v, polys, endian, extra=extra))
    m = mio.read_mesh(path)
    assert m.faces.shape == (12, 3)
    assert m.closed and m.volume == pytest.approx(1.0)


def test_ply_ascii_quads(tmp_path: Path) -> None:
    v, _ = cube()
    lines = [" ".join(map(str, p)) for p in v]
    polys = ["4 " + " ".join(map(str, q)) for q in CUBE_QUADS]
    path = tmp_path / "q.ply"
    path.write_bytes(ply_ascii(lines, polys))
    m = mio.read_mesh(path)
    assert m.faces.shape == (12, 3) and m.volume == pytest.approx(1.0)


def test_stl_ascii_and_binary(tmp_path: Path) -> None:
    import trimesh

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    facets = "".join(
        "facet normal 0 0 0\n outer loop\n"
        + "".join(f"  vertex {x} {y} {z}\n" for x, y, z in v[t])
        + " endloop\nendfacet\n"
        for t in f
    )
    path = tmp_path / "tet.stl"
    path.write_text(f"solid tet\n{facets}endsolid tet\n")
    m = mio.read_mesh(path)
    assert m.vertices.shape == (4, 3) and m.faces.shape == (4, 3)
    assert m.closed and m.volume == pytest.approx(1 / 6)
    out = tmp_path / "tet_bin.stl"
    mio.write_mesh(out, v, f)
    assert out.stat().st_size == 84 + 50 * 4
    other = trimesh.load(out, process=False)  # independent reader of our binary STL
    assert other.volume == pytest.approx(1 / 6)
    assert mio.read_mesh(out).volume == pytest.approx(1 / 6)


def test_trimesh_properties_open_and_closed() -> None:
    v, f = cube()
    closed = mio.validate_mesh_arrays(v, f, source="cube")
    assert closed.closed and closed.volume == pytest.approx(1.0) and closed.area == 6.0
    opened = mio.validate_mesh_arrays(v, f[:-1], source="cube")
    assert not opened.closed and opened.volume is None
    assert opened.area == pytest.approx(5.5)


# =========================================================================== real models


def test_real_models() -> None:
    spot = mio.read_mesh(MODELS / "spot.obj")
    assert spot.vertices.shape == (2930, 3) and spot.faces.shape == (5856, 3)
    assert spot.closed and spot.volume is not None and spot.volume > 0
    assert mu.euler_characteristic(len(spot.vertices), spot.faces) == 2

    bunny = mio.read_mesh(MODELS / "stanford-bunny.obj")
    assert bunny.vertices.shape == (34834, 3) and bunny.faces.shape == (69451, 3)
    assert not bunny.closed and bunny.volume is None
    assert len(mu.boundary_loops(bunny.faces)) > 0

    closed = mio.read_mesh(MODELS / "bunny-closed.obj")
    assert closed.vertices.shape == (34817, 3) and closed.faces.shape == (69630, 3)
    assert closed.closed
    assert closed.volume == pytest.approx(5.372, rel=1e-3)

    arm = mio.read_mesh(MODELS / "armadillo.obj")
    assert arm.vertices.shape == (49990, 3) and arm.faces.shape == (99976, 3)
    assert arm.closed and arm.volume is not None and arm.volume > 0
    assert mu.euler_characteristic(len(arm.vertices), arm.faces) == 2


def test_real_model_volume_matches_trimesh() -> None:
    import trimesh

    ref = trimesh.load(MODELS / "spot.obj", process=False, force="mesh")  # unwelded, UV seams
    spot = mio.read_mesh(MODELS / "spot.obj")
    assert spot.volume == pytest.approx(ref.volume, rel=1e-9)
    assert spot.area == pytest.approx(ref.area, rel=1e-9)


# =========================================================================== validation


def test_validate_messages() -> None:
    v, f = cube()
    bad = v.copy()
    bad[3, 1] = np.nan
    with pytest.raises(mio.MeshError) as e:
        mio.validate_mesh_arrays(bad, f, source="bad.ply")
    assert str(e.value) == "bad.ply: coordinates must be finite (vertex 3 has nan)"
    bad[3, 1] = -np.inf
    with pytest.raises(mio.MeshError, match=r"vertex 3 has -inf"):
        mio.validate_mesh_arrays(bad, f, source="bad.ply")
    ff = f.copy()
    ff[5, 2] = 99
    with pytest.raises(mio.MeshError) as e:
        mio.validate_mesh_arrays(v, ff, source="bad.obj")
    assert str(e.value) == "bad.obj: face 5 refers to vertex 99, but the mesh has 8 vertices"
    for verts, faces, needle in [
        (v, f.astype(float), "integer"),
        (v[:, :2], f, "shape"),
        (v, f[:, :2], "shape"),
        (v, f[:0], "no faces"),
        (v[:0], f, "no vertices"),
        (v, -f, "refers to vertex"),
        (v.astype(complex), f, "real"),
        ([[0, 0], [1]], f, "numeric"),
    ]:
        with pytest.raises(mio.MeshError, match=needle):
            mio.validate_mesh_arrays(verts, faces, source="x")
    assert isinstance(mio.MeshError("a"), ValueError)


def test_max_faces_limit(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    v, f = cube()
    monkeypatch.setattr(mio.limits, "MAX_FACES", 11)
    with pytest.raises(mio.MeshError, match="too many faces"):
        mio.validate_mesh_arrays(v, f, source="x")
    path = tmp_path / "c.obj"
    path.write_text("".join(f"v {a} {b} {c}\n" for a, b, c in v) +
                    "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f))
    with pytest.raises(mio.MeshError, match="c.obj: too many faces"):
        mio.read_mesh(path)


def test_file_size_limit(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(mio.limits, "MAX_FILE_BYTES", 1000)
    with pytest.raises(mio.MeshError, match="spot.obj: file is too large"):
        mio.read_mesh(MODELS / "spot.obj")


def test_import_is_light() -> None:
    code = (
        "import sys, marble_core, marble_core.meshutil, marble_core.mesh_io\n"
        "heavy = [m for m in ('vtk', 'vtkmodules', 'pyvista', 'trimesh', 'PySide6', 'scipy')"
        " if m in sys.modules]\n"
        "print(heavy)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"


# =========================================================================== crafted bad files

TRI = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"


def vtp(offsets: str, conn: str, pts: str = "0 0 0 1 0 0 0 1 0", npts: int = 3,
        npolys: int | None = None, nlines: int = 0, lines: str = "") -> bytes:
    npolys = len(offsets.split()) if npolys is None else npolys
    line_xml = (
        f'<Lines><DataArray type="Int64" Name="connectivity" format="ascii">{lines}</DataArray>'
        f'<DataArray type="Int64" Name="offsets" format="ascii">{nlines * 2}</DataArray></Lines>'
        if nlines else ""
    )
    return f"""<?xml version="1.0"?>
<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" header_type="UInt64">
<PolyData><Piece NumberOfPoints="{npts}" NumberOfVerts="0" NumberOfLines="{nlines}"
 NumberOfStrips="0" NumberOfPolys="{npolys}">
<Points><DataArray type="Float32" NumberOfComponents="3" format="ascii">{pts}</DataArray></Points>
{line_xml}
<Polys><DataArray type="Int64" Name="connectivity" format="ascii">{conn}</DataArray>
<DataArray type="Int64" Name="offsets" format="ascii">{offsets}</DataArray></Polys>
</Piece></PolyData></VTKFile>""".encode()


def legacy(points: str, cells: str, npts: int = 3, mode: str = "ASCII",
           dataset: str = "POLYDATA") -> bytes:
    return (f"# vtk DataFile Version 3.0\ncrafted\n{mode}\nDATASET {dataset}\n"
            f"POINTS {npts} float\n{points}\n{cells}\n").encode()


def stl_binary(n_declared: int, n_written: int, nan: bool = False) -> bytes:
    tri = np.zeros(n_written, dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    tri["v"] = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    if nan and n_written:
        tri["v"][0, 1, 2] = np.nan
    return b"\0" * 80 + struct.pack("<I", n_declared) + tri.tobytes()


_V3 = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=float)
_GARBAGE = np.random.default_rng(42).integers(0, 256, 4000, dtype=np.uint8).tobytes()
_GOOD_BIN_PLY = ply_binary(_V3, [[0, 1, 2]] * 40)

def vtp_bad_block_header(field: int, value: int) -> Callable[[Path], bytes]:
    """A valid compressed VTP written by write_mesh, one number of a block header replaced.

    field 0: number of blocks, 1: block size, 3: compressed size of the first block.
    """

    def make(folder: Path) -> bytes:
        v = np.random.default_rng(5).random((50, 3))
        mio.write_mesh(folder / f"src{field}.vtp", v, np.array([[0, 1, 2], [3, 4, 5]]))
        data = bytearray((folder / f"src{field}.vtp").read_bytes())
        (folder / f"src{field}.vtp").unlink()
        start = data.index(b"_", data.index(b"<AppendedData")) + 1  # points array header
        data[start + 8 * field:start + 8 * field + 8] = struct.pack("<Q", value)
        return bytes(data)

    return make


BAD_FILES: list[tuple[str, str, bytes | Callable[[Path], bytes], str]] = [
    # id, file name, content, expected fragment of the message
    ("obj-index-high", "bad.obj", (TRI + "f 1 2 4\n").encode(), "refers to vertex 4"),
    ("obj-index-negative", "bad.obj", (TRI + "f -1 -2 -4\n").encode(), "refers to vertex -4"),
    ("obj-index-zero", "bad.obj", (TRI + "f 0 1 2\n").encode(), "index 0"),
    ("obj-index-huge", "bad.obj", (TRI + "f 1 2 99999999999999999999\n").encode(), "number"),
    ("obj-nan", "bad.obj", (TRI + "v nan 0 0\nf 1 2 4\n").encode(), "finite"),
    ("obj-inf", "bad.obj", ("v 0 0 inf\n" + TRI + "f 1 2 3\n").encode(), "finite"),
    ("obj-empty", "empty.obj", b"", "empty"),
    ("obj-comments-only", "c.obj", b"# nothing here\n\n", "no vertices"),
    ("obj-no-faces", "nf.obj", TRI.encode(), "no faces"),
    ("obj-two-index-face", "two.obj", (TRI + "f 1 2\n").encode(), "at least 3"),
    ("obj-bad-token", "tok.obj", (TRI + "f 1 2 x\n").encode(), "not a valid number"),
    ("obj-short-vertex", "sv.obj", b"v 1 2\nv 0 0 0\nv 1 1 1\nf 1 2 3\n", "3 coordinates"),
    ("obj-degenerate-only", "deg.obj", (TRI + "f 1 1 2\n").encode(), "degenerate"),
    ("obj-garbage", "garbage.obj", _GARBAGE, "garbage.obj: "),
    ("ply-ascii-index-high", "bad.ply",
     ply_ascii(["0 0 0", "1 0 0", "0 1 0"], ["3 0 1 7"]), "refers to vertex 7"),
    ("ply-ascii-index-negative", "bad.ply",
     ply_ascii(["0 0 0", "1 0 0", "0 1 0"], ["3 0 1 -1"]), "refers to vertex -1"),
    ("ply-ascii-nan", "bad.ply",
     ply_ascii(["0 0 0", "1 nan 0", "0 1 0"], ["3 0 1 2"]), "vertex 1 has nan"),
    ("ply-ascii-two-index-face", "bad.ply",
     ply_ascii(["0 0 0", "1 0 0", "0 1 0"], ["2 0 1"]), "at least 3"),
    ("ply-ascii-zero-faces", "bad.ply", ply_ascii(["0 0 0", "1 0 0", "0 1 0"], []), "no faces"),
    ("ply-ascii-missing-rows", "bad.ply",
     ply_ascii(["0 0 0", "1 0 0", "0 1 0"], ["3 0 1 2"], nf=5), "truncated"),
    ("ply-ascii-short-list", "bad.ply",
     ply_ascii(["0 0 0", "1 0 0", "0 1 0"], ["3 0 1"]), "too few values"),
    ("ply-ascii-long-face-row", "bad.ply",
     ply_ascii(["0 0 0", "1 0 0", "0 1 0"], ["3 0 1 2 5"]), "more values than its properties"),
    ("ply-ascii-long-vertex-row", "bad.ply",
     ply_ascii(["0 0 0 7", "1 0 0", "0 1 0"], ["3 0 1 2"]), "more values than its properties"),
    ("ply-binary-index-high", "bad.ply", ply_binary(_V3, [[0, 1, 3]]), "refers to vertex 3"),
    ("ply-binary-index-negative", "bad.ply", ply_binary(_V3, [[0, -7, 1]]),
     "refers to vertex -7"),
    ("ply-binary-big-endian-index", "bad.ply", ply_binary(_V3, [[0, 1, 2**20]], ">"),
     f"refers to vertex {2**20}"),
    ("ply-binary-nan", "bad.ply",
     ply_binary(np.array([[0, 0, 0], [1, 0, 0], [0, np.inf, 0]]), [[0, 1, 2]]),
     "vertex 2 has inf"),
    ("ply-binary-truncated", "trunc.ply", _GOOD_BIN_PLY[:-30], "truncated"),
    ("ply-binary-truncated-vertices", "trunc.ply", _GOOD_BIN_PLY[:-500], "truncated"),
    ("ply-binary-huge-count", "huge.ply", ply_binary(_V3, [[0, 1, 2]], nv=4_000_000_000),
     "too many vertices"),
    ("ply-binary-two-index-face", "two.ply", ply_binary(_V3, [[0, 1]]), "at least 3"),
    ("ply-garbage", "g.ply", b"ply\n" + _GARBAGE, "end_header"),
    ("ply-not-ply", "g.ply", _GARBAGE, "not a PLY file"),
    ("ply-bad-header", "h.ply", b"ply\nformat ascii 1.0\nelement vertex -3\nend_header\n",
     "bad PLY header"),
    ("stl-truncated", "trunc.stl", stl_binary(10, 3), "truncated"),
    ("stl-zero-faces", "zero.stl", stl_binary(0, 0), "no faces"),
    ("stl-nan", "nan.stl", stl_binary(2, 2, nan=True), "finite"),
    ("stl-ascii-nan", "nan.stl",
     b"solid x\nfacet normal 0 0 0\nouter loop\nvertex 0 0 0\nvertex nan 0 0\nvertex 0 1 0\n"
     b"endloop\nendfacet\nendsolid x\n", "finite"),
    ("stl-ascii-two-vertex-facet", "two.stl",
     b"solid x\nfacet normal 0 0 0\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nendloop\nendfacet\n"
     b"endsolid x\n", "3 vertices"),
    ("stl-garbage", "g.stl", _GARBAGE, "g.stl: "),
    ("stl-tiny", "t.stl", b"abc", "not an STL"),
    ("vtk-index-high", "bad.vtk", legacy("0 0 0 1 0 0 0 1 0", "POLYGONS 1 4\n3 0 1 99"),
     "refers to vertex 99"),
    ("vtk-index-negative", "bad.vtk", legacy("0 0 0 1 0 0 0 1 0", "POLYGONS 1 4\n3 0 -1 2"),
     "refers to vertex -1"),
    ("vtk-count-overrun", "bad.vtk", legacy("0 0 0 1 0 0 0 1 0", "POLYGONS 2 4\n9 0 1 2"),
     "do not add up"),
    ("vtk-negative-count", "bad.vtk", legacy("0 0 0 1 0 0 0 1 0", "POLYGONS 1 4\n-5 0 1 2"),
     "do not add up"),
    ("vtk-huge-points", "bad.vtk",
     legacy("0 0 0 1 0 0 0 1 0", "POLYGONS 1 4\n3 0 1 2", npts=99_999_999_999), "too many"),
    ("vtk-nan", "bad.vtk", legacy("0 0 0 nan 0 0 0 1 0", "POLYGONS 1 4\n3 0 1 2"), "finite"),
    ("vtk-lines-only", "lines.vtk", legacy("0 0 0 1 0 0 0 1 0", "LINES 1 3\n2 0 1"),
     "no polygons"),
    ("vtk-two-index-polygon", "two.vtk", legacy("0 0 0 1 0 0 0 1 0", "POLYGONS 1 3\n2 0 1"),
     "at least 3"),
    ("vtk-new-offsets-bad", "off.vtk",
     legacy("0 0 0 1 0 0 0 1 0",
            "POLYGONS 2 3\nOFFSETS vtktypeint64\n0 7\nCONNECTIVITY vtktypeint64\n0 1 2"),
     "offsets"),
    ("vtk-binary-truncated", "bin.vtk",
     b"# vtk DataFile Version 3.0\nx\nBINARY\nDATASET POLYDATA\nPOINTS 3 float\n\x00\x00",
     "truncated"),
    ("vtk-unstructured", "ug.vtk",
     legacy("0 0 0 1 0 0 0 1 0", "CELLS 1 4\n3 0 1 2", dataset="UNSTRUCTURED_GRID"),
     "POLYDATA"),
    ("vtk-garbage", "g.vtk", _GARBAGE, "not a legacy VTK file"),
    ("vtp-index-high", "bad.vtp", vtp("3", "0 1 99"), "refers to vertex 99"),
    ("vtp-index-negative", "bad.vtp", vtp("3", "0 -1 2"), "refers to vertex -1"),
    ("vtp-offsets-overrun", "bad.vtp", vtp("30", "0 1 2"), "bad.vtp: "),
    ("vtp-offsets-decreasing", "bad.vtp", vtp("3 1", "0 1 2"), "bad.vtp: "),
    ("vtp-huge-polys", "huge.vtp", vtp("3", "0 1 2", npolys=100_000_000_000), "too large"),
    ("vtp-huge-points", "huge.vtp", vtp("3", "0 1 2", npts=1_000_000_000), "too large"),
    ("vtp-nan", "nan.vtp", vtp("3", "0 1 2", pts="0 0 0 nan 0 0 0 1 0"), "finite"),
    ("vtp-lines-only", "lines.vtp", vtp("", "", npolys=0, nlines=1, lines="0 1"),
     "no polygons"),
    ("vtp-two-index-polygon", "two.vtp", vtp("2", "0 1"), "at least 3"),
    ("vtp-garbage", "g.vtp", _GARBAGE, "not a VTK XML file"),
    ("vtp-broken-xml", "x.vtp", vtp("3", "0 1 2")[:-40], "x.vtp: "),
    ("vtp-not-polydata", "ug.vtp", b'<?xml version="1.0"?><VTKFile type="UnstructuredGrid">'
     b"</VTKFile>", "PolyData"),
    ("vtp-block-count-huge", "blk.vtp", vtp_bad_block_header(0, 2**40), "corrupt binary"),
    ("vtp-block-size-huge", "blk.vtp", vtp_bad_block_header(1, 2**50), "corrupt binary"),
    ("vtp-block-bytes-huge", "blk.vtp", vtp_bad_block_header(3, 2**50), "corrupt binary"),
    ("vtp-truncated", "cut.vtp", lambda d: vtp_bad_block_header(3, 1191)(d)[:-200], "cut.vtp: "),
    ("unknown-suffix", "mesh.xyz", b"v 0 0 0\n", "unsupported file type '.xyz'"),
    ("no-suffix", "mesh", b"v 0 0 0\n", "unsupported file type"),
]

CHECK_SCRIPT = r"""
import sys
from marble_core.mesh_io import MeshError, read_mesh
try:
    read_mesh(sys.argv[1])
except MeshError as exc:
    print("MESHERROR " + str(exc))
    sys.exit(0)
print("NO ERROR")
sys.exit(3)
"""

# Fork server: one interpreter imports everything once, then reads each file in a forked child
# process, so a crash (segfault, abort) in one read shows up as that case's signal status.
FORK_SCRIPT = r"""
import os, sys
from marble_core.mesh_io import MeshError, read_mesh
import vtkmodules.vtkIOXML  # warm the import so that every child starts ready

for path in sys.argv[1:]:
    pid = os.fork()
    if pid == 0:
        err = os.open(path + ".err", os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
        os.dup2(err, 2)
        try:
            read_mesh(path)
            text, code = "NO ERROR", 3
        except MeshError as exc:
            text, code = "MESHERROR " + str(exc), 0
        except BaseException as exc:
            text, code = f"OTHER {type(exc).__name__}: {exc}", 4
        with open(path + ".out", "w") as fh:
            fh.write(text + "\n")
        sys.stderr.flush()
        os._exit(code)
    _, status = os.waitpid(pid, 0)
    with open(path + ".status", "w") as fh:
        fh.write(str(status))
"""


@pytest.fixture(scope="module")
def bad_file_results(
    tmp_path_factory: pytest.TempPathFactory,
) -> dict[str, tuple[int, str, str]]:
    """Read every crafted file in its own process: id -> (exit code or -signal, out, err)."""
    base = tmp_path_factory.mktemp("bad")
    jobs = {}
    for case_id, name, content, _ in BAD_FILES:
        folder = base / case_id
        folder.mkdir()
        (folder / name).write_bytes(content(folder) if callable(content) else content)
        jobs[case_id] = folder / name
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    results = {}
    if hasattr(os, "fork"):
        res = subprocess.run([sys.executable, "-c", FORK_SCRIPT, *map(str, jobs.values())],
                             cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)
        assert res.returncode == 0, res.stderr[-3000:]
        for case_id, path in jobs.items():
            status = int(Path(f"{path}.status").read_text())
            code = os.waitstatus_to_exitcode(status)
            out = Path(f"{path}.out").read_text() if code >= 0 else ""
            results[case_id] = (code, out, Path(f"{path}.err").read_text())
        return results
    for case_id, path in jobs.items():  # no fork: one interpreter per file
        res = subprocess.run([sys.executable, "-c", CHECK_SCRIPT, str(path)], cwd=ROOT,
                             capture_output=True, text=True, timeout=120, env=env)
        results[case_id] = (res.returncode, res.stdout, res.stderr)
    return results


@pytest.mark.parametrize(
    ("case_id", "name", "needle"),
    [(c[0], c[1], c[3]) for c in BAD_FILES],
    ids=[c[0] for c in BAD_FILES],
)
def test_bad_file_gives_one_line_mesh_error(
    bad_file_results: dict[str, tuple[int, str, str]], case_id: str, name: str, needle: str
) -> None:
    rc, out, err = bad_file_results[case_id]
    assert rc == 0, f"rc={rc} (negative: killed by a signal)\n{out}\n{err[-3000:]}"
    lines = out.splitlines()
    assert len(lines) == 1 and lines[0].startswith("MESHERROR "), out
    msg = lines[0][len("MESHERROR "):]
    assert msg.startswith(f"{name}: "), msg
    assert needle.lower() in msg.lower(), msg
    assert err == "", err[-2000:]  # VTK's own error printing is silenced


def test_fork_runner_reports_crashes(tmp_path: Path) -> None:
    """The harness itself detects a crash: run FORK_SCRIPT against a fake marble_core whose
    read_mesh segfaults on one file and raises MeshError on the other."""
    if not hasattr(os, "fork"):
        pytest.skip("needs os.fork")
    pkg = tmp_path / "fake" / "marble_core"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "mesh_io.py").write_text(
        "import os, signal\n"
        "class MeshError(ValueError):\n    pass\n"
        "def read_mesh(path):\n"
        "    if path.endswith('crash.obj'):\n        os.kill(os.getpid(), signal.SIGSEGV)\n"
        "    raise MeshError(os.path.basename(path) + ': fine')\n"
    )
    files = [tmp_path / "crash.obj", tmp_path / "ok.obj"]
    for f in files:
        f.write_text("x")
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "fake")}
    res = subprocess.run([sys.executable, "-c", FORK_SCRIPT, *map(str, files)], env=env,
                         cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    crash = os.waitstatus_to_exitcode(int(Path(f"{files[0]}.status").read_text()))
    ok = os.waitstatus_to_exitcode(int(Path(f"{files[1]}.status").read_text()))
    assert crash == -signal.SIGSEGV
    assert ok == 0 and Path(f"{files[1]}.out").read_text() == "MESHERROR ok.obj: fine\n"


def test_missing_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(mio.MeshError) as e:
        mio.read_mesh(tmp_path / "nothere.obj")
    assert str(e.value) == "nothere.obj: file not found"
    (tmp_path / "dir.ply").mkdir()
    with pytest.raises(mio.MeshError, match="dir.ply: is a directory"):
        mio.read_mesh(tmp_path / "dir.ply")


def test_read_vtp_arrays_rejects_other_suffix(tmp_path: Path) -> None:
    path = tmp_path / "a.obj"
    path.write_text(TRI + "f 1 2 3\n")
    with pytest.raises(mio.MeshError, match="a.obj: read_vtp_arrays needs a .vtp file"):
        mio.read_vtp_arrays(path)


# =========================================================================== atomic writes


@pytest.mark.parametrize("suffix", [".vtp", ".ply", ".obj", ".stl", ".glb"])
def test_write_failure_leaves_target_unchanged(tmp_path: Path, suffix: str) -> None:
    v, f = cube()
    target = tmp_path / f"out{suffix}"
    target.write_bytes(b"previous content")
    bad_v = v.copy()
    bad_v[2, 0] = np.inf
    bad_f = f.copy()
    bad_f[0, 0] = 8
    cases = [
        dict(vertices=bad_v, faces=f),
        dict(vertices=v, faces=bad_f),
        dict(vertices=v, faces=f, colors=np.zeros((3, 3), np.uint8)),
        dict(vertices=v, faces=f, colors=np.full((8, 3), 2.0)),
    ]
    if suffix == ".vtp":
        cases += [
            dict(vertices=v, faces=f, point_arrays={"a": np.zeros(7)}),
            dict(vertices=v, faces=f, cell_arrays={"b": np.zeros(12, dtype=bool)}),
            dict(vertices=v, faces=f, point_arrays={"": np.zeros(8)}),
        ]
    for kwargs in cases:
        with pytest.raises(mio.MeshError) as e:
            mio.write_mesh(target, **kwargs)
        assert str(e.value).startswith(f"out{suffix}: ")
        assert "\n" not in str(e.value)
        assert target.read_bytes() == b"previous content"
    assert sorted(os.listdir(tmp_path)) == [target.name]


def test_write_failure_during_replace_cleans_up(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    v, f = cube()
    target = tmp_path / "keep.vtp"
    target.write_bytes(b"old")

    def broken_replace(src: object, dst: object) -> None:
        assert Path(str(src)).exists()  # the complete temporary file exists at this point
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(mio.MeshError, match="keep.vtp: cannot write file .*No space left"):
        mio.write_mesh(target, v, f)
    assert target.read_bytes() == b"old"
    assert sorted(os.listdir(tmp_path)) == ["keep.vtp"]


def test_write_replaces_existing_and_bad_suffix(tmp_path: Path) -> None:
    v, f = cube()
    target = tmp_path / "m.ply"
    target.write_bytes(b"old")
    mio.write_mesh(target, v, f)
    assert mio.read_mesh(target).volume == pytest.approx(1.0)
    with pytest.raises(mio.MeshError, match="m.fbx: unsupported file type '.fbx'"):
        mio.write_mesh(tmp_path / "m.fbx", v, f)
    with pytest.raises(mio.MeshError, match="m.obj: cannot write"):
        mio.write_mesh(tmp_path / "missing-dir" / "m.obj", v, f)
    assert sorted(os.listdir(tmp_path)) == ["m.ply"]


def test_written_obj_is_exact(tmp_path: Path) -> None:
    v = np.array([[0.1, 1 / 3, -2e-300], [math.pi, 1e300, 5.0], [7.0, 8.0, 9.0]])
    f = np.array([[0, 1, 2]])
    mio.write_mesh(tmp_path / "x.obj", v, f)
    np.testing.assert_array_equal(mio.read_mesh(tmp_path / "x.obj").vertices, v)


# ---------------------------------------------------------------------------------------------
# GLB (binary glTF): what artists bring from Blender


def _glb_scene(tmp_path: Path) -> tuple[Path, np.ndarray]:
    """Two meshes under node transforms (a translated, scaled box; a rotated, moved ball),
    exported by trimesh; returns the file and the expected world-space vertices."""
    import trimesh

    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    scene = trimesh.Scene()
    moved = trimesh.transformations.compose_matrix(scale=(2.0, 2.0, 2.0),
                                                   translate=(5.0, 0.0, 0.0))
    turned = trimesh.transformations.compose_matrix(angles=(0.3, 0.0, 1.1),
                                                    translate=(0.0, -4.0, 1.0))
    scene.add_geometry(box, node_name="box", transform=moved)
    scene.add_geometry(ball, node_name="ball", transform=turned)
    path = tmp_path / "blender.glb"
    path.write_bytes(scene.export(file_type="glb"))
    world = np.vstack([trimesh.transform_points(box.vertices, moved),
                       trimesh.transform_points(ball.vertices, turned)])
    return path, world


def test_glb_meshes_are_read_in_world_space_under_their_node_transforms(tmp_path: Path) -> None:
    path, world = _glb_scene(tmp_path)
    mesh = mio.read_mesh(path)
    assert len(mesh.faces) == 12 + 320
    # Every vertex read is a transformed vertex of the scene and every one of those is read.
    gap = np.linalg.norm(mesh.vertices[:, None] - world[None], axis=2)
    assert gap.min(axis=1).max() < 1e-5 and gap.min(axis=0).max() < 1e-5
    assert mu.signed_volume(mesh.vertices, mesh.faces) == pytest.approx(
        6.0 * 8 + mu.signed_volume(*_icosphere_world()), rel=1e-6)


def _icosphere_world() -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    return np.asarray(ball.vertices), np.asarray(ball.faces)


def test_glb_round_trips_what_marble_writes(tmp_path: Path) -> None:
    from marble_core.primitives import icosphere

    v, f = icosphere((0.5, -1.0, 2.0), 1.5, 0.25)
    mio.write_mesh(tmp_path / "out.glb", v, f)
    back = mio.read_mesh(tmp_path / "out.glb")
    assert len(back.faces) == len(f)
    assert mu.signed_volume(back.vertices, back.faces) == pytest.approx(
        mu.signed_volume(v, f), rel=1e-6)


@pytest.mark.parametrize("damage", ["magic", "version", "truncated", "count", "index"])
def test_a_damaged_glb_is_one_line_naming_the_file(tmp_path: Path, damage: str) -> None:
    import json

    from marble_core.primitives import icosphere

    v, f = icosphere((0, 0, 0), 1.0, 0.4)
    good = tmp_path / "good.glb"
    mio.write_mesh(good, v, f)
    data = bytearray(good.read_bytes())
    if damage == "magic":
        data[:4] = b"gLTf"
    elif damage == "version":
        data[4:8] = struct.pack("<I", 7)
    elif damage == "truncated":
        data = data[: len(data) // 2]
    else:  # rewrite the JSON chunk: a count far past the buffer, or an index past the vertices
        n = struct.unpack("<I", data[12:16])[0]
        doc = json.loads(bytes(data[20:20 + n]))
        if damage == "count":
            doc["accessors"][0]["count"] = 10**9
        else:
            doc["meshes"][0]["primitives"][0]["indices"] = 1  # the positions as indices
        chunk = json.dumps(doc).encode()
        chunk += b" " * (-len(chunk) % 4)
        rest = data[20 + n:]
        data = bytearray(data[:12] + struct.pack("<I", len(chunk)) + data[16:20] + chunk + rest)
        data[8:12] = struct.pack("<I", len(data))
    bad = tmp_path / "bad.glb"
    bad.write_bytes(bytes(data))
    with pytest.raises(mio.MeshError) as info:
        mio.read_mesh(bad)
    message = str(info.value)
    assert message.startswith("bad.glb: ") and "\n" not in message
