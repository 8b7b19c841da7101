"""Reading session files: untrusted bytes in, a validated :class:`Session` or one error out.

:func:`load_session` and :func:`loads_session` either return a fully validated, immutable
:class:`~marble_core.session.schema.Session` or raise one :class:`SessionError` naming the file,
the JSON path of every offending value and what was expected; they never half-load and never
raise anything else for bad input. The input is treated as hostile: the size is capped before
reading (:data:`MAX_SESSION_BYTES`), duplicate keys are refused at their path, numbers Python
cannot hold and nesting too deep for a session are refused, and a flood of problems is cut
short. Older versions are migrated (:data:`MIGRATIONS`) before validation.

Examples
--------
>>> loads_session('{"format": "marble-session", "version": 1, "steps": [{"type": "line"}]}',
...               source="a.marble.json")
Traceback (most recent call last):
...
marble_core.session.loader.SessionError: a.marble.json: steps[0].point: missing required key; ...
"""

from __future__ import annotations

import difflib
import functools
import gc
import json
import math
import os
import re
import stat
import types
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, TypeGuard, Union, get_args, get_origin

from pydantic import BaseModel, Discriminator, Tag, TypeAdapter, ValidationError
from pydantic.fields import FieldInfo

from marble_core.text import printable

from .schema import SESSION_FORMAT, SESSION_VERSION, Session, Step
from .validators import BadNumber, show

__all__ = [
    "MAX_SESSION_BYTES",
    "MAX_STEPS",
    "MIGRATIONS",
    "SessionError",
    "describe_error",
    "load_session",
    "loads_session",
]

#: Files larger than this are refused before they are read.
MAX_SESSION_BYTES = 16 * 1024 * 1024
#: Most steps a session holds (a history longer than this is refused as a whole).
MAX_STEPS = 10_000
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


class _Obj(dict):
    """A parsed JSON object that remembers the keys it had more than once."""

    duplicates: tuple[str, ...] = ()


# ---------------------------------------------------------------------------------------------
# parsing: numbers Python cannot hold, keys given twice


def _parse_float(text: str) -> float | BadNumber:
    x = float(text)
    return x if math.isfinite(x) else BadNumber(text)


def _parse_int(text: str) -> int | BadNumber:
    # Python refuses to convert more than 4300 digits (and no such number is finite as a float).
    return int(text) if len(text) <= 1000 else BadNumber(text)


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
            parse_constant=BadNumber,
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
        errors.extend((_ROOT, f"{_DUPLICATE}: {show(key)}") for key in obj.duplicates)
        if len(errors) >= _MAX_ERRORS:
            errors.append((_ROOT, "... and more duplicate keys (listing stopped here)"))
            break
    return errors


# ---------------------------------------------------------------------------------------------
# JSON paths of validation errors, derived from the models' field annotations
#
# A pydantic ``loc`` names the keys and indices down to a bad value, plus, where a value is a
# union, the member it was validated as: the discriminator's tag (``"line"``) of a
# discriminated union, or the member's name (``"Pattern"``) of a plain one. Those names are no
# part of the document, so the walk follows the annotations from :class:`Session` down to know
# where they stand and drops them. Any model, list, tuple, dict or union nested in the schema
# is followed the same way: a new nested model needs no change here.


@dataclass(frozen=True, slots=True)
class _Items:
    """A list, set or tuple: an index selects ``items[index]``, or ``items[0]`` if ``repeat``."""

    items: tuple[Any, ...]
    repeat: bool

    def at(self, key: str | int) -> Any:
        if not isinstance(key, int):
            return None
        if self.repeat:
            return self.items[0]
        return self.items[key] if 0 <= key < len(self.items) else None


@dataclass(frozen=True, slots=True)
class _Values:
    """A dict: every key selects ``value``."""

    value: Any

    def at(self, key: str | int) -> Any:
        return self.value


@dataclass(frozen=True, slots=True)
class _Members:
    """A union: the ``loc`` names the member next (a discriminator tag, or a member's name)."""

    members: Mapping[str, Any]
    #: A plain union's loc names a member even when it is no model (``"int"``, ``"list[...]"``).
    plain: bool


# A node of the walk: a model class, one of the three above, or None (a value pydantic locates
# nothing inside of, such as a number or a string).


def _node(annotation: Any, discriminator: Any = None) -> Any:
    """The node of a value annotated ``annotation`` (``discriminator``: its union's, if any)."""
    origin = get_origin(annotation)
    if origin is Annotated:
        base, *metadata = get_args(annotation)
        for item in metadata:
            found = getattr(item, "discriminator", None)  # Field(discriminator=...)
            if found is not None:
                discriminator = found
        return _node(base, discriminator)
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    if origin is Union or origin is types.UnionType:
        members = [m for m in get_args(annotation) if m is not type(None)]
        if len(members) == 1:  # X | None: pydantic names no member
            return _node(members[0], discriminator)
        if isinstance(discriminator, Discriminator):
            discriminator = discriminator.discriminator
        if discriminator is not None:
            return _Members({tag: _node(m) for m in members for tag in _tags(m, discriminator)},
                            plain=False)
        return _Members({m.__name__: m for m in members if _is_model(m)}, plain=True)
    args = get_args(annotation)
    if origin in (list, set, frozenset) or (origin is tuple and args[-1:] == (Ellipsis,)):
        return _Items((_node(args[0]),), repeat=True) if args else None
    if origin is tuple:
        return _Items(tuple(_node(a) for a in args), repeat=False)
    if origin is dict:
        return _Values(_node(args[1])) if args else None
    return None


def _tags(member: Any, discriminator: Any) -> list[str]:
    """The tags of a discriminated union's member: a :class:`pydantic.Tag`, or the literal
    values of its ``discriminator`` field."""
    if get_origin(member) is Annotated:
        for item in get_args(member)[1:]:
            if isinstance(item, Tag):
                return [item.tag]
        return _tags(get_args(member)[0], discriminator)
    if not (_is_model(member) and isinstance(discriminator, str)):
        return []
    field = _field(member, discriminator)
    if field is None or get_origin(field.annotation) is not Literal:
        return []
    return [str(value) for value in get_args(field.annotation)]


def _is_model(node: Any) -> TypeGuard[type[BaseModel]]:
    return isinstance(node, type) and issubclass(node, BaseModel)


def _field(model: type[BaseModel], name: str) -> FieldInfo | None:
    """The field of ``model`` called ``name`` (its Python name, else its alias)."""
    fields = model.model_fields
    return fields.get(name) or next((f for f in fields.values() if f.alias == name), None)


@functools.cache
def _children(model: type[BaseModel]) -> dict[str | int, Any]:
    """The node of each field of ``model`` by the key a ``loc`` names it with (alias or name).

    Cached per model class (a handful), never per key: unknown keys come from the file.
    """
    out: dict[str | int, Any] = {}
    for name, field in model.model_fields.items():
        out[name] = _node(field.annotation, field.discriminator)
    for name, field in model.model_fields.items():
        if field.alias is not None:
            out[field.alias] = out[name]  # the loader validates by alias
    return out


def _walk_loc(
    loc: Sequence[str | int], root: type[BaseModel] = Session
) -> tuple[list[str | int], type[BaseModel] | None]:
    """Turn a pydantic ``loc`` into JSON path parts, dropping the names of union members.

    Also returns the model class holding the last key (for "did you mean" suggestions).
    """
    parts: list[str | int] = []
    node: Any = root
    parent: type[BaseModel] | None = None
    for key in loc:
        if isinstance(node, _Members) and isinstance(key, str):
            if key in node.members or node.plain:
                node = node.members.get(key)
                continue
        parts.append(key)
        if _is_model(node):
            parent = node
            node = _children(node).get(key)
        else:
            parent = None
            node = node.at(key) if isinstance(node, _Items | _Values) else None
    return parts, parent


def _suggest(key: str, cls: type[BaseModel] | None) -> str:
    if cls is None:
        return ""
    names = [f.alias or name for name, f in cls.model_fields.items()]
    close = difflib.get_close_matches(key, names, n=1, cutoff=0.75)
    return f" did you mean {close[0]!r}?" if close else ""


def describe_error(
    error: Mapping[str, Any], root: type[BaseModel] = Session
) -> tuple[str, str]:
    """One pydantic error of validating ``root`` as ``(json path, message)``.

    Parameters
    ----------
    error : mapping
        An item of :meth:`pydantic.ValidationError.errors`.
    root : type of BaseModel
        The model validated; its fields' annotations tell the JSON path (any nesting).

    Returns
    -------
    tuple of (str, str)
        The path (``"steps[3].lambda"``, ``"<root>"``) and the message.
    """
    loc = tuple(error["loc"])
    is_key = bool(loc) and loc[-1] == "[key]"  # pydantic's marker for a bad dict key
    parts, parent = _walk_loc(loc[:-1] if is_key else loc, root)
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
        return path, f"must be one of {ctx.get('expected_tags', '')}, got {show(tag)}"
    if kind == "literal_error":
        return path, f"must be {ctx.get('expected', '')}, got {show(value)}"
    if kind in ("model_attributes_type", "model_type", "dict_type"):
        return path, f"must be an object, got {show(value)}"
    if kind in ("list_type", "tuple_type"):
        return path, f"must be a list, got {show(value)}"
    if kind == "too_short":
        return path, "must not be empty"
    if kind == "value_error" and "error" in ctx:
        return path, str(ctx["error"])
    return path, str(error.get("msg", "is invalid"))


# ---------------------------------------------------------------------------------------------
# loading


def _check_header(data: dict[str, Any]) -> list[tuple[str, str]]:
    errors: list[tuple[str, str]] = []
    if "format" not in data:
        errors.append(("format", f"missing required key (must be {SESSION_FORMAT!r})"))
    elif data["format"] != SESSION_FORMAT:
        errors.append(("format", f"must be {SESSION_FORMAT!r}, got {show(data['format'])}"))
    version = data.get("version")
    if "version" not in data:
        errors.append(("version", "missing required key"))
    elif isinstance(version, bool) or not isinstance(version, int):
        errors.append(("version", f"must be an integer, got {show(version)}"))
    elif version > SESSION_VERSION:
        errors.append(
            (
                "version",
                f"this file is version {show(version)}, but this Marble reads session files "
                f"up to version {SESSION_VERSION}; update Marble to open it",
            )
        )
    elif version < min(MIGRATIONS, default=SESSION_VERSION):
        oldest = min(MIGRATIONS, default=SESSION_VERSION)
        errors.append(
            (
                "version",
                f"must be between {oldest} and {SESSION_VERSION}, got {show(version)}"
                if oldest < SESSION_VERSION
                else f"must be {SESSION_VERSION} (there is no older session format), "
                f"got {show(version)}",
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
        raise _Refused(f"a session file must hold a JSON object, got {show(data)}")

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
    return session.located(context["base_dir"], allow_outside=bool(allow_outside),
                           source_name=source)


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
            entry = describe_error(item)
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

