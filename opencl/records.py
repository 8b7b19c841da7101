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
====================  =====  ==================================================================
name                  index  meaning
====================  =====  ==================================================================
``TYPE``              0      type code, see :data:`TYPE_CODES` (0 = no-op)
``VARIANT``           1      1 for comb ``rake``, shell/vortex ``cylindrical``, wave ``rings``
``DECAY``             2      0 exponential, 1 hyperbolic
``ENABLED``           3      1 enabled, 0 disabled (the kernel skips the record)
``AX, AY, AZ``        4-6    tool point A (sphere centre C, wave origin O) minus ``origin``
``ALPHA``             7      strength alpha
``MX, MY, MZ``        8-10   unit direction m (wave normal n)
``LAM``               11     log(lambda) (exponential) or lambda (hyperbolic)
``UX, UY, UZ``        12-14  rake n' / wave u
``RADIUS``            15     sphere/shell/vortex radius
``VX, VY, VZ``        16-18  rake b = m x n' / wave v = n x u
``TWIST``             19     weld twist (radians per world unit)
``AMP0, AMP1``        20-21  wave amplitudes a, b
``FREQ0, FREQ1``      22-23  wave frequencies
``PHASE0, PHASE1``    24-25  wave phases
``SPACING``           26     comb spacing k
``INV_SPACING``       27     1 / k
``RADIUS3``           28     sphere radius**3
``ALPHA_LAM``         29     alpha * lambda (hyperbolic decay numerator)
(reserved)            30-31  zero
====================  =====  ==================================================================
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from marble_core.tools import Comb, Line, Shell, SphereInsertion, Tool, Vortex, Wave, Weld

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
    "AX": 4, "AY": 5, "AZ": 6, "ALPHA": 7,
    "MX": 8, "MY": 9, "MZ": 10, "LAM": 11,
    "UX": 12, "UY": 13, "UZ": 14, "RADIUS": 15,
    "VX": 16, "VY": 17, "VZ": 18, "TWIST": 19,
    "AMP0": 20, "AMP1": 21, "FREQ0": 22, "FREQ1": 23,
    "PHASE0": 24, "PHASE1": 25, "SPACING": 26, "INV_SPACING": 27,
    "RADIUS3": 28, "ALPHA_LAM": 29,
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


def _decay(row: np.ndarray, tool: Line | Shell) -> None:
    row[FIELDS["ALPHA"]] = tool.alpha
    if tool.decay == "exponential":
        row[FIELDS["DECAY"]] = 0.0
        row[FIELDS["LAM"]] = math.log(tool.lam)
    else:
        row[FIELDS["DECAY"]] = 1.0
        row[FIELDS["LAM"]] = tool.lam
        row[FIELDS["ALPHA_LAM"]] = tool.alpha * tool.lam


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
    row = np.zeros(RECORD_SIZE, dtype=np.float64)
    o = np.asarray(origin, dtype=np.float64)
    code = TYPE_CODES.get(getattr(tool, "type", ""))
    if code is None or not isinstance(tool, Tool):
        raise TypeError(f"cannot pack {tool!r}: not a marbling tool")
    row[FIELDS["TYPE"]] = code
    row[FIELDS["ENABLED"]] = 1.0 if enabled else 0.0
    if isinstance(tool, SphereInsertion):
        _set(row, "AX", np.asarray(tool.center) - o)
        row[FIELDS["RADIUS"]] = tool.radius
        row[FIELDS["RADIUS3"]] = tool.radius**3
        return row
    _set(row, "AX", np.asarray(tool.point) - o)
    _set(row, "MX", tool.direction)
    if isinstance(tool, Line):  # Line and Comb
        _decay(row, tool)
        if isinstance(tool, Comb):
            row[FIELDS["SPACING"]] = tool.spacing
            row[FIELDS["INV_SPACING"]] = 1.0 / tool.spacing
            if tool.layout == "rake":
                row[FIELDS["VARIANT"]] = 1.0
                n_prime, b = tool.rake_frame()
                _set(row, "UX", n_prime)
                _set(row, "VX", b)
    elif isinstance(tool, Shell):  # Shell and Vortex
        _decay(row, tool)
        row[FIELDS["RADIUS"]] = tool.radius
        row[FIELDS["VARIANT"]] = 1.0 if tool.shape == "cylindrical" else 0.0
        if isinstance(tool, Vortex) and tool.decay != "exponential":  # pragma: no cover
            raise ValueError("vortex supports only exponential decay")
    elif isinstance(tool, Wave):
        n, u, v = tool.frame()
        _set(row, "MX", n)
        _set(row, "UX", u)
        _set(row, "VX", v)
        assert tool.phase is not None
        _set(row, "AMP0", tool.amplitude)
        _set(row, "FREQ0", tool.frequency)
        _set(row, "PHASE0", tool.phase)
        row[FIELDS["VARIANT"]] = 1.0 if tool.pattern == "rings" else 0.0
    elif isinstance(tool, Weld):
        row[FIELDS["TWIST"]] = tool.twist
    else:  # pragma: no cover - TYPE_CODES covers every tool class
        raise TypeError(f"cannot pack {tool!r}")
    return row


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
    out = np.zeros((len(tools), RECORD_SIZE), dtype=np.float32)
    for i, (tool, on) in enumerate(zip(tools, enabled, strict=True)):
        out[i] = pack_tool(tool, enabled=bool(on), origin=origin)
    return out
