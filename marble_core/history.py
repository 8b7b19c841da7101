"""The session read once: its enabled tools and its objects, with their birth index and look.

Everything that walks a session (the scene, cross sections) starts from :class:`History`, so the
birth index, the default names and the palette are decided in one place. Nothing is tessellated
or read from disk here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .pattern import MARBLING_PALETTE
from .session import MeshShape, ObjectStep, ShapeModel, SphereShape, SphereStep
from .tools import Tool

__all__ = ["History", "HistoryObject"]


@dataclass(frozen=True)
class HistoryObject:
    """One object of a session.

    Attributes
    ----------
    id : int
        Its index among the enabled objects.
    step_index : int
        The step that creates it.
    birth : int
        Index of the first enabled tool that deforms it (a drop is born after its own
        insertion: the insertion opens the hole the drop fills).
    shape : object
        The session's shape model (a :class:`~marble_core.session.SphereShape` for drops).
    name, color : str
        The step's own, or the defaults (``drop N``, the mesh file's stem, ``KIND N``; the
        marbling palette in creation order).
    pattern : object or None
        The step's colour pattern.
    """

    id: int
    step_index: int
    birth: int
    shape: ShapeModel
    name: str
    color: str
    pattern: Any


@dataclass(frozen=True)
class History:
    """The enabled tools (with their steps) and objects of a session, in order.

    Examples
    --------
    >>> from marble_core.session import Session
    >>> h = History.from_session(Session.new([
    ...     {"type": "sphere", "center": [0, 0, 0], "radius": 1.0},
    ...     {"type": "line", "point": [0, 0, 0], "direction": [1, 0, 0], "alpha": 0.5,
    ...      "lambda": 0.5},
    ...     {"type": "sphere", "center": [2, 0, 0], "radius": 0.5, "color": "#00ff00"}]))
    >>> [(o.name, o.birth, o.color) for o in h.objects]
    [('drop 0', 1, '#d94f70'), ('drop 1', 3, '#00ff00')]
    >>> h.tool_steps
    [0, 1, 2]
    """

    tools: list[Tool]
    tool_steps: list[int]
    objects: list[HistoryObject]

    @classmethod
    def from_session(cls, session: Any, upto: int | None = None) -> History:
        """Read ``session`` (a validated :class:`~marble_core.session.Session`), or only its
        first ``upto`` steps."""
        return cls.from_steps(session.steps if upto is None else session.steps[:upto])

    @classmethod
    def from_steps(cls, steps: Sequence[Any]) -> History:
        """Read a session's ``steps``."""
        tools: list[Tool] = []
        tool_steps: list[int] = []
        objects: list[HistoryObject] = []
        for index, step in enumerate(steps):
            if not step.enabled:
                continue
            if isinstance(step, ObjectStep):
                obj: ObjectStep | SphereStep = step
                shape: ShapeModel = step.shape
            else:
                tools.append(step.tool())
                tool_steps.append(index)
                if not isinstance(step, SphereStep):
                    continue
                obj = step
                shape = SphereShape(kind="sphere", center=step.center, radius=step.radius)
            oid = len(objects)
            if obj.name:
                name = obj.name
            elif isinstance(obj, SphereStep):
                name = f"drop {oid}"
            elif isinstance(shape, MeshShape):
                name = Path(shape.path).stem
            else:
                name = f"{shape.kind} {oid}"
            objects.append(HistoryObject(
                id=oid, step_index=index, birth=len(tools), shape=shape, name=name,
                color=obj.color or MARBLING_PALETTE[oid % len(MARBLING_PALETTE)],
                pattern=obj.pattern))
        return cls(tools=tools, tool_steps=tool_steps, objects=objects)
