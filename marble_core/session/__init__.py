"""Session files, version 1 (``shared/spec/session-v1.md``): load, validate and save histories.

A session is the whole, replayable history of a model. The package is read in this order:

- :mod:`~marble_core.session.schema`: the models, :class:`Session` down to every step, shape,
  pattern, remesh and view setting (the format itself; start there);
- :mod:`~marble_core.session.validators`: the value checks the models' fields are declared with;
- :mod:`~marble_core.session.loader`: reading untrusted files, :func:`load_session` and
  :func:`loads_session`, which return a fully validated, immutable :class:`Session` or raise
  one :class:`SessionError` naming the file, the JSON path of every offending value and what
  was expected (never half-loading, never raising anything else for bad input);
- :mod:`~marble_core.session.saving`: :func:`dumps_session` and :func:`save_session`, which
  writes atomically and keeps the previous content as ``NAME.bak``.

Everything public is importable from here, ``from marble_core.session import Session``.

Examples
--------
>>> from marble_core.session import LineStep, Session, dumps_session, loads_session
>>> step = LineStep(point=(0, 0, 0), direction=(0, 0, 1), alpha=1.0, lam=0.5)
>>> session = Session.new([step])
>>> loads_session(dumps_session(session)) == session
True
>>> session.steps[0].tool().direction
(0.0, 0.0, 1.0)
"""

from __future__ import annotations

from .loader import (
    MAX_SESSION_BYTES,
    MAX_STEPS,
    MIGRATIONS,
    SessionError,
    load_session,
    loads_session,
)
from .saving import dumps_session, save_session
from .schema import (
    MAX_VERTICES_LIMIT,
    MAX_VIEW_COORDINATE,
    MIN_VIEW_DISTANCE,
    OUTSIDE_HINT,
    SESSION_FORMAT,
    SESSION_VERSION,
    SHAPE_KINDS,
    STEP_TYPES,
    BoxShape,
    CombStep,
    CylinderShape,
    LineStep,
    MeshPathError,
    MeshShape,
    ObjectStep,
    Pattern,
    Remesh,
    Session,
    Shape,
    ShapeModel,
    ShellStep,
    SphereShape,
    SphereStep,
    Step,
    TorusShape,
    View,
    VortexStep,
    WaveStep,
    WeldStep,
    outside_mesh_paths,
    rebase_mesh_paths,
)

__all__ = [
    "BoxShape",
    "CombStep",
    "CylinderShape",
    "LineStep",
    "MAX_SESSION_BYTES",
    "MAX_STEPS",
    "MAX_VERTICES_LIMIT",
    "MAX_VIEW_COORDINATE",
    "MIN_VIEW_DISTANCE",
    "MIGRATIONS",
    "MeshShape",
    "ObjectStep",
    "Pattern",
    "Remesh",
    "SESSION_FORMAT",
    "SHAPE_KINDS",
    "STEP_TYPES",
    "SESSION_VERSION",
    "Session",
    "SessionError",
    "Shape",
    "ShapeModel",
    "ShellStep",
    "SphereShape",
    "SphereStep",
    "Step",
    "TorusShape",
    "View",
    "VortexStep",
    "WaveStep",
    "WeldStep",
    "MeshPathError",
    "OUTSIDE_HINT",
    "dumps_session",
    "load_session",
    "loads_session",
    "outside_mesh_paths",
    "rebase_mesh_paths",
    "save_session",
]
