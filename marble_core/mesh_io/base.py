"""What every format shares: the mesh type, its validation and the checks of a path before it
is opened (regular file, size caps), and of arrays before they are written."""

from __future__ import annotations

import contextlib
import os
import stat
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from marble_core import meshutil
from marble_core.mesh_io import limits

READ_SUFFIXES = (".obj", ".ply", ".stl", ".vtp", ".vtk", ".glb")
WRITE_SUFFIXES = (".vtp", ".ply", ".obj", ".stl", ".glb")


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


def display_name(path: str | os.PathLike[str]) -> str:
    name = Path(path).name or str(path)
    return "".join(c if c.isprintable() else "?" for c in name)


def err(source: str, problem: str) -> MeshError:
    return MeshError(f"{source}: {problem}")


def describe(x: float) -> str:
    return "nan" if np.isnan(x) else ("inf" if x > 0 else "-inf")


def validate(
    vertices: Any, faces: Any, *, source: str, where: str = "the mesh has"
) -> TriMesh:
    try:
        v = np.asarray(vertices)
        f = np.asarray(faces)
    except (ValueError, TypeError) as exc:
        raise err(source, f"vertices and faces must be numeric arrays ({exc})") from None
    if v.dtype.kind not in "fiu":
        raise err(source, f"vertices must be real numbers, got dtype {v.dtype}")
    if v.ndim != 2 or v.shape[1] != 3:
        raise err(source, f"vertices must have shape (N, 3), got {v.shape}")
    if v.shape[0] == 0:
        raise err(source, "the mesh has no vertices")
    if v.shape[0] > limits.MAX_VERTICES:
        raise err(source, f"too many vertices ({v.shape[0]}; the limit is {limits.MAX_VERTICES})")
    v = np.ascontiguousarray(v, dtype=np.float64)
    finite = np.isfinite(v)
    if not finite.all():
        i = int(np.flatnonzero(~finite.all(axis=1))[0])
        bad = v[i][~finite[i]][0]
        raise err(source, f"coordinates must be finite (vertex {i} has {describe(bad)})")
    if f.dtype.kind not in "iu":
        raise err(source, f"faces must be integer vertex indices, got dtype {f.dtype}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise err(source, f"faces must have shape (M, 3), got {f.shape}")
    if f.shape[0] == 0:
        raise err(source, "the mesh has no faces")
    if f.shape[0] > limits.MAX_FACES:
        raise err(source, f"too many faces ({f.shape[0]}; the limit is {limits.MAX_FACES})")
    n = v.shape[0]
    bad_rows = ((f < 0) | (f >= n)).any(axis=1)
    if bad_rows.any():
        i = int(np.flatnonzero(bad_rows)[0])
        row = f[i]
        j = int(row[(row < 0) | (row >= n)][0])
        raise err(source, f"face {i} refers to vertex {j}, but {where} {n} vertices")
    return TriMesh(v, np.ascontiguousarray(f, dtype=np.int64))


def validate_mesh_arrays(vertices: Any, faces: Any, *, source: str) -> TriMesh:
    """Check mesh arrays and return them as a :class:`TriMesh` (float64 / int64 copies).

    Parameters
    ----------
    vertices : array_like, (N, 3) real, finite, N >= 1
    faces : array_like, (M, 3) integer indices in ``[0, N)``, 1 <= M <= limits.MAX_FACES
    source : str
        Name used at the start of the error message (a file name).

    Raises
    ------
    MeshError
        Naming ``source`` and the first problem found.
    """
    return validate(vertices, faces, source=source)


def check_polygons(
    nverts: int, flat: np.ndarray, counts: np.ndarray, source: str, what: str = "face"
) -> None:
    """Polygon sizes >= 3, indices in range, triangle count within limits.MAX_FACES."""
    if counts.size == 0:
        raise err(source, "the file has no faces")
    small = np.flatnonzero(counts < 3)
    if small.size:
        i = int(small[0])
        raise err(
            source, f"{what} {i} has {int(counts[i])} vertices; a face needs at least 3"
        )
    ntri = int((counts - 2).sum())
    if ntri > limits.MAX_FACES:
        raise err(source, f"too many faces ({ntri} triangles; the limit is {limits.MAX_FACES})")
    bad = np.flatnonzero((flat < 0) | (flat >= nverts))
    if bad.size:
        k = int(bad[0])
        poly = int(np.searchsorted(np.cumsum(counts), k, side="right"))
        raise err(
            source,
            f"{what} {poly} refers to vertex {int(flat[k])}, but the file has {nverts} vertices",
        )


def polygons_to_triangles(
    flat: np.ndarray, counts: np.ndarray, *, strips: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    tri, origin = meshutil.expand_polygons(counts, strips=strips)
    return flat[tri].reshape(-1, 3), origin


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
        raise err(shown, problem)


def open_mesh(path: str | os.PathLike[str], source: str) -> tuple[Path, str, BinaryIO, int]:
    """Check suffix, kind and size, then open: (path, lower-case suffix, binary file, size)."""
    p = Path(path)
    check_regular_file(p, source)  # first: "/dev/zero is a device" says more than its suffix
    suffix = p.suffix.lower()
    if suffix not in READ_SUFFIXES:
        shown = suffix or "(none)"
        raise err(
            source, f"unsupported file type {shown!r} (supported: {', '.join(READ_SUFFIXES)})"
        )
    try:
        # O_NONBLOCK: if the path was swapped for a FIFO since the check, open must not hang
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise err(source, f"cannot read file ({exc.strerror or exc})") from None
    fh = os.fdopen(fd, "rb")
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise err(source, "is not a regular file")
        if st.st_size > limits.MAX_FILE_BYTES:
            raise err(
                source,
                f"file is too large ({st.st_size} bytes; the limit is {limits.MAX_FILE_BYTES})",
            )
        if st.st_size == 0:
            raise err(source, "the file is empty")
    except BaseException:
        fh.close()
        raise
    return p, suffix, fh, st.st_size


def read_all(fh: BinaryIO, size: int, source: str) -> bytes:
    try:
        data = fh.read(size + 1)
    except OSError as exc:
        raise err(source, f"cannot read file ({exc.strerror or exc})") from None
    if len(data) != size:
        raise err(source, f"the file changed while it was read ({size} bytes expected)")
    return data


def guarded(source: str, fn: Callable[[], Any], verb: str = "read") -> Any:
    try:
        return fn()
    except MeshError:
        raise
    except MemoryError:
        raise err(source, f"not enough memory to {verb} this mesh") from None
    except Exception as exc:  # never let a parser error escape as another type
        raise err(source, f"cannot {verb} mesh ({type(exc).__name__}: {exc})") from None


def check_colors(colors: Any, n: int, source: str) -> np.ndarray:
    c = np.asarray(colors)
    if c.ndim != 2 or c.shape[0] != n or c.shape[1] not in (3, 4):
        raise err(source, f"colors must have shape ({n}, 3) or ({n}, 4), got {c.shape}")
    if c.dtype == np.uint8:
        return np.ascontiguousarray(c)
    if c.dtype.kind == "f":
        if not np.isfinite(c).all() or c.min() < 0 or c.max() > 1:
            raise err(source, "float colors must be finite and within [0, 1]")
        return np.round(c * 255).astype(np.uint8)
    if c.dtype.kind in "iu":
        if c.min() < 0 or c.max() > 255:
            raise err(source, "integer colors must be within [0, 255]")
        return c.astype(np.uint8)
    raise err(source, f"colors have unsupported dtype {c.dtype}")


def check_arrays(
    arrays: Mapping[str, Any] | None, n: int, kind: str, source: str
) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for name, arr in (arrays or {}).items():  # loop over named arrays
        if not isinstance(name, str) or not name or not name.isprintable():
            raise err(source, f"{kind} array names must be non-empty printable strings")
        a = np.asarray(arr)
        if a.dtype.kind not in "iuf" or a.dtype.itemsize not in (1, 2, 4, 8) or (
            a.dtype.kind == "f" and a.dtype.itemsize < 4
        ):
            raise err(source, f"{kind} array {name!r} has unsupported dtype {a.dtype}")
        if a.ndim not in (1, 2) or a.shape[0] != n or (a.ndim == 2 and not a.shape[1]):
            raise err(
                source, f"{kind} array {name!r} must have shape ({n},) or ({n}, k), got {a.shape}"
            )
        if a.ndim == 2 and a.shape[1] > limits.MAX_COMPONENTS:
            raise err(source, f"{kind} array {name!r} has too many components")
        out[name] = np.ascontiguousarray(a)
    return out
