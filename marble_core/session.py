"""Session files, version 1 (``shared/spec/session-v1.md``): load, validate and save histories.

A session is the whole, replayable history of a model. :func:`load_session` and
:func:`loads_session` either return a fully validated, immutable :class:`Session` or raise one
:class:`SessionError` naming the file, the JSON path of every offending value and what was
expected; they never half-load and never raise anything else for bad input. Tool parameter values
are validated by :func:`marble_core.tools.tool_from_dict`, so the rules live in one place.
:func:`save_session` writes atomically (temporary file, fsync, rename, directory fsync) and keeps
the previous content as ``NAME.bak``.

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

import difflib
import gc
import json
import math
import numbers
import os
import re
import stat
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, NoReturn, Self

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PlainValidator,
    PrivateAttr,
    TypeAdapter,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from marble_core.fileutil import (
    atomic_write_bytes,
    output_target,
    remove_stale_temporaries,
    temporary_path,
)
from marble_core.text import printable
from marble_core.tools import (
    MAX_COORDINATE,
    Tool,
    ToolError,
    check_length,
    check_magnitude,
    tool_from_dict,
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

#: Files larger than this are refused before they are read.
MAX_SESSION_BYTES = 16 * 1024 * 1024
#: Most steps a session holds (a history longer than this is refused as a whole).
MAX_STEPS = 10_000
#: Largest ``remesh.max_vertices`` the format accepts (the commands' budget is lower).
MAX_VERTICES_LIMIT = 100_000_000
#: Largest magnitude of a view coordinate (the camera may stand further out than any object).
MAX_VIEW_COORDINATE = 1e6
#: Smallest distance between a view's position and its focal point.
MIN_VIEW_DISTANCE = 1e-6
#: The session format version this module reads and writes.
SESSION_VERSION = 1
#: The value of the top-level ``format`` key.
SESSION_FORMAT: Literal["marble-session"] = "marble-session"
#: ``MIGRATIONS[n]`` turns a parsed version-``n`` document into a version-``n + 1`` document.
#: Version 1 is the first format, so there is nothing to migrate yet.
MIGRATIONS: dict[int, Callable[[dict[str, Any]], dict[str, Any]]] = {}

#: At most this many problems are spelled out in ``str(SessionError)`` (``.errors`` has all).
_MAX_SHOWN_ERRORS = 50
_ROOT = "<root>"


# ---------------------------------------------------------------------------------------------
# errors


class SessionError(ValueError):
    """A session file cannot be loaded.

    ``str(error)`` is one line, ``"<file name>: <json path>: <message>"``, with several problems
    joined by ``"; "``.

    Parameters
    ----------
    source : str
        The file name (or ``"<string>"``).
    errors : sequence of (str, str)
        ``(json path, message)`` pairs, e.g. ``("steps[3].lambda", "must be in (0, 1) ...")``.
    """

    def __init__(self, source: str, errors: Sequence[tuple[str, str]]) -> None:
        self.source = source
        self.errors: list[tuple[str, str]] = list(errors)
        super().__init__(source, self.errors)

    def __str__(self) -> str:
        shown = [f"{path}: {message}" for path, message in self.errors[:_MAX_SHOWN_ERRORS]]
        if len(self.errors) > _MAX_SHOWN_ERRORS:
            shown.append(f"... and {len(self.errors) - _MAX_SHOWN_ERRORS} more problems")
        return _one_line(f"{self.source}: " + ("; ".join(shown) or "invalid session"))


def _one_line(text: str) -> str:
    """Escape line breaks and terminal controls (:func:`marble_core.text.printable`)."""
    return printable(text)


class _BadNumber:
    """A JSON number Python cannot hold as a finite float (``NaN``, ``1e400``, 5000 digits)."""

    __slots__ = ("text",)

    def __init__(self, text: str) -> None:
        self.text = text

    def __repr__(self) -> str:
        return self.text if len(self.text) <= 24 else self.text[:20] + "..."


class _Obj(dict):
    """A parsed JSON object that remembers the keys it had more than once."""

    duplicates: tuple[str, ...] = ()


def _fail(message: str) -> NoReturn:
    raise PydanticCustomError("marble", "{message}", {"message": message})


def _fail_at(field: str, message: str) -> NoReturn:
    raise PydanticCustomError(
        "marble_field", "{field}: {message}", {"message": message, "field": field}
    )


def _show(value: Any, depth: int = 0) -> str:
    """A short, JSON-flavoured rendering of ``value`` for messages (bounded in size and depth)."""
    if value is None:
        return "null"
    if isinstance(value, bool | np.bool_):
        return "true" if value else "false"
    if isinstance(value, _BadNumber):
        return repr(value)
    if isinstance(value, numbers.Integral):
        v = int(value)
        return str(v) if v.bit_length() < 100 else f"an integer of about {_digits(v)} digits"
    if isinstance(value, numbers.Real):
        return repr(float(value))
    if isinstance(value, str):
        return repr(value) if len(value) <= 40 else repr(value[:37]) + "..."
    if isinstance(value, np.ndarray):
        return _show(value.tolist(), depth)
    if isinstance(value, list | tuple):
        items = list(value)
        if depth >= 2:
            return "[...]" if items else "[]"
        parts = [_show(x, depth + 1) for x in items[:5]]
        return "[" + ", ".join(parts + (["..."] if len(items) > 5 else [])) + "]"
    if isinstance(value, Mapping):
        if depth >= 2 or not value:
            return "{...}" if value else "{}"
        keys = list(value)
        parts = [f"{_show(k, 2)}: {_show(value[k], depth + 1)}" for k in keys[:3]]
        return "{" + ", ".join(parts + (["..."] if len(keys) > 3 else [])) + "}"
    return f"a {type(value).__name__}"


def _digits(v: int) -> int:
    """Approximate number of decimal digits of ``v`` (without converting it to a string)."""
    return int(abs(v).bit_length() * 0.30103) + 1


# ---------------------------------------------------------------------------------------------
# value validators (every message says what was expected and what was given)


def _number(value: Any) -> float:
    if isinstance(value, _BadNumber):
        _fail(f"must be a finite number, got {value!r}")
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        _fail(f"must be a number, got {_show(value)}")
    try:
        x = float(value)
    except (OverflowError, ValueError, TypeError):
        _fail(f"must be a finite number, got {_show(value)}")
    if not math.isfinite(x):
        _fail(f"must be a finite number, got {_show(value)}")
    return x


def _ranged(
    *, gt: float | None = None, ge: float | None = None, lt: float | None = None
) -> Callable[[Any], float]:
    def check(value: Any) -> float:
        x = _number(value)
        if gt is not None and not x > gt:
            _fail(f"must be > {gt:g}, got {_show(value)}")
        if ge is not None and not x >= ge:
            _fail(f"must be >= {ge:g}, got {_show(value)}")
        if lt is not None and not x < lt:
            _fail(f"must be < {lt:g}, got {_show(value)}")
        return x

    return check


def _vector(value: Any, *, positive: bool = False) -> tuple[float, float, float]:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list | tuple) or len(value) != 3:
        _fail(f"must be a list of exactly 3 numbers, got {_show(value)}")
    out = []
    for i, item in enumerate(value):
        try:
            x = _number(item)
        except PydanticCustomError as err:
            _fail_at(f"[{i}]", str(err.context["message"]) if err.context else err.message())
        if positive and not x > 0:
            _fail_at(f"[{i}]", f"must be > 0, got {_show(item)}")
        out.append(x)
    return (out[0], out[1], out[2])


def _direction(value: Any) -> tuple[float, float, float]:
    v = _vector(value)
    length = math.hypot(*v)
    if not length > 1e-12:
        _fail(f"must be a nonzero vector, got {_show(value)}")
    if not length <= 1e150:  # numpy's norm squares the entries: zeros or NaN past this
        _fail(f"must have a length of at most 1e150, got {_show(value)}")
    return v


def _coordinates(
    value: Any, bound: float = MAX_COORDINATE, why: str = "(float32 kernels)"
) -> tuple[float, float, float]:
    v = _vector(value)
    for i, x in enumerate(v):
        problem = check_magnitude(x, bound, why)
        if problem:
            _fail_at(f"[{i}]", problem)
    return v


def _length(value: Any) -> float:
    x = _number(value)
    if not x > 0:
        _fail(f"must be > 0, got {_show(value)}")
    problem = check_length(x)
    if problem:
        _fail(problem)
    return x


def _size(value: Any) -> tuple[float, float, float]:
    v = _vector(value, positive=True)
    for i, x in enumerate(v):
        problem = check_length(x)
        if problem:
            _fail_at(f"[{i}]", problem)
    return v


def _text(value: Any) -> str:
    if not isinstance(value, str):
        _fail(f"must be a string, got {_show(value)}")
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        _fail(f"must be valid Unicode text (it holds a lone surrogate), got {_show(value)}")
    return value


def _nonempty_text(value: Any) -> str:
    text = _text(value)
    if not text:
        _fail("must not be empty")
    return text


_COLOR_RE = re.compile(r"#[0-9a-fA-F]{6}")


def _color(value: Any) -> str:
    text = _text(value)
    if not _COLOR_RE.fullmatch(text):
        _fail(f'must be a colour "#rrggbb" (6 hex digits), got {_show(value)}')
    return text


def _flag(value: Any) -> bool:
    if not isinstance(value, bool | np.bool_):
        _fail(f"must be true or false, got {_show(value)}")
    return bool(value)


def _integer(value: Any) -> int:
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Integral):
        _fail(f"must be an integer, got {_show(value)}")
    return int(value)


def _max_vertices(value: Any) -> int:
    n = _integer(value)
    if not 4 <= n <= MAX_VERTICES_LIMIT:
        _fail(f"must be an integer in [4, {MAX_VERTICES_LIMIT:,}], got {_show(value)}")
    return n


def _version(value: Any) -> int:
    n = _integer(value)
    if n != SESSION_VERSION:
        _fail(f"must be {SESSION_VERSION}, got {_show(value)}")
    return n


Number = Annotated[float, PlainValidator(_number)]
Vec3 = Annotated[tuple[float, float, float], PlainValidator(_vector)]
Direction = Annotated[tuple[float, float, float], PlainValidator(_direction)]
Size3 = Annotated[tuple[float, float, float], PlainValidator(_size)]
#: A point in space: three numbers within ``MAX_COORDINATE`` (tools.py's bound).
Coord = Annotated[tuple[float, float, float], PlainValidator(_coordinates)]
#: A length in [MIN_LENGTH, MAX_LENGTH].
Length = Annotated[float, PlainValidator(_length)]
ViewCoord = Annotated[
    tuple[float, float, float],
    PlainValidator(lambda v: _coordinates(v, MAX_VIEW_COORDINATE, "(rendering)")),
]
Text = Annotated[str, PlainValidator(_text)]
Color = Annotated[str, PlainValidator(_color)]
Flag = Annotated[bool, PlainValidator(_flag)]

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
            _fail(f"must be less than major_radius ({major!r}), got {value!r}")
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
    path: Annotated[str, PlainValidator(_nonempty_text)]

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
                _fail(str(err))
            except ValueError:  # e.g. a NUL character: no such file can exist
                _fail(f"mesh file not found: {_quoted(value)}")
            problem = mesh_path_problem(path)
            # The path as the session spells it, never the resolved one (issue 16).
            if problem is not None and problem.startswith("file not found"):
                _fail(f"mesh {problem}: {_quoted(value)}")
            if problem is not None:
                _fail(f"mesh file {_quoted(value)} {problem}")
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


Shape = Annotated[
    SphereShape | TorusShape | BoxShape | CylinderShape | MeshShape, Field(discriminator="kind")
]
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
            _fail_at(err.field, err.message)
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
    max_angle: Annotated[float, PlainValidator(_ranged(gt=0.0, lt=180.0))] = 15.0
    min_angle: Annotated[float, PlainValidator(_ranged(ge=0.0, lt=180.0))] = 2.0
    max_vertices: Annotated[int, PlainValidator(_max_vertices)] = 2_000_000
    curvature_weighted: Flag = False

    @field_validator("min_edge")
    @classmethod
    def _below_half_max(cls, value: float | None, info: ValidationInfo) -> float | None:
        max_edge = info.data.get("max_edge")
        if value is not None and max_edge is not None and not value < max_edge / 2:
            _fail(f"must be less than max_edge / 2 ({max_edge / 2!r}), got {value!r}")
        return value

    @model_validator(mode="after")
    def _min_angle_below_max_angle(self) -> Remesh:
        # a model validator, so that the default min_angle is compared too
        if not self.min_angle < self.max_angle:
            given = "" if "min_angle" in self.model_fields_set else " (the default)"
            _fail_at("min_angle", f"must be less than max_angle ({self.max_angle!r}), got "
                                  f"{self.min_angle!r}{given}")
        return self


class View(_Model):
    """The camera: ``position`` looking at ``focal_point`` with ``up``; angle in degrees."""

    position: ViewCoord
    focal_point: ViewCoord
    up: Direction
    view_angle: Annotated[float, PlainValidator(_ranged(gt=0.0, lt=180.0))] | None = None
    parallel: Flag = False

    @field_validator("focal_point")
    @classmethod
    def _not_at_position(
        cls, value: tuple[float, float, float], info: ValidationInfo
    ) -> tuple[float, float, float]:
        position = info.data.get("position")
        if position == value:
            _fail(f"must differ from position, got {_show(value)} for both")
        if position is not None and not math.dist(position, value) >= MIN_VIEW_DISTANCE:
            _fail(f"must be at least {MIN_VIEW_DISTANCE:g} from position, got {_show(value)} "
                  f"and position {_show(position)}")
        return value

    @model_validator(mode="after")
    def _up_across_the_view(self) -> View:
        # VTK builds no view matrix from an up vector along the view direction: a blank image.
        d = np.subtract(self.focal_point, self.position)
        up = np.asarray(self.up, dtype=np.float64)
        d /= np.linalg.norm(d)
        up /= np.linalg.norm(up)
        if not np.linalg.norm(np.cross(d, up)) > 1e-6:
            _fail_at("up", f"must not be parallel to the view direction (focal_point - "
                           f"position), got {_show(self.up)}")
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

    def located(self, base_dir: Path | None, *, allow_outside: bool | None = None) -> Session:
        """A copy whose mesh paths resolve against ``base_dir`` (``allow_outside``: default
        this session's); the content is unchanged."""
        copy = self.model_copy()
        copy._base_dir = Path(base_dir) if base_dir is not None else None
        copy._allow_outside = self._allow_outside if allow_outside is None else allow_outside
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
# loading


def _parse_float(text: str) -> float | _BadNumber:
    x = float(text)
    return x if math.isfinite(x) else _BadNumber(text)


def _parse_int(text: str) -> int | _BadNumber:
    # Python refuses to convert more than 4300 digits (and no such number is finite as a float).
    return int(text) if len(text) <= 1000 else _BadNumber(text)


def _parse_json(text: str) -> tuple[Any, list[_Obj]]:
    """Parse ``text``; also return the objects that had a key twice."""
    duplicated: list[_Obj] = []

    def pairs(items: list[tuple[str, Any]]) -> _Obj:
        obj = _Obj(items)
        if len(obj) != len(items):
            seen: set[str] = set()
            dups: list[str] = []
            for key, _ in items:
                if key in seen and key not in dups:
                    dups.append(key)
                seen.add(key)
            obj.duplicates = tuple(dups)
            duplicated.append(obj)
        return obj

    # The cyclic GC cannot free anything a parse creates; on a large file it only costs time.
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        data = json.loads(
            text,
            object_pairs_hook=pairs,
            parse_constant=_BadNumber,
            parse_float=_parse_float,
            parse_int=_parse_int,
        )
    finally:
        if gc_was_enabled:
            gc.enable()
    return data, duplicated


_DUPLICATE = "duplicate key (keys must be unique)"
#: Containers visited at most to locate duplicate keys (a session has a few thousand).
_WALK_BUDGET = 1_000_000
#: Validation problems converted at most (a hostile file could have millions).
_MAX_ERRORS = 1000

_IDENT_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _format_path(parts: Sequence[str | int]) -> str:
    out = ""
    for part in parts:
        if isinstance(part, int):
            out += f"[{part}]"
        elif _IDENT_RE.fullmatch(part):
            out += ("." if out else "") + part
        else:
            out += f"[{json.dumps(part)}]"
    return out or _ROOT


def _join(path: str, field: str) -> str:
    if path == _ROOT:
        return field
    return path + field if field.startswith("[") else f"{path}.{field}"


def _duplicate_keys(data: Any, duplicated: Sequence[_Obj]) -> list[tuple[str, str]]:
    """Errors at the JSON path of every key that appeared twice in one object.

    Walks the document iteratively (no recursion) until every object of ``duplicated`` is found,
    visiting at most :data:`_WALK_BUDGET` containers; the rest are reported at ``<root>``.
    """
    errors: list[tuple[str, str]] = []
    pending = {id(obj): obj for obj in duplicated}
    # Each entry: (value, link); a link is (parent link, key) so paths cost nothing until used.
    stack: list[tuple[Any, tuple[Any, str | int] | None]] = [(data, None)]
    budget = _WALK_BUDGET
    while stack and pending and budget > 0 and len(errors) < _MAX_ERRORS:
        budget -= 1
        value, link = stack.pop()
        if isinstance(value, dict):
            found = pending.pop(id(value), None)
            if found is not None:
                for key in found.duplicates:
                    parts: list[str | int] = [key]
                    node = link
                    while node is not None:
                        node, part = node
                        parts.append(part)
                    errors.append((_format_path(parts[::-1]), _DUPLICATE))
            items: Iterable[tuple[str | int, Any]] = value.items()
        else:
            items = enumerate(value)
        children = [(v, (link, k)) for k, v in items if isinstance(v, dict | list)]
        stack.extend(reversed(children))
    for obj in pending.values():
        errors.extend((_ROOT, f"{_DUPLICATE}: {_show(key)}") for key in obj.duplicates)
        if len(errors) >= _MAX_ERRORS:
            errors.append((_ROOT, "... and more duplicate keys (listing stopped here)"))
            break
    return errors


def _walk_loc(loc: Sequence[str | int]) -> tuple[list[str | int], type[BaseModel] | None]:
    """Turn a pydantic ``loc`` into JSON path parts (dropping union tags).

    Also returns the model class holding the last key (for "did you mean" suggestions).
    """
    parts: list[str | int] = []
    cls: type[BaseModel] | None = Session
    parent: type[BaseModel] | None = None
    i = 0
    while i < len(loc):
        key = loc[i]
        i += 1
        parent = cls
        parts.append(key)
        union: dict[str, type[BaseModel]] | None = None
        if cls is Session and key == "steps":
            union = STEP_TYPES
        elif cls in (ObjectStep,) and key == "shape":
            union = SHAPE_KINDS
        elif cls in (ObjectStep, SphereStep) and key == "pattern":
            cls = Pattern
            continue
        elif cls is Session and key == "remesh":
            cls = Remesh
            continue
        elif cls is Session and key == "view":
            cls = View
            continue
        cls = None
        if union is None:
            continue
        if union is STEP_TYPES:
            if i < len(loc) and isinstance(loc[i], int):
                parts.append(loc[i])
                i += 1
            else:
                continue
        if i < len(loc) and isinstance(loc[i], str) and loc[i] in union:
            cls = union[str(loc[i])]
            i += 1
    return parts, parent


def _suggest(key: str, cls: type[BaseModel] | None) -> str:
    if cls is None:
        return ""
    names = [f.alias or name for name, f in cls.model_fields.items()]
    close = difflib.get_close_matches(key, names, n=1, cutoff=0.75)
    return f" did you mean {close[0]!r}?" if close else ""


def _convert(error: Mapping[str, Any]) -> tuple[str, str]:
    """One pydantic error as ``(json path, message)``."""
    loc = tuple(error["loc"])
    is_key = bool(loc) and loc[-1] == "[key]"  # pydantic's marker for a bad dict key
    parts, parent = _walk_loc(loc[:-1] if is_key else loc)
    kind = error["type"]
    ctx = error.get("ctx") or {}
    value = error.get("input")
    path = _format_path(parts)
    if is_key:
        return path, "the key " + str(ctx.get("message", error.get("msg", "is invalid")))
    if kind == "marble":
        return path, str(ctx["message"])
    if kind == "marble_field":
        return _join(path, str(ctx["field"])), str(ctx["message"])
    if kind == "missing":
        return path, "missing required key"
    if kind == "extra_forbidden":
        key = str(parts[-1]) if parts else ""
        return path, "unknown key (a typo?" + _suggest(key, parent) + ")"
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        key = str(ctx.get("discriminator", "'type'")).strip("'")
        path = _join(path, key)
        if kind == "union_tag_not_found":
            return path, "missing required key"
        tag = value.get(key) if isinstance(value, Mapping) else None
        return path, f"must be one of {ctx.get('expected_tags', '')}, got {_show(tag)}"
    if kind == "literal_error":
        return path, f"must be {ctx.get('expected', '')}, got {_show(value)}"
    if kind in ("model_attributes_type", "model_type", "dict_type"):
        return path, f"must be an object, got {_show(value)}"
    if kind in ("list_type", "tuple_type"):
        return path, f"must be a list, got {_show(value)}"
    if kind == "too_short":
        return path, "must not be empty"
    if kind == "value_error" and "error" in ctx:
        return path, str(ctx["error"])
    return path, str(error.get("msg", "is invalid"))


def _check_header(data: dict[str, Any]) -> list[tuple[str, str]]:
    errors: list[tuple[str, str]] = []
    if "format" not in data:
        errors.append(("format", f"missing required key (must be {SESSION_FORMAT!r})"))
    elif data["format"] != SESSION_FORMAT:
        errors.append(("format", f"must be {SESSION_FORMAT!r}, got {_show(data['format'])}"))
    version = data.get("version")
    if "version" not in data:
        errors.append(("version", "missing required key"))
    elif isinstance(version, bool) or not isinstance(version, int):
        errors.append(("version", f"must be an integer, got {_show(version)}"))
    elif version > SESSION_VERSION:
        errors.append(
            (
                "version",
                f"this file is version {_show(version)}, but this Marble reads session files "
                f"up to version {SESSION_VERSION}; update Marble to open it",
            )
        )
    elif version < min(MIGRATIONS, default=SESSION_VERSION):
        oldest = min(MIGRATIONS, default=SESSION_VERSION)
        errors.append(
            (
                "version",
                f"must be between {oldest} and {SESSION_VERSION}, got {_show(version)}"
                if oldest < SESSION_VERSION
                else f"must be {SESSION_VERSION} (there is no older session format), "
                f"got {_show(version)}",
            )
        )
    return errors


def _migrate(data: dict[str, Any]) -> dict[str, Any]:
    version = data["version"]
    while version < SESSION_VERSION:
        data = {**MIGRATIONS[version](data), "version": version + 1}
        version += 1
    return data


def _decode(raw: bytes) -> str:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        line = raw.count(b"\n", 0, err.start) + 1
        column = err.start - (raw.rfind(b"\n", 0, err.start) + 1) + 1
        raise _Refused(
            f"not UTF-8 text: invalid byte 0x{raw[err.start]:02x} at line {line} column {column}"
        ) from None
    return text


class _Refused(Exception):
    """Internal: the whole document is refused with one message at ``<root>``."""


def loads_session(
    text: str | bytes,
    *,
    source: str = "<string>",
    base_dir: Path | None = None,
    allow_outside: bool = False,
) -> Session:
    """Parse and validate a session document.

    Parameters
    ----------
    text : str or bytes
        The JSON document (bytes must be UTF-8; a leading byte order mark is ignored).
    source : str
        Name used in error messages (the file name).
    base_dir : Path, optional
        Folder that relative mesh paths are resolved against; when given, mesh files must exist
        and lie inside it (absolute paths, ``..`` or symlinks out of it are refused).
    allow_outside : bool
        Accept mesh paths that leave ``base_dir`` (the command line's ``--allow-outside``).

    Returns
    -------
    Session
        The validated session (migrated to :data:`SESSION_VERSION`).

    Raises
    ------
    SessionError
        For anything that is not a valid session: every problem found, in one message.
    """
    try:
        return _loads(text, source, base_dir, allow_outside)
    except _Refused as err:
        raise SessionError(source, [(_ROOT, str(err))]) from None
    except RecursionError:
        raise SessionError(source, [(_ROOT, "nested too deeply to be a session file")]) from None


def _loads(
    text: str | bytes, source: str, base_dir: Path | None, allow_outside: bool = False
) -> Session:
    if isinstance(text, bytes | bytearray | memoryview):
        raw = bytes(text)
        if len(raw) > MAX_SESSION_BYTES:
            raise _Refused(_too_large(len(raw)))
        text = _decode(raw)
    elif not isinstance(text, str):
        raise TypeError(f"loads_session expects str or bytes, got {type(text).__name__}")
    elif len(text) > MAX_SESSION_BYTES or (
        4 * len(text) > MAX_SESSION_BYTES
        and len(text.encode("utf-8", "surrogatepass")) > MAX_SESSION_BYTES
    ):
        raise _Refused(_too_large(len(text.encode("utf-8", "surrogatepass"))))
    text = text.removeprefix("\ufeff")
    try:
        data, duplicated = _parse_json(text)
    except json.JSONDecodeError as err:
        raise _Refused(f"invalid JSON at line {err.lineno} column {err.colno}: {err.msg}") from None
    if not isinstance(data, dict):
        raise _Refused(f"a session file must hold a JSON object, got {_show(data)}")

    errors = _duplicate_keys(data, duplicated) if duplicated else []
    header = _check_header(data)
    if header:  # a file of another kind or version: its other keys mean nothing to us
        raise SessionError(source, errors + header)
    data = _migrate(data)
    context: dict[str, Any] = {"base_dir": Path(base_dir) if base_dir is not None else None,
               "allow_outside": bool(allow_outside)}
    try:
        session = _validate(data, context, errors)
    except SessionError as err:
        raise SessionError(source, err.errors) from None
    session._base_dir = context["base_dir"]
    session._source_name = source
    session._allow_outside = bool(allow_outside)
    return session


def _validate(
    data: dict[str, Any], context: dict[str, Any], errors: list[tuple[str, str]]
) -> Session:
    """Validate a current-version document, or raise SessionError with ``errors`` and its own.

    The steps are validated in chunks, so that a hostile file with millions of bad steps stops
    after :data:`_MAX_ERRORS` problems instead of building millions of error reports.
    """
    seen = set(errors)

    def add(items: Iterable[Mapping[str, Any]]) -> None:
        for item in items:
            entry = _convert(item)
            if entry not in seen and len(errors) < _MAX_ERRORS:
                seen.add(entry)
                errors.append(entry)

    steps = data.get("steps")
    if isinstance(steps, list) and len(steps) > MAX_STEPS:
        # Refused before any step is validated: the cap bounds the time validation takes.
        errors.append(("steps", f"has {len(steps):,} steps; a session holds at most "
                                f"{MAX_STEPS:,}"))
        raise SessionError("", errors)
    head = {**data, "steps": []} if isinstance(steps, list) else data
    session: Session | None = None
    try:
        session = Session.model_validate(head, by_alias=True, by_name=False, context=context)
    except ValidationError as err:
        add(err.errors(include_url=False))
    validated: list[Any] = []
    if isinstance(steps, list):
        for start in range(0, len(steps), _STEP_CHUNK):
            if len(errors) >= _MAX_ERRORS:
                errors.append((_ROOT, "... and more problems (listing stopped here)"))
                break
            chunk = steps[start : start + _STEP_CHUNK]
            try:
                validated += _STEPS.validate_python(
                    chunk, by_alias=True, by_name=False, context=context
                )
            except ValidationError as err:
                add(
                    {**item, "loc": ("steps", start + int(item["loc"][0]), *item["loc"][1:])}
                    for item in err.errors(include_url=False)[:_MAX_ERRORS]
                )
    if errors or session is None:
        raise SessionError("", errors)
    # The head and every step are validated: put them together without validating the steps a
    # second time (model_validate would build every step's tool again, doubling the time).
    return BaseModel.model_copy(session, update={"steps": validated})


_STEPS: TypeAdapter[list[Step]] = TypeAdapter(list[Step])
_STEP_CHUNK = 256


def _too_large(size: int) -> str:
    return (
        f"file is too large ({size} bytes; session files are limited to "
        f"{MAX_SESSION_BYTES} bytes = {MAX_SESSION_BYTES // 2**20} MiB)"
    )


def load_session(path: str | os.PathLike[str], *, allow_outside: bool = False) -> Session:
    """Load and validate a session file; relative mesh paths resolve against its folder.

    Mesh paths must stay inside that folder unless ``allow_outside`` (see :func:`loads_session`).

    Raises
    ------
    SessionError
        If the file is missing, unreadable, larger than :data:`MAX_SESSION_BYTES` (checked
        before reading), or not a valid session.
    """
    p = Path(path)
    source = p.name or str(p)

    def refuse(message: str) -> SessionError:
        return SessionError(source, [(_ROOT, message)])

    raw = b""
    try:
        st = os.stat(p)
        if stat.S_ISREG(st.st_mode) and st.st_size <= MAX_SESSION_BYTES:
            with open(p, "rb") as f:
                raw = f.read(MAX_SESSION_BYTES + 1)
    except FileNotFoundError:
        raise refuse(f"file not found: {str(p)!r}") from None
    except PermissionError:
        raise refuse(f"permission denied: {str(p)!r}") from None
    except OSError as err:
        raise refuse(f"cannot read {str(p)!r}: {err.strerror or err}") from None
    except ValueError as err:  # e.g. an embedded NUL character in the name
        raise refuse(f"invalid file name: {err}") from None
    if stat.S_ISDIR(st.st_mode):
        raise refuse(f"is a directory, not a session file: {str(p)!r}")
    if not stat.S_ISREG(st.st_mode):
        raise refuse(f"is not a regular file: {str(p)!r}")
    if st.st_size > MAX_SESSION_BYTES or len(raw) > MAX_SESSION_BYTES:  # (or it grew)
        raise refuse(_too_large(max(st.st_size, len(raw))))
    return loads_session(raw, source=source, base_dir=p.absolute().parent,
                         allow_outside=allow_outside)


# ---------------------------------------------------------------------------------------------
# saving


_LAST_STEP_KEYS = ("enabled", "label")


def _document(session: Session) -> dict[str, Any]:
    data = session.model_dump(by_alias=True, exclude_none=True)
    steps = []
    for step in data["steps"]:
        ordered = {"type": step["type"]}
        ordered.update((k, v) for k, v in step.items() if k not in ("type", *_LAST_STEP_KEYS))
        ordered.update((k, step[k]) for k in _LAST_STEP_KEYS if k in step)
        steps.append(ordered)
    data["steps"] = steps
    return data


def _pretty(value: Any, indent: str = "") -> str:
    """Pretty JSON: objects one key a line, lists of scalars inline."""
    if isinstance(value, dict):
        if not value:
            return "{}"
        inner = indent + "  "
        items = [
            f"{inner}{_STRING_ENCODER.encode(k)}: {_pretty(v, inner)}" for k, v in value.items()
        ]
        return "{\n" + ",\n".join(items) + "\n" + indent + "}"
    if isinstance(value, list | tuple):
        if not value:
            return "[]"
        if not any(isinstance(v, dict | list | tuple) for v in value):
            return "[" + ", ".join(_pretty(v) for v in value) + "]"
        inner = indent + "  "
        items = [inner + _pretty(v, inner) for v in value]
        return "[\n" + ",\n".join(items) + "\n" + indent + "]"
    return _scalar(value)


_STRING_ENCODER = json.JSONEncoder(ensure_ascii=False)


def _scalar(value: Any) -> str:
    if value is None:
        return "null"
    if value is True:
        return "true"
    if value is False:
        return "false"
    if isinstance(value, int):
        return int.__repr__(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"cannot save a non-finite number: {value!r}")
        return float.__repr__(value)  # the shortest text that reads back as the same float
    if isinstance(value, str):
        return _STRING_ENCODER.encode(value)
    raise TypeError(f"cannot save a {type(value).__name__} in a session file")


def dumps_session(session: Session) -> str:
    """The session as deterministic, pretty JSON (``load(dumps(s)) == s``, exact floats).

    Keys come in the models' order (``type`` first in steps), unset optional keys are omitted,
    ``metadata`` keeps its order, and the text ends with a newline.
    """
    return _pretty(_document(session)) + "\n"


def _link_or_copy(target: Path, mode: int) -> Path:
    """A new temporary name holding the current content of ``target`` (a hard link or a copy)."""
    for _ in range(100):
        link = temporary_path(target, "bak")
        try:
            os.link(target, link)
            return link
        except FileExistsError:
            continue
        except OSError:  # no hard links on this file system: copy instead
            break
    copy = temporary_path(target, "bak")
    fd = os.open(copy, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), mode)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(target.read_bytes())
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        os.unlink(copy)
        raise
    return copy


def save_session(session: Session, path: str | os.PathLike[str]) -> None:
    """Save atomically; the previous content (if different) becomes ``NAME.bak``.

    The writer is :func:`marble_core.fileutil.atomic_path`: the new text goes to a temporary
    file beside the target (flushed and fsynced); just before it is renamed over the target,
    the current file is hard-linked (or copied) to a temporary name and renamed to
    ``NAME.bak``; then the folder is fsynced. A crash at any moment leaves the target either
    old or new, never partial. A killed save may leave its temporary files
    (``.NAME.<pid>-<hex>[.bak].tmp.json``); the next save removes those of dead processes. A
    symlink target is followed (the file it points to is replaced, the link stays), a
    read-only target is refused and a replaced file keeps its mode. Saving identical content
    again changes nothing.

    Raises
    ------
    OSError
        If the file cannot be written or is read-only; the message names the target and no
        temporary file is left behind.
    """
    target = output_target(path)
    data = dumps_session(session).encode("utf-8")
    bak_tmp: list[Path] = []

    def backup(target: Path, st: os.stat_result | None) -> None:
        if st is None:
            return
        bak = target.with_name(f"{target.name}.bak")
        remove_stale_temporaries(bak)
        link = _link_or_copy(target, stat.S_IMODE(st.st_mode))
        bak_tmp.append(link)
        os.replace(link, bak)
        # rename() does nothing when both names are links to one file (a save killed after
        # its backup step left the backup and the target as one file): drop the extra name.
        if not os.path.lexists(link):
            bak_tmp.clear()

    try:
        try:
            st: os.stat_result | None = os.stat(target)
        except FileNotFoundError:
            st = None
        if st is not None and stat.S_ISREG(st.st_mode) and st.st_size == len(data):
            try:
                if target.read_bytes() == data:
                    return
            except OSError:
                pass
        atomic_write_bytes(path, data, before_replace=backup)
    except OSError as err:
        if err.errno is None:
            raise OSError(f"cannot save {str(path)!r}: {err}") from err
        reason = err.strerror or str(err)
        raise OSError(err.errno, f"cannot save {str(path)!r}: {reason}") from err
    finally:
        for leftover in bak_tmp:
            try:
                os.unlink(leftover)
            except OSError:
                pass
