"""Solid colour patterns defined on rest coordinates (session-v1.md, ``pattern``).

Colours are evaluated at rest positions, so the tools carry a pattern as marbling carries paint.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .tools import frame_from_normal

__all__ = ["MARBLING_PALETTE", "hex_to_rgb", "pattern_index", "pattern_colors"]

#: Default colours of objects without one: a marbler's palette (Turkish ebru inks).
MARBLING_PALETTE: tuple[str, ...] = (
    "#d94f70", "#2f6690", "#f2c14e", "#3a7d44", "#e07a5f", "#6d597a", "#81b29a", "#f4f1de",
)


def hex_to_rgb(color: str) -> tuple[int, int, int]:
    """Convert ``"#rrggbb"`` to an ``(r, g, b)`` tuple of ints in [0, 255]."""
    if not (isinstance(color, str) and len(color) == 7 and color[0] == "#"):
        raise ValueError(f"colour must look like '#rrggbb', got {color!r}")
    return (int(color[1:3], 16), int(color[3:5], 16), int(color[5:7], 16))


def pattern_index(pattern: Any, rest: np.ndarray) -> np.ndarray:
    """Colour index ``k mod n`` of each rest point for a pattern (session-v1.md formulas).

    Parameters
    ----------
    pattern
        An object with ``kind``, ``axis``, ``center``, ``period`` and ``colors``.
    rest
        Rest positions, float (N, 3).
    """
    a = np.asarray(pattern.axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    q = np.asarray(rest, dtype=np.float64) - np.asarray(pattern.center, dtype=np.float64)
    p = float(pattern.period)
    along = q @ a
    if pattern.kind == "stripes":
        k = np.floor(along / p)
    elif pattern.kind == "rings":
        k = np.floor(np.linalg.norm(q - np.outer(along, a), axis=1) / p)
    elif pattern.kind == "shells":
        k = np.floor(np.linalg.norm(q, axis=1) / p)
    elif pattern.kind == "checker":
        _, u, v = frame_from_normal(a)
        k = np.floor(q @ u / p) + np.floor(q @ v / p) + np.floor(along / p)
    else:
        raise ValueError(f"unknown pattern kind {pattern.kind!r}")
    return np.mod(k, len(pattern.colors)).astype(np.int64)


def pattern_colors(pattern: Any | None, color: str, rest: np.ndarray) -> np.ndarray:
    """Per-point uint8 RGB colours: the pattern's colours, or ``color`` everywhere."""
    if pattern is None:
        return np.tile(np.array(hex_to_rgb(color), dtype=np.uint8), (len(rest), 1))
    table = np.array([hex_to_rgb(c) for c in pattern.colors], dtype=np.uint8)
    return table[pattern_index(pattern, rest)]

