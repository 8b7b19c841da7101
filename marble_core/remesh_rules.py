"""The rules on remesh settings, in one light module: the session's schema checks a file with
them, the scene applies them to the resolved ``max_edge`` and the remesher to its arguments.

>>> min_edge_fits(0.01, 0.03), min_edge_fits(0.015, 0.03)
(True, False)
>>> default_min_edge(0.02)
0.005
"""

from __future__ import annotations

__all__ = ["MIN_REMESH_VERTICES", "default_min_edge", "min_edge_fits"]

#: The fewest vertices a remesh may be given as its budget: a tetrahedron's, the smallest
#: closed surface.
MIN_REMESH_VERTICES = 4


def min_edge_fits(min_edge: float, max_edge: float) -> bool:
    """``0 < min_edge < max_edge / 2``: an edge split at ``max_edge`` gives halves longer than
    ``min_edge``, so splits and collapses cannot undo each other."""
    return 0 < min_edge < max_edge / 2


def default_min_edge(max_edge: float) -> float:
    """The ``min_edge`` of a session that sets none (or one that no longer fits a ``max_edge``
    given on the command line): a quarter of ``max_edge``."""
    return max_edge / 4
