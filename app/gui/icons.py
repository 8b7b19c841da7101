"""Tool icons, painted with QPainter (crisp at every size, no image files needed).

:func:`export_icons` writes them as PNG files (``assets/icons/``) for the README.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from PySide6.QtCore import QPointF, QRectF, Qt
from PySide6.QtGui import QColor, QIcon, QPainter, QPainterPath, QPen, QPixmap

__all__ = ["tool_icon", "action_icon", "export_icons", "ICON_KINDS", "ACTION_ICON_KINDS"]

ICON_KINDS = ("navigate", "sphere", "line", "comb", "shell", "vortex", "wave", "weld", "object",
              "import")
#: Icons of the file/edit/view toolbar: icons with tooltips keep it from shifting when an
#: action's text changes (the undo text names the step), the words stay in the menus.
ACTION_ICON_KINDS = ("new", "open", "save", "undo", "redo", "frame", "reset_camera", "wireframe",
                     "gizmos", "screenshot", "export")
_INK = QColor("#2b2d42")
_ACCENT = {
    "navigate": "#6d597a", "sphere": "#d94f70", "line": "#2f6690", "comb": "#3a7d44",
    "shell": "#e07a5f", "vortex": "#c8324b", "wave": "#2f9e9e", "weld": "#8a6d3b",
    "object": "#f2a541", "import": "#5c677d",
}


def _pen(color: QColor, width: float) -> QPen:
    return QPen(color, width, Qt.PenStyle.SolidLine, Qt.PenCapStyle.RoundCap,
                Qt.PenJoinStyle.RoundJoin)


def _paint(kind: str, size: int, draw: Any = None) -> QPixmap:
    pm = QPixmap(size, size)
    pm.fill(Qt.GlobalColor.transparent)
    p = QPainter(pm)
    try:
        (draw or _draw)(p, kind, size)
    finally:
        p.end()
    return pm


def _draw(p: QPainter, kind: str, size: int) -> None:
    p.setRenderHint(QPainter.RenderHint.Antialiasing)
    s = size / 32.0
    p.scale(s, s)
    accent = QColor(_ACCENT.get(kind, "#888888"))
    pen = QPen(_INK, 2.2, Qt.PenStyle.SolidLine, Qt.PenCapStyle.RoundCap,
               Qt.PenJoinStyle.RoundJoin)
    p.setPen(pen)
    if kind == "navigate":
        p.setBrush(Qt.BrushStyle.NoBrush)
        p.drawEllipse(QRectF(7, 7, 18, 18))
        path = QPainterPath(QPointF(4, 16))
        path.cubicTo(QPointF(4, 4), QPointF(28, 4), QPointF(28, 16))
        p.setPen(QPen(accent, 2.4))
        p.drawPath(path)
        p.drawLine(QPointF(28, 16), QPointF(24.5, 12.5))
    elif kind == "sphere":
        for i, c in enumerate(("#2f6690", "#f2c14e", "#d94f70")):
            r = 13 - 4 * i
            p.setBrush(QColor(c))
            p.drawEllipse(QPointF(16, 16), r, r)
    elif kind == "line":
        path = QPainterPath(QPointF(3, 24))
        path.cubicTo(QPointF(12, 24), QPointF(14, 8), QPointF(29, 8))
        p.setPen(_pen(accent, 3.0))
        p.drawPath(path)
        p.setPen(pen)
        p.drawLine(QPointF(29, 8), QPointF(24, 5))
        p.drawLine(QPointF(29, 8), QPointF(25, 12))
    elif kind == "comb":
        p.setPen(_pen(accent, 2.4))
        for y in (7, 13, 19, 25):
            path = QPainterPath(QPointF(4, y))
            path.cubicTo(QPointF(12, y), QPointF(14, y - 4), QPointF(28, y - 4))
            p.drawPath(path)
        p.setPen(pen)
        p.drawLine(QPointF(6, 4), QPointF(6, 28))
    elif kind in ("shell", "vortex"):
        p.setBrush(Qt.BrushStyle.NoBrush)
        p.setPen(_pen(accent, 2.4))
        path = QPainterPath(QPointF(16, 16))
        turns = 2.6 if kind == "vortex" else 1.0
        for i in range(1, 80):
            t = i / 79
            a = t * turns * 2 * math.pi
            r = (2 + 11 * t) if kind == "vortex" else 11
            path.lineTo(QPointF(16 + r * math.cos(a), 16 + r * math.sin(a)))
        p.drawPath(path)
        p.setPen(pen)
        p.drawEllipse(QPointF(16, 16), 1.5, 1.5)
    elif kind == "wave":
        p.setPen(_pen(accent, 2.4))
        for y0 in (11, 21):
            path = QPainterPath(QPointF(3, y0))
            for i in range(1, 60):
                x = 3 + 26 * i / 59
                path.lineTo(QPointF(x, y0 + 4 * math.sin((x - 3) / 26 * 4 * math.pi)))
            p.drawPath(path)
    elif kind == "weld":
        p.setPen(QPen(accent, 2.4))
        for k in range(2):
            path = QPainterPath()
            for i in range(60):
                y = 3 + 26 * i / 59
                x = 16 + 8 * math.sin(y / 26 * 3 * math.pi + k * math.pi)
                path.moveTo(x, y) if i == 0 else path.lineTo(QPointF(x, y))
            p.drawPath(path)
        p.setPen(QPen(_INK, 1.6, Qt.PenStyle.DashLine))
        p.drawLine(QPointF(16, 2), QPointF(16, 30))
    elif kind == "object":
        p.setBrush(accent)
        p.drawRoundedRect(QRectF(5, 12, 14, 14), 2, 2)
        p.setBrush(QColor("#81b29a"))
        p.drawEllipse(QPointF(21, 11), 7, 7)
        p.setPen(QPen(_INK, 2.6))
        p.drawLine(QPointF(25, 22), QPointF(25, 30))
        p.drawLine(QPointF(21, 26), QPointF(29, 26))
    elif kind == "import":
        p.setBrush(QColor("#e9ecef"))
        p.drawRoundedRect(QRectF(6, 4, 20, 24), 2, 2)
        p.setPen(_pen(accent, 2.6))
        p.drawLine(QPointF(16, 9), QPointF(16, 22))
        p.drawLine(QPointF(16, 22), QPointF(11, 17))
        p.drawLine(QPointF(16, 22), QPointF(21, 17))


def _arrow_head(p: QPainter, tip: QPointF, dx: float, dy: float) -> None:
    """Two strokes back from ``tip`` along (dx, dy), 45 degrees either side."""
    for sx, sy in ((dx - dy, dy + dx), (dx + dy, dy - dx)):
        p.drawLine(tip, QPointF(tip.x() - 4 * sx, tip.y() - 4 * sy))


def _draw_action(p: QPainter, kind: str, size: int) -> None:
    p.setRenderHint(QPainter.RenderHint.Antialiasing)
    p.scale(size / 32.0, size / 32.0)
    pen = _pen(_INK, 2.2)
    p.setPen(pen)
    p.setBrush(Qt.BrushStyle.NoBrush)
    paper = QColor("#f8f9fa")
    if kind in ("new", "open", "save", "export"):
        if kind == "open":
            p.setBrush(QColor("#f2c14e"))
            p.drawPolygon([QPointF(4, 9), QPointF(12, 9), QPointF(15, 12), QPointF(28, 12),
                           QPointF(28, 26), QPointF(4, 26)])
        elif kind == "save":
            p.setBrush(QColor("#5c677d"))
            p.drawRoundedRect(QRectF(5, 5, 22, 22), 2, 2)
            p.setBrush(paper)
            p.drawRect(QRectF(10, 5, 12, 8))
            p.drawRect(QRectF(9, 18, 14, 9))
        else:
            p.setBrush(paper)
            p.drawPolygon([QPointF(8, 4), QPointF(19, 4), QPointF(25, 10), QPointF(25, 28),
                           QPointF(8, 28)])
            p.drawPolyline([QPointF(19, 4), QPointF(19, 10), QPointF(25, 10)])
            p.setPen(_pen(QColor("#3a7d44"), 2.6))
            if kind == "new":
                p.drawLine(QPointF(16.5, 14), QPointF(16.5, 23))
                p.drawLine(QPointF(12, 18.5), QPointF(21, 18.5))
            else:  # export: an arrow out of the page
                p.drawLine(QPointF(13, 19), QPointF(29, 19))
                _arrow_head(p, QPointF(29, 19), 1, 0)
    elif kind in ("undo", "redo"):
        # Undo: an arrow pointing left that comes round from below on the right; redo mirrors.
        sign = -1 if kind == "undo" else 1
        tip = QPointF(16 + 9 * sign, 12)
        path = QPainterPath(tip)
        path.lineTo(QPointF(16 - 3 * sign, 12))
        path.cubicTo(QPointF(16 - 13 * sign, 12), QPointF(16 - 13 * sign, 26),
                     QPointF(16 - 2 * sign, 26))
        p.setPen(_pen(QColor("#2f6690"), 2.6))
        p.drawPath(path)
        _arrow_head(p, tip, sign, 0)
    elif kind == "frame":
        for cx, cy in ((5, 5), (27, 5), (5, 27), (27, 27)):
            dx, dy = (1 if cx < 16 else -1), (1 if cy < 16 else -1)
            p.drawLine(QPointF(cx, cy), QPointF(cx + 6 * dx, cy))
            p.drawLine(QPointF(cx, cy), QPointF(cx, cy + 6 * dy))
        p.setBrush(QColor("#d94f70"))
        p.drawEllipse(QPointF(16, 16), 6, 6)
    elif kind == "reset_camera":
        p.setBrush(QColor("#6d597a"))
        p.drawRoundedRect(QRectF(4, 11, 17, 13), 2, 2)
        p.drawPolygon([QPointF(21, 15), QPointF(28, 11), QPointF(28, 24), QPointF(21, 20)])
        p.setBrush(paper)
        p.drawEllipse(QPointF(12.5, 17.5), 3, 3)
    elif kind == "wireframe":
        a, b, c, d = QPointF(5, 26), QPointF(27, 26), QPointF(16, 6), QPointF(16, 19)
        for u, v in ((a, b), (b, c), (c, a), (a, d), (b, d), (c, d)):
            p.drawLine(u, v)
    elif kind == "gizmos":
        p.setPen(_pen(QColor("#1a8cf2"), 2.4))
        p.drawEllipse(QPointF(16, 16), 11, 11)
        p.drawLine(QPointF(16, 16), QPointF(25, 9))
        p.setBrush(QColor("#1a8cf2"))
        p.drawEllipse(QPointF(16, 16), 2.5, 2.5)
    elif kind == "screenshot":
        p.setBrush(QColor("#5c677d"))
        p.drawRoundedRect(QRectF(4, 10, 24, 17), 3, 3)
        p.drawRect(QRectF(11, 6, 9, 4))
        p.setBrush(paper)
        p.drawEllipse(QPointF(16, 18.5), 5, 5)


def action_icon(kind: str) -> QIcon:
    """The toolbar icon of a window action (one of :data:`ACTION_ICON_KINDS`)."""
    icon = QIcon()
    for size in (16, 24, 32, 48):
        icon.addPixmap(_paint(kind, size, _draw_action))
    return icon


def tool_icon(kind: str) -> QIcon:
    """The icon of a palette tool or step type (``"sphere"``: the drop)."""
    icon = QIcon()
    for size in (16, 24, 32, 48, 64):
        icon.addPixmap(_paint(kind if kind in ICON_KINDS else "object", size))
    return icon


def export_icons(folder: str | Path, size: int = 64) -> list[Path]:
    """Write every icon as ``<kind>.png`` into ``folder``; returns the paths."""
    out = []
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for kind in ICON_KINDS:
        path = folder / f"{kind}.png"
        _paint(kind, size).save(str(path))
        out.append(path)
    return out
