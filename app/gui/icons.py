"""Tool icons, painted with QPainter (crisp at every size, no image files needed).

:func:`export_icons` writes them as PNG files (``assets/icons/``) for the README.
"""

from __future__ import annotations

import math
from pathlib import Path

from PySide6.QtCore import QPointF, QRectF, Qt
from PySide6.QtGui import QColor, QIcon, QPainter, QPainterPath, QPen, QPixmap

__all__ = ["tool_icon", "export_icons", "ICON_KINDS"]

ICON_KINDS = ("navigate", "sphere", "line", "comb", "shell", "vortex", "wave", "weld", "object",
              "import")
_INK = QColor("#2b2d42")
_ACCENT = {
    "navigate": "#6d597a", "sphere": "#d94f70", "line": "#2f6690", "comb": "#3a7d44",
    "shell": "#e07a5f", "vortex": "#c8324b", "wave": "#2f9e9e", "weld": "#8a6d3b",
    "object": "#f2a541", "import": "#5c677d",
}


def _pen(color: QColor, width: float) -> QPen:
    return QPen(color, width, Qt.PenStyle.SolidLine, Qt.PenCapStyle.RoundCap,
                Qt.PenJoinStyle.RoundJoin)


def _paint(kind: str, size: int) -> QPixmap:
    pm = QPixmap(size, size)
    pm.fill(Qt.GlobalColor.transparent)
    p = QPainter(pm)
    try:
        _draw(p, kind, size)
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
