"""Fixed-size float32 parameter records: the tool list as the OpenCL kernel reads it.

Every tool becomes one row of :data:`RECORD_SIZE` float32 values. Frames (the rake's ``n'``
and ``b``, the wave's ``n, u, v``), ``log(lambda)``, ``1/spacing`` and ``radius**3`` are
computed here in float64, so the kernel does no per-tool set-up and a parameter change, an
added or a removed step only rewrites rows of a buffer: the program is never rebuilt.

Points handed to the kernel are shifted by an ``origin`` (the centre of the rest points'
bounding box) so that float32 coordinates stay small; every tool is equivariant under a
translation of space together with its anchor point, so the records store ``point - origin``.

This module needs numpy only (no pyopencl): the layout is also turned into ``#define`` lines
that are prepended to the kernel source, so Python and OpenCL C share one definition.

Record layout (indices into a row)
----------------------------------
Each projection the kernel needs is ``s = p . F + F_O`` (three FMAs on the shifted point ``p``;
the tool point's ``- A . F`` is folded into ``F_O``), and strengths, the comb spacing, ``1/pi``
and ``log2`` are folded on the host, so each tool costs as few vector operations as possible.
Slots 28-31 are a union: the frame ``F_M`` (shell, weld), the wave's amplitudes and phase, or
the sphere's ``radius**3``.

====================  =====  ==================================================================
name                  index  meaning
====================  =====  ==================================================================
``TYPE``              0      type code, see :data:`TYPE_CODES` (0 = no-op)
``VARIANT``           1      1 for comb ``rake``, shell/vortex ``cylindrical``, wave ``rings``
``DECAY``             2      0 exponential, 1 hyperbolic
``ENABLED``           3      1 enabled, 0 disabled (the kernel skips the record)
``AX, AY, AZ``        4-6    tool point A (sphere centre C, wave origin O) minus ``origin``
``COEF``              7      folded strength: line/comb ``alpha`` (exponential) or
                             ``alpha lambda / k`` (hyperbolic; k = comb spacing, else 1);
                             shell/vortex the same over ``2 pi`` (k = 1); weld ``twist / 2 pi``
``MX, MY, MZ``        8-10   unit direction m (wave normal n)
``LAM``               11     log(lambda) (exponential) or lambda (hyperbolic)
``UX, UY, UZ``        12-14  unit u perpendicular to m (rake n', wave u)
``RADIUS``            15     sphere/shell/vortex radius
``VX, VY, VZ``        16-18  v = m x u (rake b = m x n', wave v = n x u)
``DL``                19     exponential ``k log2(lambda)``, hyperbolic ``lambda / k``
``FUX..FUZ, FUO``     20-23  projection on u: line/comb ``u / k``; shell/vortex/weld ``u``;
                             wave ``u f0 / pi`` (planar: offset plus ``phase0 / pi``)
``FVX..FVZ, FVO``     24-27  the same on v (planar wave: ``f1``, ``phase1``)
``FMX..FMZ, FMO``     28-31  projection on m (shell, weld: t = (p - A) . m)
``AMP0, AMP1, PHI``   28-30  wave amplitudes a, b and the rings' ``phase0 / pi``
``RADIUS3``           28     sphere radius**3
====================  =====  ==================================================================
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from marble_core.tools import (
    Comb,
    Line,
    Shell,
    SphereInsertion,
    Tool,
    Vortex,
    Wave,
    Weld,
    frame_from_normal,
)

__all__ = [
    "FIELDS",
    "RECORD_SIZE",
    "TYPE_CODES",
    "layout_defines",
    "pack_tool",
    "pack_tools",
]

#: Floats per record.
RECORD_SIZE = 32

#: Field name -> index in a record (see the module docstring).
FIELDS: dict[str, int] = {
    "TYPE": 0, "VARIANT": 1, "DECAY": 2, "ENABLED": 3,
    "AX": 4, "AY": 5, "AZ": 6, "COEF": 7,
    "MX": 8, "MY": 9, "MZ": 10, "LAM": 11,
    "UX": 12, "UY": 13, "UZ": 14, "RADIUS": 15,
    "VX": 16, "VY": 17, "VZ": 18, "DL": 19,
    "FUX": 20, "FUY": 21, "FUZ": 22, "FUO": 23,
    "FVX": 24, "FVY": 25, "FVZ": 26, "FVO": 27,
    "FMX": 28, "FMY": 29, "FMZ": 30, "FMO": 31,
    "AMP0": 28, "AMP1": 29, "PHI": 30,
    "RADIUS3": 28,
}

#: Tool type -> type code stored in ``TYPE``.
TYPE_CODES: dict[str, int] = {
    "sphere": 1, "line": 2, "comb": 3, "shell": 4, "vortex": 5, "wave": 6, "weld": 7,
}


def layout_defines() -> str:
    """``#define`` lines of the record layout and type codes for the kernel source."""
    lines = [f"#define REC_SIZE {RECORD_SIZE}"]
    lines += [f"#define R_{name} {index}" for name, index in FIELDS.items()]
    lines += [f"#define T_{name.upper()} {code}" for name, code in TYPE_CODES.items()]
    return "\n".join(lines) + "\n"


def _set(row: np.ndarray, name: str, values: Sequence[float] | np.ndarray) -> None:
    start = FIELDS[name]
    row[start:start + len(values)] = values


#: A projection ``F`` whose offset depends on the origin: (index of ``F_O``, ``F``, extra,
#: period or None); see :meth:`_Stack.at`.
_Projection = tuple[int, np.ndarray, float, "float | None"]


def _proj(
    row: np.ndarray,
    projections: list[_Projection],
    name: str,
    f: np.ndarray,
    extra: float = 0.0,
    period: float | None = None,
) -> None:
    """Set ``F`` and record how ``F_O = extra - a . F`` follows from the origin.

    The kernel's ``p . F + F_O`` is then ``(p - a) . F + extra``. Where the kernel uses the
    projection only through a function of ``period`` (a sine, the rake's tines), ``F_O`` is
    reduced modulo ``period`` in float64: a far tool point or a large phase would otherwise
    leave float32 no digits for the point's own part.
    """
    _set(row, name + "X", f)
    projections.append((FIELDS[name + "O"], f, float(extra), period))


def _decay(row: np.ndarray, tool: Line | Shell, scale: float) -> float:
    """``DECAY``, ``LAM`` and ``DL`` (distances in units of ``scale``); returns the decay
    coefficient (alpha, or alpha lambda / scale)."""
    if tool.decay == "exponential":
        row[FIELDS["LAM"]] = math.log(tool.lam)
        row[FIELDS["DL"]] = scale * math.log2(tool.lam)
        return float(tool.alpha)
    row[FIELDS["DECAY"]] = 1.0
    row[FIELDS["LAM"]] = tool.lam
    row[FIELDS["DL"]] = tool.lam / scale
    return tool.alpha * tool.lam / scale


def _frame(row: np.ndarray, projections: list[_Projection], m: np.ndarray, u: np.ndarray,
           v: np.ndarray, scale: float = 1.0, u_period: float | None = None) -> None:
    _set(row, "MX", m)
    _set(row, "UX", u)
    _set(row, "VX", v)
    _proj(row, projections, "FU", u / scale, period=u_period)
    _proj(row, projections, "FV", v / scale)


class _Stack:
    """Records of tools without their origin: every field but ``A`` and the projections'
    offsets, which :meth:`at` fills in for an origin, for all the tools at once. Frames and
    logarithms are computed once per tool (:func:`_template` caches a tool's own stack), and a
    history's stack once (:func:`_stack`), not once per evaluation: a Python loop over the
    tools took 3.7 s of a 14 s remesh under 2,500 tools (once per batch of new points).

    ``rows`` and ``points`` per tool; per projection (see :func:`_proj`) its tool, field, ``F``,
    extra offset and period (NaN: none)."""

    __slots__ = ("extra", "f", "index", "period", "periodic", "points", "rows", "tool")

    def __init__(self, rows: np.ndarray, points: np.ndarray, tool: np.ndarray,
                 index: np.ndarray, f: np.ndarray, extra: np.ndarray,
                 period: np.ndarray) -> None:
        self.rows, self.points = rows.reshape(-1, RECORD_SIZE), points.reshape(-1, 3)
        self.tool, self.index, self.f = tool, index, f.reshape(-1, 3)
        self.extra, self.period = extra, period
        self.periodic = ~np.isnan(period)

    @classmethod
    def of_tool(cls, row: np.ndarray, point: np.ndarray,
                projections: list[_Projection]) -> _Stack:
        """The stack of one tool's template row, point and projections."""
        return cls(row, point, np.zeros(len(projections), np.int64),
                   np.array([p[0] for p in projections], dtype=np.int64),
                   np.array([p[1] for p in projections], dtype=np.float64),
                   np.array([p[2] for p in projections], dtype=np.float64),
                   np.array([np.nan if p[3] is None else p[3] for p in projections],
                            dtype=np.float64))

    @classmethod
    def join(cls, stacks: Sequence[_Stack]) -> _Stack:
        """The stacks one after the other (a history of tools)."""
        if not stacks:
            return cls(np.zeros((0, RECORD_SIZE)), np.zeros((0, 3)), *(
                np.zeros(0, dtype) for dtype in (np.int64, np.int64, np.float64, np.float64,
                                                 np.float64)))
        count = np.array([len(t.tool) for t in stacks], dtype=np.int64)
        rows = np.array([len(t.rows) for t in stacks], dtype=np.int64)
        first = np.repeat(np.cumsum(rows) - rows, count)  # each projection's tool's row
        return cls(np.concatenate([t.rows for t in stacks]),
                   np.concatenate([t.points for t in stacks]),
                   np.concatenate([t.tool for t in stacks]) + first,
                   *(np.concatenate([getattr(t, k) for t in stacks])
                     for k in ("index", "f", "extra", "period")))

    def at(self, origin: np.ndarray, enabled: Sequence[bool]) -> np.ndarray:
        """The float64 records for points shifted by ``origin``."""
        rows = self.rows.copy()
        rows[:, FIELDS["ENABLED"]] = np.asarray(enabled, dtype=bool)
        a = self.points - origin
        rows[:, FIELDS["AX"]:FIELDS["AX"] + 3] = a
        ax = a[self.tool]
        offset = self.extra - (ax[:, 0] * self.f[:, 0] + ax[:, 1] * self.f[:, 1]
                               + ax[:, 2] * self.f[:, 2])
        offset[self.periodic] = _remainder(offset[self.periodic], self.period[self.periodic])
        rows[self.tool, self.index] = offset
        return rows


def _build_template(tool: Tool) -> _Stack:
    row = np.zeros(RECORD_SIZE, dtype=np.float64)
    projections: list[_Projection] = []
    code = TYPE_CODES.get(getattr(tool, "type", ""))
    if code is None or not isinstance(tool, Tool):
        raise TypeError(f"cannot pack {tool!r}: not a marbling tool")
    row[FIELDS["TYPE"]] = code
    if isinstance(tool, SphereInsertion):
        row[FIELDS["RADIUS"]] = tool.radius
        row[FIELDS["RADIUS3"]] = tool.radius**3
        return _Stack.of_tool(row, np.array(tool.center, dtype=np.float64), projections)
    located: Any = tool  # every tool but the insertion has a point and a direction
    m = np.asarray(located.direction, dtype=np.float64)
    if isinstance(tool, Line):  # Line and Comb
        k = 1.0
        u_period = None
        _, u, v = frame_from_normal(m)
        if isinstance(tool, Comb):
            k = float(tool.spacing)
            if tool.layout == "rake":
                row[FIELDS["VARIANT"]] = 1.0
                u, v = tool.rake_frame()
                u_period = 1.0  # the kernel's tri(s1) = s1 - rint(s1)
        _frame(row, projections, m, u, v, k, u_period)
        row[FIELDS["COEF"]] = _decay(row, tool, k)
    elif isinstance(tool, (Shell, Weld)):  # Shell, Vortex and Weld: rotations about (A, m)
        _, u, v = frame_from_normal(m)
        _frame(row, projections, m, u, v)
        _proj(row, projections, "FM", m)
        if isinstance(tool, Weld):
            row[FIELDS["COEF"]] = tool.twist / (2.0 * math.pi)
        else:
            if isinstance(tool, Vortex) and tool.decay != "exponential":  # pragma: no cover
                raise ValueError("vortex supports only exponential decay")
            row[FIELDS["RADIUS"]] = tool.radius
            row[FIELDS["VARIANT"]] = 1.0 if tool.shape == "cylindrical" else 0.0
            row[FIELDS["COEF"]] = _decay(row, tool, 1.0) / (2.0 * math.pi)
    elif isinstance(tool, Wave):
        n, u, v = tool.frame()
        _set(row, "MX", n)
        _set(row, "UX", u)
        _set(row, "VX", v)
        assert tool.phase is not None
        amp = list(tool.amplitude) + [0.0, 0.0]
        f = list(tool.frequency) + [0.0, 0.0]
        ph = list(tool.phase) + [0.0, 0.0]
        row[FIELDS["AMP0"]], row[FIELDS["AMP1"]] = amp[0], amp[1]
        # sinpi has period 2: phases and planar offsets are reduced modulo 2
        if tool.pattern == "rings":
            row[FIELDS["VARIANT"]] = 1.0
            _proj(row, projections, "FU", u * (f[0] / math.pi))
            _proj(row, projections, "FV", v * (f[0] / math.pi))
            row[FIELDS["PHI"]] = math.remainder(ph[0] / math.pi, 2.0)
        else:
            _proj(row, projections, "FU", u * (f[0] / math.pi), ph[0] / math.pi, period=2.0)
            _proj(row, projections, "FV", v * (f[1] / math.pi), ph[1] / math.pi, period=2.0)
    else:  # pragma: no cover - TYPE_CODES covers every tool class
        raise TypeError(f"cannot pack {tool!r}")
    return _Stack.of_tool(row, np.array(located.point, dtype=np.float64), projections)


#: The tool's own :class:`_Stack`, cached by value (tools are frozen dataclasses of tuples and
#: floats; a template is about 400 bytes).
_template = functools.lru_cache(maxsize=4096)(_build_template)


def pack_tool(
    tool: Tool, *, enabled: bool = True, origin: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0)
) -> np.ndarray:
    """Pack one tool into a float64 record row (cast to float32 by :func:`pack_tools`).

    Parameters
    ----------
    tool : Tool
        Any tool of :mod:`marble_core.tools`.
    enabled : bool
        Value of the ``ENABLED`` flag.
    origin : array_like of 3 floats
        Subtracted from the tool's point (the points are shifted by the same origin).

    Returns
    -------
    numpy.ndarray
        float64 ``(RECORD_SIZE,)``.

    Raises
    ------
    TypeError
        ``tool`` is not one of the seven tool types.
    """
    return _template(tool).at(np.asarray(origin, dtype=np.float64), (bool(enabled),))[0]


def pack_tools(
    tools: Sequence[Tool],
    enabled: Sequence[bool] | None = None,
    *,
    origin: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """Pack a tool history into a float32 ``(len(tools), RECORD_SIZE)`` record array.

    Parameters
    ----------
    tools : sequence of Tool
        The history, in order.
    enabled : sequence of bool, optional
        Per-step ``ENABLED`` flags (default all enabled).
    origin : array_like of 3 floats
        Origin the points are expressed relative to (see the module docstring).

    Returns
    -------
    numpy.ndarray
        float32 ``(K, RECORD_SIZE)``, C-contiguous.
    """
    if enabled is None:
        enabled = [True] * len(tools)
    if len(enabled) != len(tools):
        raise ValueError(f"enabled has {len(enabled)} entries for {len(tools)} tools")
    o = np.asarray(origin, dtype=np.float64)
    rows = _stack(tuple(tools)).at(o, enabled)
    # Session values are bounded so that this cannot happen (tools.py); a tool built past
    # the bounds must not become an inf in float32 ("overflow in cast") and a silent no-op.
    bad = ~np.all(np.abs(rows) <= _FLOAT32_MAX, axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"cannot pack tool {i} ({tools[i].type}): a parameter does not fit "
                         f"float32 (see the bounds in marble_core.tools)")
    return rows.astype(np.float32)


_FLOAT32_MAX = float(np.finfo(np.float32).max)


class _Ids:
    """A history as a cache key by its tools' identities (tools are frozen: the same objects
    are the same values; the key holds them, so no id is reused while it is cached). Hashing
    5,000 tools by value at every call cost more than the packing."""

    __slots__ = ("ids", "tools")

    def __init__(self, tools: tuple[Tool, ...]) -> None:
        self.tools, self.ids = tools, tuple(map(id, tools))

    def __hash__(self) -> int:
        return hash(self.ids)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Ids) and self.ids == other.ids


@functools.lru_cache(maxsize=8)
def _history(key: _Ids) -> _Stack:
    return _Stack.join([_template(t) for t in key.tools])


def _stack(tools: tuple[Tool, ...]) -> _Stack:
    """The :class:`_Stack` of a history: one tool's own (a drag's changed step: no history
    cache entry for it), else the history's, cached by identity (the remesher packs the same
    history once per batch of new points)."""
    return _template(tools[0]) if len(tools) == 1 else _history(_Ids(tools))


def _remainder(x: np.ndarray, period: np.ndarray) -> np.ndarray:
    """``math.remainder`` elementwise: ``x - n * period`` with ``n`` the integer nearest
    ``x / period``, ties to even; exact, as ``fmod`` is and the step by one period after it."""
    r = np.fmod(x, period)
    half = 0.5 * period
    r = np.where(r > half, r - period, np.where(r < -half, r + period, r))
    tie = np.abs(r) == half
    if tie.any():  # the rare exact half: ties go to an even quotient, as math.remainder's
        r[tie] = [math.remainder(float(v), float(p)) for v, p in zip(x[tie], period[tie],
                                                                       strict=True)]
    return r
