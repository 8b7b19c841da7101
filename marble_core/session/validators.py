"""Value validators of session files: each accepts one JSON value or fails with one message.

Every message says what was expected and what was given (``must be > 0, got -1``); the loader
(:mod:`marble_core.session.loader`) puts the JSON path in front. The annotated types at the end
(:data:`Number`, :data:`Vec3`, :data:`Coord`, ...) are what the models of
:mod:`marble_core.session.schema` declare their fields with. Bounds on tool parameters come from
:mod:`marble_core.tools`, so the rules live in one place.

Examples
--------
>>> from pydantic import TypeAdapter
>>> TypeAdapter(Vec3).validate_python([1, 2, 3])
(1.0, 2.0, 3.0)
>>> show([1, "two", {"three": 3}, [[4]], 5, 6])
"[1, 'two', {'three': 3}, [[...]], 5, ...]"
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Callable, Mapping
from typing import Annotated, Any, NoReturn

import numpy as np
from pydantic import PlainValidator
from pydantic_core import PydanticCustomError

from marble_core.tools import MAX_COORDINATE, check_length, check_magnitude

__all__ = [
    "BadNumber",
    "Color",
    "Coord",
    "Direction",
    "Flag",
    "Length",
    "Number",
    "Size3",
    "Text",
    "Vec3",
    "coordinates",
    "fail",
    "fail_at",
    "integer",
    "nonempty_text",
    "ranged",
    "show",
]


# ---------------------------------------------------------------------------------------------
# failing and showing values


class BadNumber:
    """A JSON number Python cannot hold as a finite float (``NaN``, ``1e400``, 5000 digits)."""

    __slots__ = ("text",)

    def __init__(self, text: str) -> None:
        self.text = text

    def __repr__(self) -> str:
        return self.text if len(self.text) <= 24 else self.text[:20] + "..."


def fail(message: str) -> NoReturn:
    """Fail validation of the current value with ``message`` (reported at its JSON path)."""
    raise PydanticCustomError("marble", "{message}", {"message": message})


def fail_at(field: str, message: str) -> NoReturn:
    """Fail validation at ``field`` inside the current value (a key, or ``"[i]"`` for an item)."""
    raise PydanticCustomError(
        "marble_field", "{field}: {message}", {"message": message, "field": field}
    )


def show(value: Any, depth: int = 0) -> str:
    """A short, JSON-flavoured rendering of ``value`` for messages (bounded in size and depth)."""
    if value is None:
        return "null"
    if isinstance(value, bool | np.bool_):
        return "true" if value else "false"
    if isinstance(value, BadNumber):
        return repr(value)
    if isinstance(value, numbers.Integral):
        v = int(value)
        return str(v) if v.bit_length() < 100 else f"an integer of about {_digits(v)} digits"
    if isinstance(value, numbers.Real):
        return repr(float(value))
    if isinstance(value, str):
        return repr(value) if len(value) <= 40 else repr(value[:37]) + "..."
    if isinstance(value, np.ndarray):
        return show(value.tolist(), depth)
    if isinstance(value, list | tuple):
        items = list(value)
        if depth >= 2:
            return "[...]" if items else "[]"
        parts = [show(x, depth + 1) for x in items[:5]]
        return "[" + ", ".join(parts + (["..."] if len(items) > 5 else [])) + "]"
    if isinstance(value, Mapping):
        if depth >= 2 or not value:
            return "{...}" if value else "{}"
        keys = list(value)
        parts = [f"{show(k, 2)}: {show(value[k], depth + 1)}" for k in keys[:3]]
        return "{" + ", ".join(parts + (["..."] if len(keys) > 3 else [])) + "}"
    return f"a {type(value).__name__}"


def _digits(v: int) -> int:
    """Approximate number of decimal digits of ``v`` (without converting it to a string)."""
    return int(abs(v).bit_length() * 0.30103) + 1


# ---------------------------------------------------------------------------------------------
# value validators (every message says what was expected and what was given)


def _number(value: Any) -> float:
    if isinstance(value, BadNumber):
        fail(f"must be a finite number, got {value!r}")
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        fail(f"must be a number, got {show(value)}")
    try:
        x = float(value)
    except (OverflowError, ValueError, TypeError):
        fail(f"must be a finite number, got {show(value)}")
    if not math.isfinite(x):
        fail(f"must be a finite number, got {show(value)}")
    return x


def ranged(
    *, gt: float | None = None, ge: float | None = None, lt: float | None = None
) -> Callable[[Any], float]:
    """A validator of a finite number with the given exclusive (``gt``, ``lt``) or inclusive
    (``ge``) bounds."""

    def check(value: Any) -> float:
        x = _number(value)
        if gt is not None and not x > gt:
            fail(f"must be > {gt:g}, got {show(value)}")
        if ge is not None and not x >= ge:
            fail(f"must be >= {ge:g}, got {show(value)}")
        if lt is not None and not x < lt:
            fail(f"must be < {lt:g}, got {show(value)}")
        return x

    return check


def _vector(value: Any, *, positive: bool = False) -> tuple[float, float, float]:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list | tuple) or len(value) != 3:
        fail(f"must be a list of exactly 3 numbers, got {show(value)}")
    out = []
    for i, item in enumerate(value):
        try:
            x = _number(item)
        except PydanticCustomError as err:
            fail_at(f"[{i}]", str(err.context["message"]) if err.context else err.message())
        if positive and not x > 0:
            fail_at(f"[{i}]", f"must be > 0, got {show(item)}")
        out.append(x)
    return (out[0], out[1], out[2])


def _direction(value: Any) -> tuple[float, float, float]:
    v = _vector(value)
    length = math.hypot(*v)
    if not length > 1e-12:
        fail(f"must be a nonzero vector, got {show(value)}")
    if not length <= 1e150:  # numpy's norm squares the entries: zeros or NaN past this
        fail(f"must have a length of at most 1e150, got {show(value)}")
    return v


def coordinates(
    value: Any, bound: float = MAX_COORDINATE, why: str = "(float32 kernels)"
) -> tuple[float, float, float]:
    """Validate a point: three finite numbers of magnitude at most ``bound`` (``why`` says why).

    Raises
    ------
    pydantic_core.PydanticCustomError
        At ``[i]`` for the first entry out of bounds, or for the whole value.
    """
    v = _vector(value)
    for i, x in enumerate(v):
        problem = check_magnitude(x, bound, why)
        if problem:
            fail_at(f"[{i}]", problem)
    return v


def _length(value: Any) -> float:
    x = _number(value)
    if not x > 0:
        fail(f"must be > 0, got {show(value)}")
    problem = check_length(x)
    if problem:
        fail(problem)
    return x


def _size(value: Any) -> tuple[float, float, float]:
    v = _vector(value, positive=True)
    for i, x in enumerate(v):
        problem = check_length(x)
        if problem:
            fail_at(f"[{i}]", problem)
    return v


def _text(value: Any) -> str:
    if not isinstance(value, str):
        fail(f"must be a string, got {show(value)}")
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        fail(f"must be valid Unicode text (it holds a lone surrogate), got {show(value)}")
    return value


def nonempty_text(value: Any) -> str:
    """Validate a non-empty string of valid Unicode text."""
    text = _text(value)
    if not text:
        fail("must not be empty")
    return text


_COLOR_RE = re.compile(r"#[0-9a-fA-F]{6}")


def _color(value: Any) -> str:
    text = _text(value)
    if not _COLOR_RE.fullmatch(text):
        fail(f'must be a colour "#rrggbb" (6 hex digits), got {show(value)}')
    return text


def _flag(value: Any) -> bool:
    if not isinstance(value, bool | np.bool_):
        fail(f"must be true or false, got {show(value)}")
    return bool(value)


def integer(value: Any) -> int:
    """Validate an integer (``true``/``false`` and floats such as ``1.0`` are not integers)."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Integral):
        fail(f"must be an integer, got {show(value)}")
    return int(value)


# ---------------------------------------------------------------------------------------------
# the annotated types the models declare their fields with

#: A finite number.
Number = Annotated[float, PlainValidator(_number)]
#: Three finite numbers.
Vec3 = Annotated[tuple[float, float, float], PlainValidator(_vector)]
#: Three finite numbers, a nonzero vector of length at most 1e150.
Direction = Annotated[tuple[float, float, float], PlainValidator(_direction)]
#: Three positive lengths.
Size3 = Annotated[tuple[float, float, float], PlainValidator(_size)]
#: A point in space: three numbers within ``MAX_COORDINATE`` (tools.py's bound).
Coord = Annotated[tuple[float, float, float], PlainValidator(coordinates)]
#: A length in [MIN_LENGTH, MAX_LENGTH].
Length = Annotated[float, PlainValidator(_length)]
#: A string of valid Unicode text.
Text = Annotated[str, PlainValidator(_text)]
#: A colour ``"#rrggbb"``.
Color = Annotated[str, PlainValidator(_color)]
#: ``true`` or ``false``.
Flag = Annotated[bool, PlainValidator(_flag)]
