"""The seven marbling tools of ``shared/spec/tools.md``: closed-form, volume-preserving maps.

Every tool is an immutable dataclass with a vectorised float64 ``forward`` map over ``(N, 3)``
arrays and its closed-form ``inverse``. Parameters are validated on construction; a bad value
raises :class:`ToolError` naming the JSON key of the offending field, so session loading can
report the exact JSON path.

Examples
--------
>>> import numpy as np
>>> from marble_core.tools import Line
>>> line = Line(point=(0, 0, 0), direction=(0, 0, 1), alpha=1.0, lam=0.5)
>>> q = line.forward(np.array([[1.0, 0.0, 0.0]]))
>>> q.round(6).tolist()
[[1.0, 0.0, 0.5]]
>>> np.allclose(line.inverse(q), [[1.0, 0.0, 0.0]])
True
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import MISSING, dataclass, fields, replace
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "Comb",
    "LIMITS",
    "Line",
    "MAX_COORDINATE",
    "MAX_LENGTH",
    "MAX_PHASE",
    "MAX_RATE",
    "MAX_STRENGTH",
    "MAX_SWIRL",
    "MIN_LENGTH",
    "Shell",
    "SphereInsertion",
    "Tool",
    "ToolError",
    "TOOL_TYPES",
    "Vortex",
    "Wave",
    "Weld",
    "frame_from_normal",
    "rotate",
    "tool_from_dict",
    "tri",
]

Decay = Literal["exponential", "hyperbolic"]
ArrayF = np.ndarray

# ---------------------------------------------------------------------------------------------
# value ranges
#
# The OpenCL kernels compute in float32 (about 7 significant digits, largest value 3.4e38);
# the numpy reference in float64. Every parameter is bounded to a range in which both agree
# (tests/test_limits.py checks each bound on both backends) and in which no derived value
# (r**3, 1/spacing, alpha * lambda, a bounding-box diagonal, a volume) can overflow.

#: Largest magnitude of a coordinate (tool points, centres, mesh vertices): float32 keeps
#: about 1e-3 absolute precision there.
MAX_COORDINATE = 1e4
#: Smallest and largest length (radii, sizes, spacing, periods, hyperbolic lambda, edges).
MIN_LENGTH = 1e-4
MAX_LENGTH = 1e4
#: Largest magnitude of a displacement strength (line/comb ``alpha``, wave ``amplitude``).
MAX_STRENGTH = 1e4
#: Largest magnitude of an angular rate, radians per unit length (weld ``twist``, wave
#: ``frequency``): a float32 angle of rate x distance keeps 1e-5 of a turn up to about 100.
MAX_RATE = 100.0
#: Largest magnitude of a shell or vortex ``alpha`` (an angle times a length): the float32
#: rotation angle keeps 1e-5 of the scene's diagonal while alpha / diagonal stays below ~100.
MAX_SWIRL = 100.0
#: Largest magnitude of a wave ``phase`` (radians; the kernels get it reduced modulo 2 pi).
MAX_PHASE = 1e3

#: The bounds above by name, for documentation and messages.
LIMITS: dict[str, float] = {
    "MAX_COORDINATE": MAX_COORDINATE,
    "MIN_LENGTH": MIN_LENGTH,
    "MAX_LENGTH": MAX_LENGTH,
    "MAX_STRENGTH": MAX_STRENGTH,
    "MAX_SWIRL": MAX_SWIRL,
    "MAX_RATE": MAX_RATE,
    "MAX_PHASE": MAX_PHASE,
}

_WHY = "(float32 kernels)"


def _g(x: float) -> str:
    """A bound as the message shows it (``1e+04`` reads worse than ``1e4``)."""
    text = f"{x:g}" if 1e-3 <= abs(x) < 1e4 else f"{x:.0e}"
    return text.replace("e+0", "e").replace("e+", "e").replace("e-0", "e-")


def check_magnitude(x: float, bound: float, why: str = _WHY) -> str | None:
    """The complaint about a finite ``x`` whose magnitude exceeds ``bound`` (else ``None``)."""
    if abs(x) <= bound:
        return None
    return f"must be at most {_g(bound)} in magnitude {why}, got {x!r}"


def check_length(x: float, *, zero: bool = False) -> str | None:
    """The complaint about a finite length outside [MIN_LENGTH, MAX_LENGTH] (else ``None``).

    With ``zero``, 0 is allowed too (a shell of radius 0).
    """
    if zero and x == 0:
        return None
    if x < MIN_LENGTH:
        low = f"0 or at least {_g(MIN_LENGTH)}" if zero else f"at least {_g(MIN_LENGTH)}"
        return f"must be {low} {_WHY}, got {x!r}"
    if x > MAX_LENGTH:
        return f"must be at most {_g(MAX_LENGTH)} {_WHY}, got {x!r}"
    return None


class ToolError(ValueError):
    """A tool parameter is invalid.

    Parameters
    ----------
    field : str
        JSON key of the offending parameter (e.g. ``"lambda"`` or ``"direction"``).
    message : str
        What was expected and what was given.
    """

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


# ---------------------------------------------------------------------------------------------
# shared helpers


def _vec3(value: Any, name: str) -> tuple[float, float, float]:
    if type(value) is tuple and len(value) == 3 and all(type(x) is float for x in value):
        # what sessions hand over: skip numpy, which costs more than the check on 3 numbers
        if not all(math.isfinite(x) for x in value):
            raise ToolError(name, f"must be finite, got {value!r}")
        return value
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ToolError(name, f"must be a list of 3 numbers, got {value!r}") from None
    if arr.shape != (3,):
        raise ToolError(name, f"must be a list of 3 numbers, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ToolError(name, f"must be finite, got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _coord(value: Any, name: str) -> tuple[float, float, float]:
    """A point: three finite numbers, each within :data:`MAX_COORDINATE`."""
    v = _vec3(value, name)
    for i, x in enumerate(v):
        problem = check_magnitude(x, MAX_COORDINATE)
        if problem:
            raise ToolError(f"{name}[{i}]", problem)
    return v


def _bounded(value: Any, name: str, bound: float) -> float:
    x = _finite(value, name)
    problem = check_magnitude(x, bound)
    if problem:
        raise ToolError(name, problem)
    return x


def _length(value: Any, name: str, *, zero: bool = False) -> float:
    x = _finite(value, name)
    if not (x > 0 or (zero and x == 0)):
        raise ToolError(name, f"must be {'>= 0' if zero else '> 0'}, got {value!r}")
    problem = check_length(x, zero=zero)
    if problem:
        raise ToolError(name, problem)
    return x


def _unit(value: Any, name: str) -> tuple[float, float, float]:
    v = np.asarray(_vec3(value, name))
    scale = float(np.max(np.abs(v)))
    if scale > 1e150:  # the norm would overflow to infinity: scale first
        v = v / scale
    norm = float(np.linalg.norm(v))
    if not norm > 1e-12:
        raise ToolError(name, f"must be a nonzero vector, got {list(value)!r}")
    u = v / norm
    return (float(u[0]), float(u[1]), float(u[2]))


def _finite(value: Any, name: str) -> float:
    if isinstance(value, bool):
        raise ToolError(name, f"must be a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ToolError(name, f"must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ToolError(name, f"must be finite, got {value!r}")
    return x


def _check_decay(decay: str, lam: float, *, signed: bool) -> None:
    """Check ``lambda`` for the decay (exponential: (0, 1); hyperbolic: a length)."""
    if decay == "exponential":
        if not 0.0 < lam < 1.0:
            raise ToolError("lambda", f"must be in (0, 1) for exponential decay, got {lam!r}")
    elif decay == "hyperbolic":
        if signed:
            raise ToolError(
                "decay", "vortex supports only exponential decay (its distance is signed)"
            )
        if not lam > 0.0:
            raise ToolError("lambda", f"must be > 0 for hyperbolic decay, got {lam!r}")
        problem = check_length(lam)
        if problem:
            raise ToolError("lambda", problem)
    else:
        raise ToolError("decay", f"must be 'exponential' or 'hyperbolic', got {decay!r}")


def decay_value(x: ArrayF, alpha: float, lam: float, decay: str) -> ArrayF:
    """Evaluate the decay ``D(x)`` of tools.md (exponential or hyperbolic)."""
    if decay == "exponential":
        return alpha * np.exp(x * math.log(lam))
    return alpha * lam / (x + lam)


def tri(s: ArrayF, k: float) -> ArrayF:
    """Distance from ``s`` to the nearest multiple of ``k`` (floored modulo, tools.md)."""
    return k / 2.0 - np.abs(np.mod(s, k) - k / 2.0)


def rotate(v: ArrayF, axis: ArrayF, theta: ArrayF) -> ArrayF:
    """Rotate rows of ``v`` about the unit ``axis`` by per-row angles ``theta`` (right hand)."""
    c = np.cos(theta)[:, None]
    s = np.sin(theta)[:, None]
    m = np.asarray(axis, dtype=np.float64)
    mv = v @ m
    return v * c + np.cross(m, v) * s + np.outer(mv, m) * (1.0 - c)


def frame_from_normal(
    normal: ArrayLike, axis: ArrayLike | None = None
) -> tuple[ArrayF, ArrayF, ArrayF]:
    """Return the wave tool's right-handed frame ``(n, u, v)`` (tools.md).

    ``u`` is ``axis`` made orthogonal to ``n``, or ``normalise(n × e)`` with ``e`` the world axis
    least aligned with ``n`` (first of x, y, z on ties); ``v = n × u``.
    """
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    if axis is None:
        e = np.zeros(3)
        e[int(np.argmin(np.abs(n)))] = 1.0
        u = np.cross(n, e)
    else:
        a = np.asarray(axis, dtype=np.float64)
        u = a - (a @ n) * n
    u = u / np.linalg.norm(u)
    v = np.cross(n, u)
    return n, u, v


def _points(p: ArrayF) -> ArrayF:
    p = np.asarray(p, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {p.shape}")
    return p


def _line_distance(q: ArrayF, m: ArrayF) -> ArrayF:
    """Distance of rows ``q`` (relative to a point on the line) from the line along ``m``."""
    along = q @ m
    perp = q - np.outer(along, m)
    return np.sqrt(np.einsum("ij,ij->i", perp, perp))


# ---------------------------------------------------------------------------------------------
# tools


@dataclass(frozen=True)
class Tool:
    """Base class of all tools: a volume-preserving bijection of R^3."""

    type: ClassVar[str] = ""
    #: JSON key -> dataclass attribute, where they differ.
    _json_names: ClassVar[dict[str, str]] = {}

    def forward(self, points: ArrayF) -> ArrayF:  # pragma: no cover - abstract
        """Map rest points ``(N, 3)`` to deformed points."""
        raise NotImplementedError

    def inverse(self, points: ArrayF) -> ArrayF:  # pragma: no cover - abstract
        """Map deformed points back; ``inverse(forward(p)) == p``."""
        raise NotImplementedError

    #: Attributes scaled by :meth:`at_strength` (the tool's "amount").
    _strength_fields: ClassVar[tuple[str, ...]] = ()

    def at_strength(self, t: float) -> Tool:
        """The same tool grown to fraction ``t`` of its strength (``t = 0``: the identity).

        Used to animate a history, each step growing from zero to full strength (Fig. 8).
        """
        t = float(t)
        changes: dict[str, Any] = {}
        for name in self._strength_fields:
            value = getattr(self, name)
            changes[name] = tuple(t * x for x in value) if isinstance(value, tuple) else t * value
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-style parameters (keys as in tools.md), including ``type``."""
        inv = {v: k for k, v in self._json_names.items()}
        out: dict[str, Any] = {"type": self.type}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None:
                continue
            out[inv.get(f.name, f.name)] = list(value) if isinstance(value, tuple) else value
        return out


@dataclass(frozen=True)
class SphereInsertion(Tool):
    """Sphere insertion (Eq. 2): pushes space radially to make room for a sphere of ``radius``."""

    center: tuple[float, float, float]
    radius: float
    type: ClassVar[str] = "sphere"
    #: Relative offset applied to a point lying exactly at the centre (the map is singular there).
    JITTER: ClassVar[float] = 1e-9

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _coord(self.center, "center"))
        object.__setattr__(self, "radius", _length(self.radius, "radius"))

    def forward(self, points: ArrayF) -> ArrayF:
        q = _points(points) - np.asarray(self.center)
        d = np.sqrt(np.einsum("ij,ij->i", q, q))
        at_center = d <= self.JITTER * self.radius * 1e-3
        if np.any(at_center):
            q = q.copy()
            q[at_center] = (self.JITTER * self.radius, 0.0, 0.0)
            d = np.where(at_center, self.JITTER * self.radius, d)
        # (P - C)/d * cbrt(d^3 + r^3) avoids overflow of r^3/d^3 near the centre.
        scale = np.cbrt(d**3 + self.radius**3) / d
        return np.asarray(self.center) + q * scale[:, None]

    def at_strength(self, t: float) -> Tool:
        """The drop grown to ``t`` of its volume (``t = 0``: a vanishing drop)."""
        radius = max(float(t), 1e-9) ** (1.0 / 3.0) * self.radius
        # A growing drop passes below MIN_LENGTH (a session value's bound): no new validation,
        # r**3 of a smaller radius cannot overflow.
        grown = object.__new__(SphereInsertion)
        object.__setattr__(grown, "center", self.center)
        object.__setattr__(grown, "radius", radius)
        return grown

    def inside(self, points: ArrayF) -> np.ndarray:
        """True where a deformed point lies inside the inserted sphere (no preimage)."""
        q = _points(points) - np.asarray(self.center)
        return np.einsum("ij,ij->i", q, q) <= self.radius**2

    def inverse(self, points: ArrayF) -> ArrayF:
        """Inverse map; points inside the inserted sphere (see :meth:`inside`) map to the centre."""
        q = _points(points) - np.asarray(self.center)
        d = np.sqrt(np.einsum("ij,ij->i", q, q))
        rest = np.cbrt(np.maximum(d**3 - self.radius**3, 0.0))
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.where(d > 0, rest / np.where(d > 0, d, 1.0), 0.0)
        return np.asarray(self.center) + q * scale[:, None]


@dataclass(frozen=True)
class _Translational(Tool):
    """Tools whose displacement along ``m`` leaves their distance function unchanged."""

    def displacement(self, points: ArrayF) -> ArrayF:  # pragma: no cover - abstract
        raise NotImplementedError

    def forward(self, points: ArrayF) -> ArrayF:
        p = _points(points)
        return p + self.displacement(p)

    def inverse(self, points: ArrayF) -> ArrayF:
        q = _points(points)
        return q - self.displacement(q)


@dataclass(frozen=True)
class Line(_Translational):
    """Line tool (Eq. 3): ``P + D(d(P)) m``."""

    point: tuple[float, float, float]
    direction: tuple[float, float, float]
    alpha: float
    lam: float
    decay: Decay = "exponential"
    type: ClassVar[str] = "line"
    _json_names: ClassVar[dict[str, str]] = {"lambda": "lam"}
    _strength_fields: ClassVar[tuple[str, ...]] = ("alpha",)

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", _coord(self.point, "point"))
        object.__setattr__(self, "direction", _unit(self.direction, "direction"))
        object.__setattr__(self, "alpha", _bounded(self.alpha, "alpha", MAX_STRENGTH))
        object.__setattr__(self, "lam", _finite(self.lam, "lambda"))
        _check_decay(self.decay, self.lam, signed=False)

    def distance(self, p: ArrayF) -> ArrayF:
        """The tool's distance function (to the line, for :class:`Line`)."""
        return _line_distance(p - np.asarray(self.point), np.asarray(self.direction))

    def displacement(self, p: ArrayF) -> ArrayF:
        amount = decay_value(self.distance(p), self.alpha, self.lam, self.decay)
        return np.outer(amount, self.direction)


@dataclass(frozen=True)
class Comb(Line):
    """Comb tool (Eq. 4): a line tool with a periodic distance (``concentric`` or ``rake``)."""

    spacing: float = 1.0
    layout: Literal["concentric", "rake"] = "concentric"
    spine: tuple[float, float, float] | None = None
    type: ClassVar[str] = "comb"

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "spacing", _length(self.spacing, "spacing"))
        if self.layout not in ("concentric", "rake"):
            raise ToolError("layout", f"must be 'concentric' or 'rake', got {self.layout!r}")
        if self.spine is not None:
            n = np.asarray(_vec3(self.spine, "spine"))
            m = np.asarray(self.direction)
            perp = n - (n @ m) * m
            if not np.linalg.norm(perp) > 1e-9 * max(float(np.linalg.norm(n)), 1e-300):
                raise ToolError("spine", "must not be parallel to direction")
            object.__setattr__(self, "spine", _vec3(self.spine, "spine"))

    def rake_frame(self) -> tuple[ArrayF, ArrayF]:
        """The rake's in-plane unit vectors ``(n', b)``; ``n'`` is the tine spacing direction."""
        m = np.asarray(self.direction)
        _, n_prime, _ = frame_from_normal(m, self.spine)
        return n_prime, np.cross(m, n_prime)

    def distance(self, p: ArrayF) -> ArrayF:
        q = p - np.asarray(self.point)
        k = self.spacing
        if self.layout == "concentric":
            return tri(_line_distance(q, np.asarray(self.direction)), k)
        n_prime, b = self.rake_frame()
        return np.hypot(tri(q @ n_prime, k), q @ b)


@dataclass(frozen=True)
class Shell(Tool):
    """Shell tool (Eq. 5): rotation about an axis, strongest on a sphere or cylinder."""

    point: tuple[float, float, float]
    direction: tuple[float, float, float]
    radius: float
    alpha: float
    lam: float
    shape: Literal["spherical", "cylindrical"] = "spherical"
    decay: Decay = "exponential"
    type: ClassVar[str] = "shell"
    _json_names: ClassVar[dict[str, str]] = {"lambda": "lam"}
    _strength_fields: ClassVar[tuple[str, ...]] = ("alpha",)
    _signed: ClassVar[bool] = False

    def __post_init__(self) -> None:
        if self.shape not in ("spherical", "cylindrical"):
            raise ToolError("shape", f"must be 'spherical' or 'cylindrical', got {self.shape!r}")
        object.__setattr__(self, "point", _coord(self.point, "point"))
        object.__setattr__(self, "direction", _unit(self.direction, "direction"))
        object.__setattr__(self, "radius", _length(self.radius, "radius", zero=True))
        object.__setattr__(self, "alpha", _bounded(self.alpha, "alpha", MAX_SWIRL))
        object.__setattr__(self, "lam", _finite(self.lam, "lambda"))
        _check_decay(self.decay, self.lam, signed=self._signed)

    def angle(self, q: ArrayF, alpha: float) -> ArrayF:
        """Rotation angle θ at rows ``q = P - A``, for strength ``alpha``."""
        m = np.asarray(self.direction)
        if self.shape == "spherical":
            d = np.sqrt(np.einsum("ij,ij->i", q, q))
        else:
            d = _line_distance(q, m)
        x = d - self.radius if self._signed else np.abs(d - self.radius)
        with np.errstate(divide="ignore", invalid="ignore"):
            theta = decay_value(x, alpha, self.lam, self.decay) / d
        return np.where(d > 0, theta, 0.0)

    def _apply(self, points: ArrayF, alpha: float) -> ArrayF:
        a = np.asarray(self.point)
        q = _points(points) - a
        return a + rotate(q, np.asarray(self.direction), self.angle(q, alpha))

    def forward(self, points: ArrayF) -> ArrayF:
        return self._apply(points, self.alpha)

    def inverse(self, points: ArrayF) -> ArrayF:
        # d is invariant under rotation about the axis, so the inverse is the map with -alpha.
        return self._apply(points, -self.alpha)


@dataclass(frozen=True)
class Vortex(Shell):
    """Vortex tool (Sect. 3.5): a shell with signed distance, swirling smoothly through it."""

    type: ClassVar[str] = "vortex"
    _signed: ClassVar[bool] = True


@dataclass(frozen=True)
class Wave(_Translational):
    """Wave tool (Eqs. 6–8): displacement along ``n`` by an egg-crate or rings height field."""

    point: tuple[float, float, float]
    direction: tuple[float, float, float]
    amplitude: tuple[float, ...]
    frequency: tuple[float, ...]
    phase: tuple[float, ...] | None = None
    pattern: Literal["eggcrate", "rings"] = "eggcrate"
    axis: tuple[float, float, float] | None = None
    type: ClassVar[str] = "wave"
    _strength_fields: ClassVar[tuple[str, ...]] = ("amplitude",)

    def __post_init__(self) -> None:
        if self.pattern not in ("eggcrate", "rings"):
            raise ToolError("pattern", f"must be 'eggcrate' or 'rings', got {self.pattern!r}")
        count = 2 if self.pattern == "eggcrate" else 1
        object.__setattr__(self, "point", _coord(self.point, "point"))
        object.__setattr__(self, "direction", _unit(self.direction, "direction"))
        phase = self.phase if self.phase is not None else [0.0] * count
        for name, value, bound in (
            ("amplitude", self.amplitude, MAX_STRENGTH),
            ("frequency", self.frequency, MAX_RATE),
            ("phase", phase, MAX_PHASE),
        ):
            if isinstance(value, str) or not isinstance(value, Sequence | np.ndarray):
                raise ToolError(name, f"must be a list of {count} numbers, got {value!r}")
            if len(value) != count:
                raise ToolError(
                    name,
                    f"must have {count} entr{'ies' if count == 2 else 'y'} for pattern "
                    f"{self.pattern!r}, got {len(value)}",
                )
            object.__setattr__(
                self,
                name,
                tuple(_bounded(x, f"{name}[{i}]", bound) for i, x in enumerate(value)),
            )
        if self.axis is not None:
            a = np.asarray(_vec3(self.axis, "axis"))
            n = np.asarray(self.direction)
            if not np.linalg.norm(a - (a @ n) * n) > 1e-9 * max(float(np.linalg.norm(a)), 1e-300):
                raise ToolError("axis", "must not be parallel to direction (or zero)")
            object.__setattr__(self, "axis", _vec3(self.axis, "axis"))

    def frame(self) -> tuple[ArrayF, ArrayF, ArrayF]:
        """The local frame ``(n, u, v)`` of tools.md."""
        return frame_from_normal(self.direction, self.axis)

    def height(self, p: ArrayF) -> ArrayF:
        """The height field ``g(x, y)`` at points ``p``."""
        n, u, v = self.frame()
        q = p - np.asarray(self.point)
        x = q @ u
        y = q @ v
        a = self.amplitude
        w = self.frequency
        ph = self.phase
        assert ph is not None
        if self.pattern == "eggcrate":
            return a[0] * np.sin(w[0] * x + ph[0]) + a[1] * np.sin(w[1] * y + ph[1])
        return a[0] * np.sin(w[0] * np.hypot(x, y) + ph[0])

    def displacement(self, p: ArrayF) -> ArrayF:
        return np.outer(self.height(p), self.frame()[0])


@dataclass(frozen=True)
class Weld(Tool):
    """Welding tool (Eq. 9): twist about an axis growing with the unsigned distance along it."""

    point: tuple[float, float, float]
    direction: tuple[float, float, float]
    twist: float
    type: ClassVar[str] = "weld"
    _strength_fields: ClassVar[tuple[str, ...]] = ("twist",)

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", _coord(self.point, "point"))
        object.__setattr__(self, "direction", _unit(self.direction, "direction"))
        object.__setattr__(self, "twist", _bounded(self.twist, "twist", MAX_RATE))

    def _apply(self, points: ArrayF, twist: float) -> ArrayF:
        a = np.asarray(self.point)
        m = np.asarray(self.direction)
        q = _points(points) - a
        return a + rotate(q, m, twist * np.abs(q @ m))

    def forward(self, points: ArrayF) -> ArrayF:
        return self._apply(points, self.twist)

    def inverse(self, points: ArrayF) -> ArrayF:
        return self._apply(points, -self.twist)


TOOL_TYPES: dict[str, type[Tool]] = {
    cls.type: cls for cls in (SphereInsertion, Line, Comb, Shell, Vortex, Wave, Weld)
}

#: Keys of a step that belong to the session, not to the tool's parameters.
_STEP_KEYS = frozenset({"type", "enabled", "label", "color", "name", "pattern"})


def tool_from_dict(step: Mapping[str, Any]) -> Tool:
    """Build a tool from a JSON-style step (keys as in tools.md / session-v1.md).

    Session-only keys (``enabled``, ``label``, ``color``, ``name``, ``pattern``) are ignored.

    Raises
    ------
    ToolError
        Unknown type, unknown or missing key, or an invalid value; ``field`` names the key.
    """
    kind = step.get("type")
    cls = TOOL_TYPES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise ToolError("type", f"must be one of {sorted(TOOL_TYPES)}, got {kind!r}")
    if kind == "sphere":
        params = {k: v for k, v in step.items() if k not in _STEP_KEYS}
    else:
        params = {k: v for k, v in step.items() if k not in _STEP_KEYS - {"pattern"}}
    names = {f.name for f in fields(cls) if f.init}
    kwargs: dict[str, Any] = {}
    for key, value in params.items():
        attr = cls._json_names.get(key, key)
        if key == "lam" or attr not in names:
            raise ToolError(key, f"unknown key for a {kind!r} step")
        kwargs[attr] = value
    required = [
        f.name
        for f in fields(cls)
        if f.init
        and f.name not in kwargs
        and f.default is MISSING
        and f.default_factory is MISSING
    ]
    if required:
        inv = {v: k for k, v in cls._json_names.items()}
        name = inv.get(required[0], required[0])
        raise ToolError(name, f"missing required key for a {kind!r} step")
    return cls(**kwargs)

