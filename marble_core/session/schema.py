"""The session file format, version 1: the models (start here; ``../shared/spec/session-v1.md``).

A session (``*.marble.json``) is the whole, replayable history of a model::

    Session                  "format": "marble-session", "version": 1
      metadata               {text: text}
      remesh: Remesh         adaptive remeshing settings
      view: View | None      the camera
      steps: [Step]          each chosen by its "type":
        ObjectStep           "object": a new object
          shape: Shape       chosen by its "kind": SphereShape, TorusShape, BoxShape,
                             CylinderShape, MeshShape (a mesh file beside the session)
          pattern: Pattern | None
        SphereStep           "sphere": inserts a drop (a new object; pattern as above)
        LineStep, CombStep, ShellStep, VortexStep, WaveStep, WeldStep: the tools of tools.md

Every model is frozen and refuses unknown keys; the value types come from
:mod:`marble_core.session.validators`, tool parameters are checked by
:func:`marble_core.tools.tool_from_dict`. Reading untrusted files is
:mod:`marble_core.session.loader`'s work (its JSON-path errors follow these models' fields, so a
new nested model needs no change there); writing is :mod:`marble_core.session.saving`'s.

Examples
--------
>>> step = ObjectStep(shape=SphereShape(center=(0, 0, 0), radius=1.0), color="#aa3355")
>>> Session.new([step]).steps[0].shape.radius
1.0
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Annotated, Any, Literal, Self

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PlainValidator,
    PrivateAttr,
    ValidationInfo,
    field_validator,
    model_validator,
)

from marble_core.remesh_rules import MIN_REMESH_VERTICES, min_edge_fits
from marble_core.tools import Tool, ToolError, tool_from_dict

from .validators import (
    Color,
    Coord,
    Direction,
    Flag,
    Length,
    Number,
    Size3,
    Text,
    Vec3,
    coordinates,
    fail,
    fail_at,
    integer,
    nonempty_text,
    ranged,
    show,
)

__all__ = [
    "BoxShape",
    "CombStep",
    "CylinderShape",
    "LineStep",
    "MAX_VERTICES_LIMIT",
    "MAX_VIEW_COORDINATE",
    "MIN_VIEW_DISTANCE",
    "MeshPathError",
    "MeshShape",
    "OUTSIDE_HINT",
    "ObjectStep",
    "Pattern",
    "Remesh",
    "SESSION_FORMAT",
    "SESSION_VERSION",
    "SHAPE_KINDS",
    "STEP_TYPES",
    "Session",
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
    "outside_mesh_paths",
    "rebase_mesh_paths",
]

#: Largest ``remesh.max_vertices`` the format accepts (the commands' budget is lower).
MAX_VERTICES_LIMIT = 100_000_000
#: Largest magnitude of a view coordinate (the camera may stand further out than any object).
MAX_VIEW_COORDINATE = 1e6
#: Smallest distance between a view's position and its focal point.
MIN_VIEW_DISTANCE = 1e-6
#: The session format version Marble reads and writes.
SESSION_VERSION = 1
#: The value of the top-level ``format`` key.
SESSION_FORMAT: Literal["marble-session"] = "marble-session"


def _max_vertices(value: Any) -> int:
    n = integer(value)
    if not MIN_REMESH_VERTICES <= n <= MAX_VERTICES_LIMIT:
        fail(f"must be an integer in [{MIN_REMESH_VERTICES}, {MAX_VERTICES_LIMIT:,}], "
             f"got {show(value)}")
    return n


def _version(value: Any) -> int:
    n = integer(value)
    if n != SESSION_VERSION:
        fail(f"must be {SESSION_VERSION}, got {show(value)}")
    return n


#: A camera coordinate: three numbers within :data:`MAX_VIEW_COORDINATE`.
ViewCoord = Annotated[
    tuple[float, float, float],
    PlainValidator(lambda v: coordinates(v, MAX_VIEW_COORDINATE, "(rendering)")),
]

_ORIGIN = (0.0, 0.0, 0.0)
_Z = (0.0, 0.0, 1.0)


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    def model_copy(self, *, update: Mapping[str, Any] | None = None, deep: bool = False) -> Self:
        """A copy; with ``update`` (field names), the changed copy is validated again.

        Unlike pydantic's default, an update can never produce an invalid model or a stale tool.
        """
        if not update:
            return super().model_copy(deep=deep)
        copy = type(self)(**{**dict(self), **update})
        for key, value in (self.__pydantic_private__ or {}).items():
            if key != "_tool":
                setattr(copy, key, value)
        return copy


# ---------------------------------------------------------------------------------------------
# patterns and shapes


class Pattern(_Model):
    """Colours an object by its rest coordinates (stripes, rings, shells or checker)."""

    kind: Literal["stripes", "rings", "shells", "checker"]
    axis: Direction = _Z
    center: Coord = _ORIGIN
    period: Length
    colors: Annotated[list[Color], Field(min_length=1)]


class SphereShape(_Model):
    """A sphere of ``radius`` around ``center``."""

    kind: Literal["sphere"] = "sphere"
    center: Coord
    radius: Length


class TorusShape(_Model):
    """A torus around ``axis`` through ``center``; ``minor_radius < major_radius``."""

    kind: Literal["torus"] = "torus"
    center: Coord
    axis: Direction
    major_radius: Length
    minor_radius: Length

    @field_validator("minor_radius")
    @classmethod
    def _below_major(cls, value: float, info: ValidationInfo) -> float:
        major = info.data.get("major_radius")
        if major is not None and not value < major:
            fail(f"must be less than major_radius ({major!r}), got {value!r}")
        return value


class BoxShape(_Model):
    """An axis-aligned box of ``size`` [sx, sy, sz] around ``center``."""

    kind: Literal["box"] = "box"
    center: Coord
    size: Size3


class CylinderShape(_Model):
    """A closed, capped cylinder along ``axis`` centred at ``center``."""

    kind: Literal["cylinder"] = "cylinder"
    center: Coord
    axis: Direction
    radius: Length
    height: Length


class MeshShape(_Model):
    """A mesh file (OBJ, PLY, STL, VTP/VTK), relative to the session file's folder."""

    kind: Literal["mesh"] = "mesh"
    path: Annotated[str, PlainValidator(nonempty_text)]

    def resolve(self, base_dir: Path | None, *, allow_outside: bool = False) -> Path:
        """The mesh file's path: ``path`` relative to ``base_dir`` (the session's folder).

        A path that leaves ``base_dir`` (absolute, or whose real path after ``..`` and
        symlinks lies outside it) raises :class:`MeshPathError` unless ``allow_outside``; the
        check reads no file, so it never tells whether an outside path exists. Without a
        ``base_dir`` (a session built in code) there is no folder to leave and ``path`` is
        returned as it is.
        """
        p = Path(self.path)
        if base_dir is None:
            return p
        full = p if p.is_absolute() else Path(base_dir) / p
        if not allow_outside and (p.is_absolute() or not _inside(full, Path(base_dir))):
            raise MeshPathError(self.path)
        return full

    @field_validator("path")
    @classmethod
    def _exists(cls, value: str, info: ValidationInfo) -> str:
        context = info.context if isinstance(info.context, dict) else {}
        base_dir = context.get("base_dir")
        if base_dir is not None:
            from marble_core.mesh_io import mesh_path_problem  # light: numpy only

            try:
                path = MeshShape(kind="mesh", path=value).resolve(
                    base_dir, allow_outside=bool(context.get("allow_outside")))
            except MeshPathError as err:
                fail(str(err))
            except ValueError:  # e.g. a NUL character: no such file can exist
                fail(f"mesh file not found: {_quoted(value)}")
            problem = mesh_path_problem(path)
            # The path as the session spells it, never the resolved one (issue 16).
            if problem is not None and problem.startswith("file not found"):
                fail(f"mesh {problem}: {_quoted(value)}")
            if problem is not None:
                fail(f"mesh file {_quoted(value)} {problem}")
        return value


#: The end of the message of a mesh path that leaves the session's folder.
OUTSIDE_HINT = "leaves the session's folder (use --allow-outside)"


class MeshPathError(ValueError):
    """A mesh path that leaves the session's folder; ``str()`` shows it as written."""

    def __init__(self, path: str) -> None:
        super().__init__(f"{_quoted(path)} {OUTSIDE_HINT}")
        self.path = path


def _quoted(text: str) -> str:
    """``text`` in double quotes, JSON-escaped (a path as the session file spells it)."""
    return json.dumps(text if len(text) <= 200 else text[:197] + "...", ensure_ascii=False)


def _inside(path: Path, folder: Path) -> bool:
    """Whether ``path``'s real location (``..`` and symlinks resolved) lies in ``folder``."""
    root = os.path.realpath(folder)
    real = os.path.realpath(path)
    return real == root or real.startswith(root.rstrip(os.sep) + os.sep)


#: Any object's shape, for annotations (:data:`Shape` is the same union as a schema field).
ShapeModel = SphereShape | TorusShape | BoxShape | CylinderShape | MeshShape
Shape = Annotated[ShapeModel, Field(discriminator="kind")]
SHAPE_KINDS: dict[str, type[BaseModel]] = {
    "sphere": SphereShape,
    "torus": TorusShape,
    "box": BoxShape,
    "cylinder": CylinderShape,
    "mesh": MeshShape,
}


# ---------------------------------------------------------------------------------------------
# steps


class _Step(_Model):
    """Keys every step has: ``enabled`` (a disabled step is kept but not applied), ``label``."""

    enabled: Flag = True
    label: Text | None = None


class ObjectStep(_Step):
    """Creates a new object of ``shape``; it is deformed only by the steps after it."""

    type: Literal["object"] = "object"
    shape: Shape
    color: Color | None = None
    name: Text | None = None
    pattern: Pattern | None = None


class _ToolStep(_Step):
    """A step applying a tool of tools.md; :meth:`tool` returns the validated tool."""

    _tool: Tool | None = PrivateAttr(None)

    @model_validator(mode="after")
    def _build_tool(self) -> _ToolStep:
        params = self.model_dump(by_alias=True, exclude_none=True, exclude={"enabled", "label"})
        try:
            tool = tool_from_dict(params)
        except ToolError as err:
            fail_at(err.field, err.message)
        self._tool = tool
        return self

    def tool(self) -> Tool:
        """The tool this step applies (built and validated by ``tool_from_dict``)."""
        if self._tool is None:  # e.g. after ``model_construct``
            params = self.model_dump(by_alias=True, exclude_none=True, exclude={"enabled", "label"})
            self._tool = tool_from_dict(params)
        return self._tool


class SphereStep(_ToolStep):
    """Sphere insertion: pushes earlier objects away and creates a sphere object at ``center``."""

    type: Literal["sphere"] = "sphere"
    center: Vec3
    radius: Number
    color: Color | None = None
    name: Text | None = None
    pattern: Pattern | None = None


Decay = Literal["exponential", "hyperbolic"]


class LineStep(_ToolStep):
    """Line tool (Eq. 3); ``lam`` is the JSON key ``lambda``."""

    type: Literal["line"] = "line"
    point: Vec3
    direction: Vec3
    alpha: Number
    lam: Number = Field(alias="lambda")
    decay: Decay = "exponential"


class CombStep(_ToolStep):
    """Comb tool (Eq. 4): a line tool with tines ``spacing`` apart (concentric or rake)."""

    type: Literal["comb"] = "comb"
    point: Vec3
    direction: Vec3
    alpha: Number
    lam: Number = Field(alias="lambda")
    decay: Decay = "exponential"
    spacing: Number
    layout: Literal["concentric", "rake"] = "concentric"
    spine: Vec3 | None = None


class ShellStep(_ToolStep):
    """Shell tool (Eq. 5): rotation about an axis, strongest on a sphere or cylinder."""

    type: Literal["shell"] = "shell"
    shape: Literal["spherical", "cylindrical"]
    point: Vec3
    direction: Vec3
    radius: Number
    alpha: Number
    lam: Number = Field(alias="lambda")
    decay: Decay = "exponential"


class VortexStep(ShellStep):
    """Vortex tool (Sect. 3.5): a shell with signed distance; exponential decay only."""

    type: Literal["vortex"] = "vortex"  # type: ignore[assignment]


class WaveStep(_ToolStep):
    """Wave tool (Eqs. 6-8): ``eggcrate`` (two-entry lists) or ``rings`` (one-entry lists)."""

    type: Literal["wave"] = "wave"
    pattern: Literal["eggcrate", "rings"]
    point: Vec3
    direction: Vec3
    axis: Vec3 | None = None
    amplitude: list[Number]
    frequency: list[Number]
    phase: list[Number] | None = None


class WeldStep(_ToolStep):
    """Welding tool (Eq. 9): twist ``twist`` radians per unit along the axis."""

    type: Literal["weld"] = "weld"
    point: Vec3
    direction: Vec3
    twist: Number


Step = Annotated[
    ObjectStep | SphereStep | LineStep | CombStep | ShellStep | VortexStep | WaveStep | WeldStep,
    Field(discriminator="type"),
]
STEP_TYPES: dict[str, type[BaseModel]] = {
    "object": ObjectStep,
    "sphere": SphereStep,
    "line": LineStep,
    "comb": CombStep,
    "shell": ShellStep,
    "vortex": VortexStep,
    "wave": WaveStep,
    "weld": WeldStep,
}


# ---------------------------------------------------------------------------------------------
# remesh, view, session


class Remesh(_Model):
    """Adaptive remeshing settings; unset edge lengths are computed by the scene."""

    enabled: Flag = True
    max_edge: Length | None = None
    min_edge: Length | None = None
    max_angle: Annotated[float, PlainValidator(ranged(gt=0.0, lt=180.0))] = 15.0
    min_angle: Annotated[float, PlainValidator(ranged(ge=0.0, lt=180.0))] = 2.0
    max_vertices: Annotated[int, PlainValidator(_max_vertices)] = 2_000_000
    curvature_weighted: Flag = False

    @field_validator("min_edge")
    @classmethod
    def _below_half_max(cls, value: float | None, info: ValidationInfo) -> float | None:
        max_edge = info.data.get("max_edge")
        if value is not None and max_edge is not None and not min_edge_fits(value, max_edge):
            fail(f"must be less than max_edge / 2 ({max_edge / 2!r}), got {value!r}")
        return value

    @model_validator(mode="after")
    def _min_angle_below_max_angle(self) -> Remesh:
        # a model validator, so that the default min_angle is compared too
        if not self.min_angle < self.max_angle:
            given = "" if "min_angle" in self.model_fields_set else " (the default)"
            fail_at("min_angle", f"must be less than max_angle ({self.max_angle!r}), got "
                                  f"{self.min_angle!r}{given}")
        return self


class View(_Model):
    """The camera: ``position`` looking at ``focal_point`` with ``up``; angle in degrees."""

    position: ViewCoord
    focal_point: ViewCoord
    up: Direction
    view_angle: Annotated[float, PlainValidator(ranged(gt=0.0, lt=180.0))] | None = None
    parallel: Flag = False

    @field_validator("focal_point")
    @classmethod
    def _not_at_position(
        cls, value: tuple[float, float, float], info: ValidationInfo
    ) -> tuple[float, float, float]:
        position = info.data.get("position")
        if position == value:
            fail(f"must differ from position, got {show(value)} for both")
        if position is not None and not math.dist(position, value) >= MIN_VIEW_DISTANCE:
            fail(f"must be at least {MIN_VIEW_DISTANCE:g} from position, got {show(value)} "
                  f"and position {show(position)}")
        return value

    @model_validator(mode="after")
    def _up_across_the_view(self) -> View:
        # VTK builds no view matrix from an up vector along the view direction: a blank image.
        d = np.subtract(self.focal_point, self.position)
        up = np.asarray(self.up, dtype=np.float64)
        d /= np.linalg.norm(d)
        up /= np.linalg.norm(up)
        if not np.linalg.norm(np.cross(d, up)) > 1e-6:
            fail_at("up", f"must not be parallel to the view direction (focal_point - "
                           f"position), got {show(self.up)}")
        return self


class Session(_Model):
    """A whole, replayable history (session-v1.md). Build one with :meth:`Session.new`.

    Equality compares the content only (not :attr:`base_dir` or :attr:`source_name`).
    """

    format: Literal["marble-session"]
    version: Annotated[int, PlainValidator(_version)]
    metadata: dict[Text, Text] = Field(default_factory=dict)
    remesh: Remesh = Field(default_factory=Remesh)
    view: View | None = None
    steps: list[Step]

    _base_dir: Path | None = PrivateAttr(None)
    _source_name: str = PrivateAttr("<session>")
    _allow_outside: bool = PrivateAttr(False)

    @property
    def base_dir(self) -> Path | None:
        """Folder that relative mesh paths are resolved against (the loaded file's folder)."""
        return self._base_dir

    @property
    def allow_outside(self) -> bool:
        """Whether mesh paths may leave :attr:`base_dir` (``--allow-outside``, the app's
        "Open anyway"); kept by edits of this session."""
        return self._allow_outside

    def located(
        self,
        base_dir: Path | None,
        *,
        allow_outside: bool | None = None,
        source_name: str | None = None,
    ) -> Session:
        """A copy whose mesh paths resolve against ``base_dir``; the content is unchanged.

        ``allow_outside`` and ``source_name`` default to this session's (the loader sets them).
        """
        copy = self.model_copy()
        copy._base_dir = Path(base_dir) if base_dir is not None else None
        copy._allow_outside = self._allow_outside if allow_outside is None else allow_outside
        if source_name is not None:
            copy._source_name = source_name
        return copy

    @property
    def source_name(self) -> str:
        """The file name this session was loaded from (``"<session>"`` if built in code)."""
        return self._source_name

    @classmethod
    def new(
        cls,
        steps: Iterable[Step | Mapping[str, Any]] = (),
        *,
        metadata: Mapping[str, str] | None = None,
        remesh: Remesh | None = None,
        view: View | None = None,
    ) -> Session:
        """A current-version session with the given ``steps`` (models or JSON-style dicts)."""
        return cls(
            format=SESSION_FORMAT,
            version=SESSION_VERSION,
            metadata=dict(metadata or {}),
            remesh=remesh if remesh is not None else Remesh(),
            view=view,
            steps=list(steps),  # type: ignore[arg-type]  # dicts are validated into steps
        )

    def with_steps(self, steps: Iterable[Step | Mapping[str, Any]]) -> Session:
        """A validated copy with ``steps`` replacing the history (keeps :attr:`base_dir`)."""
        return self.model_copy(update={"steps": list(steps)})

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Session):
            return NotImplemented
        return self.__dict__ == other.__dict__


# ---------------------------------------------------------------------------------------------
# mesh paths of a session


def outside_mesh_paths(session: Session) -> list[str]:
    """The mesh paths of ``session`` (as written) that leave its folder (none without one)."""
    out: list[str] = []
    for step in session.steps:
        shape = getattr(step, "shape", None)
        if isinstance(shape, MeshShape) and shape.path not in out:
            try:
                shape.resolve(session.base_dir)
            except MeshPathError:
                out.append(shape.path)
            except ValueError:
                pass
    return out


def rebase_mesh_paths(session: Session, folder: Path) -> Session:
    """``session`` with its mesh paths rewritten to resolve from ``folder`` (e.g. Save As).

    A mesh inside ``folder`` gets a relative path; one outside keeps an absolute path if it had
    one, else a relative path that leaves ``folder`` (loading it then needs allow_outside). The
    copy's :attr:`Session.base_dir` is ``folder``; a session without a folder is returned as is.
    """
    base = session.base_dir
    if base is None:
        return session
    folder = Path(folder).absolute()
    steps = list(session.steps)
    for i, step in enumerate(steps):
        if isinstance(step, ObjectStep) and isinstance(step.shape, MeshShape):
            full = step.shape.resolve(base, allow_outside=True).absolute()
            if Path(step.shape.path).is_absolute() and not _inside(full, folder):
                continue
            rel = Path(os.path.relpath(full, folder)).as_posix()
            steps[i] = step.model_copy(update={"shape": MeshShape(kind="mesh", path=rel)})
    out = session.with_steps(steps)
    out._base_dir = folder
    return out
