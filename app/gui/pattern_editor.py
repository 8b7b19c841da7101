"""The pattern editor of ``object`` and ``sphere`` steps (session-v1.md, ``pattern``).

A pattern colours an object by its *rest* coordinates: ``stripes`` along an axis, ``rings``
around it, ``shells`` around a centre or a 3D ``checker``, with a period and a list of colours.
The editor shows an on/off box, the kind, axis, centre, period and a row of colour swatches
(click one to pick its colour, ``+`` adds one, ``−`` removes the last). Its value is the
pattern as a JSON dict (``None`` when off); the properties panel validates it and turns every
change into an undoable edit.
"""

from __future__ import annotations

from typing import Any

from PySide6.QtCore import Signal
from PySide6.QtGui import QColor
from PySide6.QtWidgets import (
    QCheckBox,
    QColorDialog,
    QComboBox,
    QDoubleSpinBox,
    QFormLayout,
    QHBoxLayout,
    QPushButton,
    QToolButton,
    QVBoxLayout,
    QWidget,
)

from marble_core.pattern import MARBLING_PALETTE

__all__ = ["PATTERN_KINDS", "PatternEditor", "default_pattern"]

PATTERN_KINDS: tuple[str, ...] = ("stripes", "rings", "shells", "checker")
MAX_COLORS = 16


def default_pattern(color: str | None = None, center: Any = None) -> dict[str, Any]:
    """The pattern a step gets when its pattern is switched on: stripes in two colours."""
    first = color or MARBLING_PALETTE[0]
    second = MARBLING_PALETTE[7] if first.lower() != MARBLING_PALETTE[7] else MARBLING_PALETTE[1]
    return {"kind": "stripes", "axis": [0.0, 0.0, 1.0],
            "center": [float(x) for x in (center if center is not None else (0, 0, 0))],
            "period": 0.25, "colors": [first, second]}


def _spin(lo: float, hi: float, step: float) -> QDoubleSpinBox:
    box = QDoubleSpinBox()
    box.setRange(lo, hi)
    box.setSingleStep(step)
    box.setDecimals(3)
    box.setKeyboardTracking(False)
    box.setAccelerated(True)
    return box


class PatternEditor(QWidget):
    """Edits a pattern dict (or ``None``); see the module docstring.

    Signals
    -------
    changed()
        The value changed (by the user or by the programmatic setters below).
    started()
        A new edit begins (a discrete change, or a spin box finished): a new undo step.
    """

    changed = Signal()
    started = Signal()

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self._sync = False
        self._colors: list[str] = []
        self._fallback = default_pattern()
        outer = QVBoxLayout(self)
        outer.setContentsMargins(0, 0, 0, 0)
        self.enabled = QCheckBox("colour pattern")
        self.enabled.setObjectName("pattern_enabled")
        self.enabled.setToolTip("Colour the object by its rest coordinates (the tools carry "
                                "the pattern as marbling carries paint)")
        self.enabled.toggled.connect(self._toggled)
        outer.addWidget(self.enabled)
        self.body = QWidget()
        form = QFormLayout(self.body)
        form.setContentsMargins(12, 0, 0, 0)
        self.kind = QComboBox()
        self.kind.setObjectName("pattern_kind")
        self.kind.addItems(list(PATTERN_KINDS))
        self.kind.currentTextChanged.connect(lambda _=None: self._discrete())
        form.addRow("kind", self.kind)
        self.axis = [_spin(-1000.0, 1000.0, 0.1) for _ in range(3)]
        self.center = [_spin(-1000.0, 1000.0, 0.05) for _ in range(3)]
        for name, boxes in (("axis", self.axis), ("center", self.center)):
            row = QWidget()
            lay = QHBoxLayout(row)
            lay.setContentsMargins(0, 0, 0, 0)
            for box in boxes:
                box.valueChanged.connect(lambda _=None: self._emit())
                box.editingFinished.connect(self.started.emit)
                lay.addWidget(box)
            row.setObjectName(f"pattern_{name}")
            form.addRow(name, row)
        self.period = _spin(0.001, 1000.0, 0.01)
        self.period.setObjectName("pattern_period")
        self.period.valueChanged.connect(lambda _=None: self._emit())
        self.period.editingFinished.connect(self.started.emit)
        form.addRow("period", self.period)
        swatches = QWidget()
        self.swatch_row = QHBoxLayout(swatches)
        self.swatch_row.setContentsMargins(0, 0, 0, 0)
        self.swatch_row.setSpacing(3)
        self.swatches: list[QPushButton] = []
        self.add_button = QToolButton()
        self.add_button.setText("+")
        self.add_button.setToolTip("Add a colour")
        self.add_button.clicked.connect(lambda: self.add_color())
        self.remove_button = QToolButton()
        self.remove_button.setText("−")
        self.remove_button.setToolTip("Remove the last colour")
        self.remove_button.clicked.connect(lambda: self.remove_color())
        self.swatch_row.addStretch(1)
        self.swatch_row.addWidget(self.add_button)
        self.swatch_row.addWidget(self.remove_button)
        form.addRow("colours", swatches)
        outer.addWidget(self.body)
        self.body.setVisible(False)

    # -- value ----------------------------------------------------------------------------

    def set_fallback(self, pattern: dict[str, Any]) -> None:
        """The pattern shown when the box is switched on (the step's colour and centre)."""
        self._fallback = dict(pattern)

    def set_value(self, value: dict[str, Any] | None) -> None:
        """Show ``value`` (a pattern dict or ``None``) without emitting ``changed``."""
        self._sync = True
        try:
            self.enabled.setChecked(value is not None)
            self.body.setVisible(value is not None)
            if value is not None:
                self._show(value)
        finally:
            self._sync = False

    def value(self) -> dict[str, Any] | None:
        """The pattern as a JSON dict, ``None`` when off."""
        if not self.enabled.isChecked():
            return None
        return {
            "kind": self.kind.currentText(),
            "axis": [float(b.value()) for b in self.axis],
            "center": [float(b.value()) for b in self.center],
            "period": float(self.period.value()),
            "colors": list(self._colors),
        }

    def _show(self, value: dict[str, Any]) -> None:
        self.kind.setCurrentText(str(value.get("kind", "stripes")))
        for boxes, key in ((self.axis, "axis"), (self.center, "center")):
            for box, x in zip(boxes, value.get(key) or (0.0, 0.0, 0.0), strict=False):
                if abs(box.value() - float(x)) > 1e-12:
                    box.setValue(float(x))
        period = float(value.get("period", 0.25))
        if abs(self.period.value() - period) > 1e-12:
            self.period.setValue(period)
        self._set_swatches([str(c) for c in value.get("colors", [])])

    def _set_swatches(self, colors: list[str]) -> None:
        self._colors = list(colors)
        while len(self.swatches) > len(colors):
            button = self.swatches.pop()
            self.swatch_row.removeWidget(button)
            button.deleteLater()
        while len(self.swatches) < len(colors):
            i = len(self.swatches)
            button = QPushButton()
            button.setFixedSize(26, 22)
            button.setObjectName(f"pattern_color_{i}")
            button.clicked.connect(lambda _=False, i=i: self._pick(i))
            self.swatch_row.insertWidget(i, button)
            self.swatches.append(button)
        for button, color in zip(self.swatches, colors, strict=True):
            button.setToolTip(f"{color}: click to change")
            border = "#555" if QColor(color).lightness() > 200 else "#00000000"
            button.setStyleSheet(f"background: {color}; border: 1px solid {border}; "
                                 "border-radius: 4px;")
        self.remove_button.setEnabled(len(colors) > 1)
        self.add_button.setEnabled(len(colors) < MAX_COLORS)

    # -- edits ----------------------------------------------------------------------------

    def set_color(self, index: int, color: str) -> None:
        """Set colour ``index`` (as if picked in the colour dialog)."""
        colors = list(self._colors)
        colors[index] = QColor(color).name()
        self._set_swatches(colors)
        self._discrete()

    def add_color(self, color: str | None = None) -> None:
        """Append a colour (default: the next palette colour not in the list)."""
        if len(self._colors) >= MAX_COLORS:
            return
        if color is None:
            used = {c.lower() for c in self._colors}
            color = next((c for c in MARBLING_PALETTE if c not in used), "#808080")
        self._set_swatches([*self._colors, QColor(color).name()])
        self._discrete()

    def remove_color(self, index: int = -1) -> None:
        """Remove colour ``index`` (default the last); one colour always stays."""
        if len(self._colors) <= 1:
            return
        colors = list(self._colors)
        colors.pop(index)
        self._set_swatches(colors)
        self._discrete()

    def _pick(self, index: int) -> None:
        color = QColorDialog.getColor(QColor(self._colors[index]), self, "Pattern colour")
        if color.isValid():
            self.set_color(index, color.name())

    def _toggled(self, on: bool) -> None:
        if self._sync:
            return
        if on:
            self._sync = True
            try:
                self._show(self._fallback)
            finally:
                self._sync = False
        self.body.setVisible(on)
        self._discrete()

    def _discrete(self) -> None:
        if self._sync:
            return
        self.started.emit()
        self.changed.emit()
        self.started.emit()

    def _emit(self) -> None:
        if not self._sync:
            self.changed.emit()
