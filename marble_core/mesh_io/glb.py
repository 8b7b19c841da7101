"""Binary glTF (GLB), as Blender exports it, read and written through trimesh."""

from __future__ import annotations

import numpy as np

from marble_core.mesh_io.base import err
from marble_core.text import one_line


def read(data: bytes, source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Binary glTF 2.0, as Blender exports it: the triangles of every mesh of the scene, placed
    by the node transforms.

    Parsed by trimesh (a dependency already): its reader takes the JSON chunk with ``json`` and
    views the accessors on the binary chunk (no allocation past the file's own bytes); the
    counts are capped and the arrays validated here afterwards, as for every format.
    """
    import io

    import trimesh

    if len(data) < 20 or data[:4] != b"glTF":
        raise err(source, "not a binary glTF file (no 'glTF' header)")
    try:
        mesh = trimesh.load(io.BytesIO(data), file_type="glb", force="mesh", process=False)
    except Exception as exc:  # noqa: BLE001 - a hostile file raises assorted errors
        raise err(source, f"invalid binary glTF ({one_line(exc)})") from None
    v = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    f = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    if len(f) == 0:
        raise err(source, "the glTF file has no triangles")
    return v, f.ravel(), np.full(len(f), 3, dtype=np.int64)


def to_bytes(v: np.ndarray, f: np.ndarray, colors: np.ndarray | None) -> bytes:
    import trimesh

    mesh = trimesh.Trimesh(vertices=v, faces=f, vertex_colors=colors, process=False)
    data = mesh.export(file_type="glb")
    assert isinstance(data, bytes)
    return data
