"""Export every object of a scene into one mesh file (VTP lossless, PLY, OBJ, STL, GLB)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .mesh_io import write_mesh
from .scene import SceneMesh

__all__ = ["export_scene_mesh"]


def export_scene_mesh(mesh: SceneMesh, path: str | Path) -> Path:
    """Write ``mesh`` to ``path`` (format by suffix), atomically.

    VTP keeps everything: point arrays ``rest_position`` float64 (N, 3), ``object_id`` int32
    (creation order from 0) and ``color`` uint8 RGB, and the cell array ``object_id``. PLY, OBJ
    and GLB carry vertex colours; STL carries geometry only.
    """
    path = Path(path)
    write_mesh(
        path,
        mesh.points,
        mesh.faces,
        colors=np.asarray(mesh.colors, dtype=np.uint8),
        point_arrays={
            "rest_position": np.asarray(mesh.rest, dtype=np.float64),
            "object_id": np.asarray(mesh.object_id, dtype=np.int32),
        },
        cell_arrays={"object_id": np.asarray(mesh.face_object_id, dtype=np.int32)},
    )
    return path
