"""Level of detail: a coarser proxy of the mesh, drawn while the user drags a tool or the camera.

On Mesa's software rasteriser a frame of a 300k-triangle mesh takes about 110 ms whatever the
window's size: the cost is per triangle. ParaView's answer is the one used here: while the mouse
moves, a proxy of the current mesh is drawn, deformed by the same preview, and the full mesh comes
back the moment the mouse stops.

The proxy is a quadric-error simplification of the mesh as shown (``fast-simplification``, the
simplifier pyvista uses) whose vertices are then snapped to the mesh's own nearest vertices. So
the proxy's vertices are a subset of the mesh's: the preview evaluates exactly the same
deformation at them, their colours are their own, and the proxy lies on the surface. Vertex
clustering (VTK's quadric clustering) was tried first and rejected: it is 10x faster but tears
thin petals into holes and spikes that jump to the eye.

The simplifier holds the GIL (0.5-1 s for 300k triangles), so :class:`ProxyBuilder` runs it in
a process of its own (the app's background jobs, :mod:`app.gui.jobs`) and the window never
waits; without a builder it runs inline.

Qt-free: the view and the drag controller use it; the tests drive it without a display.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from marble_core.meshutil import unique_ints

from .engine import FastNormals
from .jobs import ChildProcess, JobLane

__all__ = ["LOD_FACES", "PROXY_FACES", "Proxy", "ProxyBuilder", "simplify"]

#: Meshes of more triangles than this are drawn through a :class:`Proxy` while moving.
LOD_FACES = 40_000
#: About how many triangles a proxy has.
PROXY_FACES = 16_000


def simplify(points: np.ndarray, faces: np.ndarray, target: int = PROXY_FACES
             ) -> tuple[np.ndarray, np.ndarray]:
    """Vertex ids and triangles of a proxy of about ``target`` triangles.

    Parameters
    ----------
    points : numpy.ndarray
        ``(N, 3)`` vertices of the mesh as shown.
    faces : numpy.ndarray
        ``(M, 3)`` its triangles.
    target : int
        Triangles wanted.

    Returns
    -------
    index : numpy.ndarray
        ``(K,)`` increasing ids of the vertices kept.
    faces : numpy.ndarray
        ``(P, 3)`` triangles, indices into ``index``; none degenerate.
    """
    import fast_simplification
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    tri = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(tri) <= target:
        used = unique_ints(tri)
        remap = np.zeros(len(pts), np.int64)
        remap[used] = np.arange(len(used))
        return used, remap[tri]
    out_pts, out_tri = fast_simplification.simplify(
        pts.astype(np.float32), tri.astype(np.int32), target_reduction=1.0 - target / len(tri))
    # Snap every proxy vertex to the mesh's nearest used vertex: on the surface, with ids.
    used = unique_ints(tri)
    _, nearest = cKDTree(pts[used]).query(np.asarray(out_pts, dtype=np.float64))
    ids = used[np.asarray(nearest, dtype=np.int64)]
    index, inverse = np.unique(ids, return_inverse=True)
    out = inverse.reshape(-1)[np.asarray(out_tri, dtype=np.int64).reshape(-1, 3)]
    keep = (out[:, 0] != out[:, 1]) & (out[:, 1] != out[:, 2]) & (out[:, 2] != out[:, 0])
    return index, out[keep]


class Proxy:
    """A coarser mesh on a subset of a mesh's vertices.

    Parameters
    ----------
    index : numpy.ndarray
        ``(K,)`` ids of the mesh's vertices that the proxy keeps, increasing.
    faces : numpy.ndarray
        ``(P, 3)`` proxy triangles, indices into ``index``, oriented as the mesh's.

    Examples
    --------
    >>> import pyvista as pv
    >>> sphere = pv.Sphere(theta_resolution=300, phi_resolution=300)
    >>> proxy = Proxy.build(sphere.points, sphere.regular_faces, target=2000)
    >>> bool(proxy.faces.max() < len(proxy.index) < sphere.n_points)
    True
    >>> proxy.n_faces < sphere.n_cells // 20
    True
    """

    def __init__(self, index: np.ndarray, faces: np.ndarray) -> None:
        self.index = np.asarray(index, dtype=np.int64)
        self.faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        self._normals = FastNormals(self.faces, len(self.index))

    @property
    def n_faces(self) -> int:
        """Triangles of the proxy."""
        return len(self.faces)

    def points_of(self, points: np.ndarray) -> np.ndarray:
        """The proxy's vertices taken from the full mesh's ``(N, 3)`` points."""
        return np.take(points, self.index, axis=0)

    def normals(self, points: np.ndarray) -> np.ndarray:
        """Unit vertex normals of the proxy at its ``(K, 3)`` points (float32)."""
        return self._normals(points)

    @classmethod
    def build(cls, points: np.ndarray, faces: np.ndarray, *,
              target: int = PROXY_FACES) -> Proxy:
        """The proxy of a mesh, built here (see :func:`simplify`)."""
        return cls(*simplify(points, faces, target))


def _simplify_call(points: np.ndarray, faces: np.ndarray, target: int,
                   _send: Any) -> tuple[np.ndarray, np.ndarray]:
    """:func:`simplify` as a :class:`~app.gui.jobs.ChildProcess` call."""
    return simplify(points, faces, target)


class ProxyBuilder:
    """Builds proxies in the background, in a process of its own, the latest request only.

    A :class:`~app.gui.jobs.JobLane` (policy ``"finish"``: a simplification that runs is not
    killed, the newest request waits for it) runs each build in a warm
    :class:`~app.gui.jobs.ChildProcess`. :meth:`request` hands a mesh over (an earlier
    request's result is then ignored); :meth:`result` returns the proxy once it is ready,
    without waiting.
    """

    def __init__(self) -> None:
        self._child = ChildProcess("proxy")
        self._lane = JobLane("proxy", self._delivered, policy="finish")
        self._lock = threading.Lock()
        self._key: Any = None
        self._revision = 0
        self._proxy: Proxy | None = None

    def request(self, key: Any, points: np.ndarray, faces: np.ndarray,
                target: int = PROXY_FACES) -> None:
        """Start building the proxy of ``points``/``faces``, known as ``key``."""
        args = (np.asarray(points, np.float64), np.asarray(faces, np.int64), int(target))
        with self._lock:
            self._revision += 1
            self._key, self._proxy = key, None
            revision = self._revision
        child = self._child
        self._lane.request(revision, lambda _p, cancel: child.call(_simplify_call, args,
                                                                    cancel=cancel))

    def _delivered(self, status: str, revision: int, payload: Any, _seconds: float) -> None:
        if status != "ok":
            return  # superseded, or a failed build: the full mesh is drawn
        with self._lock:
            if revision == self._revision:
                self._proxy = Proxy(*payload)

    def result(self, key: Any) -> Proxy | None:
        """The proxy requested as ``key`` if it is ready (``None``: not yet, or another key)."""
        with self._lock:
            return self._proxy if key == self._key else None

    def wait(self, key: Any, timeout: float = 60.0) -> Proxy | None:
        """:meth:`result`, waiting up to ``timeout`` seconds (tests, benchmarks)."""
        self._lane.wait_idle(timeout)
        return self.result(key)

    @property
    def process_id(self) -> int | None:
        """The builder's process id while it runs."""
        return self._child.pid

    def shutdown(self) -> None:
        """Stop the builder and its process (idempotent)."""
        self._lane.shutdown(wait=False)
        self._child.close()
