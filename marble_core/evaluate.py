"""Evaluation of a tool history over points, behind a small backend interface.

A *history* is the ordered list of enabled tools of a scene. Every point carries a *birth*
index ``b``: it is deformed by ``tools[b:]`` only (the steps after its object's creation), so
all objects of a scene are evaluated in one call. :class:`NumpyBackend` is the float64
reference every other backend (OpenCL) is tested against.

Examples
--------
>>> import numpy as np
>>> from marble_core.tools import Weld, Line
>>> tools = [Line((0, 0, 0), (0, 0, 1), 1.0, 0.5), Weld((0, 0, 0), (0, 0, 1), 0.5)]
>>> pts = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
>>> out = NumpyBackend().deform(tools, pts, birth=np.array([0, 1]))
>>> bool(np.allclose(out[1], pts[1]))  # born after the line; the weld leaves z=0 fixed
True
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from .tools import Tool

__all__ = ["DeformBackend", "NumpyBackend", "check_birth"]


def check_birth(birth: np.ndarray | None, n_points: int, n_tools: int) -> np.ndarray:
    """Validate a per-point birth index array (``None`` means every point is born at 0)."""
    if birth is None:
        return np.zeros(n_points, dtype=np.int32)
    birth = np.asarray(birth)
    if birth.shape != (n_points,):
        raise ValueError(f"birth must have shape ({n_points},), got {birth.shape}")
    if not np.issubdtype(birth.dtype, np.integer):
        raise ValueError(f"birth must be integer, got {birth.dtype}")
    if n_points and (birth.min() < 0 or birth.max() > n_tools):
        raise ValueError(f"birth indices must be in [0, {n_tools}]")
    return birth


@runtime_checkable
class DeformBackend(Protocol):
    """Anything that maps rest points through a tool history."""

    name: str

    def deform(
        self, tools: Sequence[Tool], points: np.ndarray, birth: np.ndarray | None = None
    ) -> np.ndarray:
        """Return ``tools[birth[i]:]`` applied in order to each ``points[i]`` (float64 (N, 3))."""
        ...


class NumpyBackend:
    """Float64 numpy reference backend."""

    name = "numpy"

    def deform(
        self, tools: Sequence[Tool], points: np.ndarray, birth: np.ndarray | None = None
    ) -> np.ndarray:
        """Apply ``tools[birth[i]:]`` to each point; see :class:`DeformBackend`."""
        p = np.array(points, dtype=np.float64, copy=True)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {p.shape}")
        birth = check_birth(birth, len(p), len(tools))
        if len(p) == 0:
            return p
        first = int(birth.min())
        last_birth = int(birth.max())
        for k in range(first, len(tools)):
            tool = tools[k]
            if k >= last_birth:
                p = tool.forward(p)
            else:
                idx = np.flatnonzero(birth <= k)
                if len(idx):
                    p[idx] = tool.forward(p[idx])
        return p

    def inverse(self, tools: Sequence[Tool], points: np.ndarray) -> np.ndarray:
        """Map deformed points back through the whole history (last tool first)."""
        q = np.array(points, dtype=np.float64, copy=True)
        for tool in reversed(tools):
            q = tool.inverse(q)
        return q
