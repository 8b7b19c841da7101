"""Robust triangle-mesh reading and atomic writing, one module per file format.

``read_mesh`` reads OBJ (:mod:`.obj`), PLY ascii and binary (:mod:`.ply`), STL ascii and binary
(:mod:`.stl`), legacy VTK polydata (:mod:`.vtk_legacy`), VTP (:mod:`.vtp`, VTK's XML reader
after its header counts are checked) and GLB (:mod:`.glb`, trimesh's reader). ``write_mesh``
writes VTP, PLY, OBJ, STL and GLB atomically. Every problem becomes a one-line
:class:`MeshError` that starts with the file name, and face indices are checked in numpy
before any VTK object sees them (VTK crashes on out-of-range indices).

What is shared lives in :mod:`.base` (the mesh type, validation, path and size checks),
:mod:`.text` (block-wise tokenising of text formats) and :mod:`.limits` (the caps, read at
call time so that a test or an embedding application can lower them).

Hostile files: a path must be a regular file (checked with ``stat`` before it is opened, so a
FIFO never blocks); counts must match the data (binary STL size, VTP array lengths, PLY rows);
every count a header promises is checked against the bytes that follow before anything is
allocated; text formats are parsed in blocks of about ``limits.TEXT_BLOCK`` bytes with the
limits checked after each, so memory follows the accepted mesh rather than the file.

Why OBJ, PLY and STL are parsed here rather than by trimesh (5.2.5; measured on 63 damaged
files and the real models, each read in a process limited to 1 GiB):

- every reader of trimesh reads and tokenises the whole text before a limit can apply (a 20 MB
  line took 145-180 MB; an 8 MB OBJ of faces 416 MB against our refusal at 32 MB), and none
  of its errors names the file or the line;
- it returns meshes that are wrong with no error that a later check could see: OBJ face
  index 0 read as a vertex, ASCII PLY whose row counts disagree with its header (one face
  of five, face rows read as vertices), every damaged binary STL read as an empty ASCII one;
- it cannot read valid binary PLY that mixes triangles and quads (as VTK and Blender write);
- it is slower: our parse takes 1/1.3 of its time on OBJ, 1/3.7 on ASCII PLY, 1/1.6 on
  binary PLY and 1/3.6 on binary STL (the checks and welding, needed either way, come on top).

Legacy VTK is parsed here because VTK's own reader reads out of bounds on bad cell sizes. GLB
goes through trimesh: its reader views the accessors on the file's bytes, and the result is
capped and validated like every format.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from marble_core import meshutil
from marble_core.fileutil import OutputRefused, atomic_path
from marble_core.mesh_io import glb, limits, obj, ply, stl, vtk_legacy, vtp
from marble_core.mesh_io.base import (
    READ_SUFFIXES,
    WRITE_SUFFIXES,
    MeshError,
    TriMesh,
    check_arrays,
    check_colors,
    check_polygons,
    check_regular_file,
    display_name,
    err,
    guarded,
    mesh_path_problem,
    open_mesh,
    polygons_to_triangles,
    read_all,
    validate,
    validate_mesh_arrays,
)
from marble_core.mesh_io.text import text_blocks

__all__ = [
    "MeshError",
    "READ_SUFFIXES",
    "TriMesh",
    "WRITE_SUFFIXES",
    "check_regular_file",
    "limits",
    "mesh_path_problem",
    "read_mesh",
    "read_vtp_arrays",
    "validate_mesh_arrays",
    "write_mesh",
]


def _whole(
    parse: Callable[[bytes, str], tuple[np.ndarray, np.ndarray, np.ndarray]],
) -> Callable[[BinaryIO, int, str], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    def read(fh: BinaryIO, size: int, source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return parse(read_all(fh, size, source), source)

    return read


_PARSERS: dict[str, Callable[[BinaryIO, int, str], tuple[np.ndarray, np.ndarray, np.ndarray]]] = {
    ".obj": lambda fh, size, source: obj.read(text_blocks(fh, source), source),
    ".ply": ply.read,
    ".stl": stl.read,
    ".vtk": _whole(vtk_legacy.read),
    ".glb": _whole(glb.read),
}


def read_mesh(path: str | os.PathLike[str]) -> TriMesh:
    """Read a triangle mesh from OBJ, PLY, STL, VTP, legacy VTK or GLB (suffix, any case).

    Polygons are fan-triangulated (strips unrolled), then exactly coincident vertices are
    welded, unreferenced vertices and degenerate or duplicate faces dropped.

    Raises
    ------
    MeshError
        One line starting with the file name, for any unreadable or invalid file.
    """
    source = display_name(path)

    def run() -> TriMesh:
        p, suffix, fh, size = open_mesh(path, source)
        with fh:
            if suffix == ".vtp":
                data = read_all(fh, size, source)
                v, faces, _, _, _ = vtp.read_raw(p, data, source, with_arrays=False)
            else:
                v, flat, counts = _PARSERS[suffix](fh, size, source)
                check_polygons(v.shape[0], flat, counts, source)
                faces, _ = polygons_to_triangles(flat, counts)
        mesh = validate(v, faces, source=source, where="the file has")
        wv, wf = meshutil.weld_vertices(mesh.vertices, mesh.faces)
        if wf.shape[0] == 0:
            raise err(source, "all faces are degenerate")
        return TriMesh(wv, wf)

    return guarded(source, run)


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
    source = display_name(path)

    def run() -> tuple[TriMesh, dict[str, np.ndarray], dict[str, np.ndarray]]:
        p, suffix, fh, size = open_mesh(path, source)
        with fh:
            if suffix != ".vtp":
                raise err(source, "read_vtp_arrays needs a .vtp file")
            data = read_all(fh, size, source)
        v, faces, _, pa, ca = vtp.read_raw(p, data, source, with_arrays=True)
        return validate(v, faces, source=source, where="the file has"), pa, ca

    return guarded(source, run)


def _atomic_write(target: Path, source: str, produce: Callable[[Path], None]) -> None:
    """Run ``produce(tmp)`` on :func:`~marble_core.fileutil.atomic_path`'s temporary file."""
    try:
        with atomic_path(target) as tmp:
            produce(tmp)
    except OutputRefused as exc:
        raise err(source, str(exc.strerror)) from None
    except MeshError:
        raise
    except Exception as exc:
        detail = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        raise err(source, f"cannot write file ({type(exc).__name__}: {detail})") from None


def _write_bytes(payload: bytes) -> Callable[[Path], None]:
    def produce(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            fh.write(payload)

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

    Examples
    --------
    >>> import tempfile
    >>> tet = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     write_mesh(Path(tmp) / "tet.ply", tet, [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    ...     mesh = read_mesh(Path(tmp) / "tet.ply")
    >>> mesh.faces.shape, round(mesh.volume * 6, 12)
    ((4, 3), 1.0)
    """
    target = Path(path)
    source = display_name(path)
    suffix = target.suffix.lower()
    if suffix not in WRITE_SUFFIXES:
        shown = suffix or "(none)"
        raise err(
            source, f"unsupported file type {shown!r} (supported: {', '.join(WRITE_SUFFIXES)})"
        )
    mesh = validate(vertices, faces, source=source)
    v, f = mesh.vertices, mesh.faces
    c = None if colors is None else check_colors(colors, v.shape[0], source)
    if target.is_dir():
        raise err(source, "is a directory")
    if suffix == ".vtp":
        pa = check_arrays(point_arrays, v.shape[0], "point", source)
        ca = check_arrays(cell_arrays, f.shape[0], "cell", source)
        if c is not None:
            if "color" in pa:
                raise err(source, "give colours either as colors= or as point array 'color'")
            pa["color"] = c
        produce = vtp.producer(v, f, pa, ca)
    elif suffix == ".ply":
        produce = _write_bytes(ply.to_bytes(v, f, c))
    elif suffix == ".obj":
        produce = _write_bytes(obj.to_bytes(v, f, c))
    elif suffix == ".stl":
        produce = _write_bytes(stl.to_bytes(v, f))
    else:
        produce = _write_bytes(guarded(source, lambda: glb.to_bytes(v, f, c), "write"))
    _atomic_write(target, source, produce)
