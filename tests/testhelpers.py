"""Helpers shared by the whole suite (the GUI tests' and the rest): plain functions, no fixtures."""

from __future__ import annotations

from marble_core.session import ObjectStep, Remesh, Session, SphereShape

__all__ = ["small_session"]


def small_session(max_edge: float = 0.2) -> Session:
    """One unit sphere, coarsely tessellated (a few hundred vertices)."""
    return Session.new(
        [ObjectStep(shape=SphereShape(center=(0, 0, 0), radius=1.0), color="#d94f70",
                    name="ball")],
        metadata={"title": "Test"},
        remesh=Remesh(max_edge=max_edge),
    )
