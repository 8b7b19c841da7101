"""The properties panel: typed editors for the selected step, or for the chosen tool's defaults.

Numbers get spin boxes with sensible ranges and steps (main amounts also a slider), vectors
three spin boxes, colours a swatch button, enums a combo box. Every edit builds a new validated
step and is reported with a *merge token*: edits sharing a token (one slider drag, one run of
spin-box changes) become one undo step. Invalid values (e.g. ``lambda`` >= 1 with exponential
decay) are shown in the panel's message line and not applied.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QColor
from PySide6.QtWidgets import (
    QCheckBox,
    QColorDialog,
    QComboBox,
    QDoubleSpinBox,
    QFormLayout,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QSlider,
    QVBoxLayout,
    QWidget,
)

from marble_core.session import ObjectStep, Pattern, SphereStep, Step, WaveStep

from .gestures import TOOL_BY_KIND, step_dict
from .pattern_editor import PatternEditor, default_pattern

__all__ = ["PropertiesPanel", "FLOAT_SPECS"]

#: name -> (minimum, maximum, single step, decimals, slider range or None)
FLOAT_SPECS: dict[str, tuple[float, float, float, int, tuple[float, float] | None]] = {
    "alpha": (-20.0, 20.0, 0.05, 3, (-3.0, 3.0)),
    "lambda": (0.001, 10.0, 0.01, 3, (0.01, 0.99)),
    "radius": (0.0, 100.0, 0.02, 3, (0.0, 3.0)),
    "spacing": (0.005, 100.0, 0.02, 3, (0.05, 2.0)),
    "twist": (-100.0, 100.0, 0.1, 3, (-12.0, 12.0)),
    "major_radius": (0.001, 100.0, 0.05, 3, None),
    "minor_radius": (0.001, 100.0, 0.02, 3, None),
    "height": (0.001, 100.0, 0.05, 3, None),
    "amplitude": (-10.0, 10.0, 0.01, 3, None),
    "frequency": (0.0, 200.0, 0.5, 2, None),
    "phase": (-50.0, 50.0, 0.1, 3, None),
}
VECTOR_FIELDS = ("point", "direction", "center", "spine", "axis", "size")
ENUMS: dict[str, tuple[str, ...]] = {
    "decay": ("exponential", "hyperbolic"),
    "layout": ("concentric", "rake"),
    "shape": ("spherical", "cylindrical"),
    "pattern": ("eggcrate", "rings"),
    "kind": ("sphere", "torus", "box", "cylinder"),
}
_ORDER = ("label", "enabled", "kind", "shape", "pattern", "layout", "decay", "color", "name",
          "center", "point", "direction", "axis", "spine", "size", "radius", "major_radius",
          "minor_radius", "height", "alpha", "lambda", "spacing", "twist", "amplitude",
          "frequency", "phase")


def _spin(name: str) -> QDoubleSpinBox:
    lo, hi, step, dec, _ = FLOAT_SPECS.get(name, (-1000.0, 1000.0, 0.05, 3, None))
    box = QDoubleSpinBox()
    box.setRange(lo, hi)
    box.setSingleStep(step)
    box.setDecimals(dec)
    box.setKeyboardTracking(False)
    box.setAccelerated(True)
    # The range's widest text ("-1000.000") would set the panel's minimum width: three to a
    # vector field, that widened the dock; the values shown are short.
    box.setMinimumWidth(64)
    return box


class PropertiesPanel(QWidget):
    """Editors for one step (``show_step``) or one tool's defaults (``show_defaults``).

    Signals
    -------
    step_edited(int, object, object)
        Step index, the new step, and the merge token of the edit.
    defaults_edited(str)
        A tool's defaults changed (the dict was edited in place).
    """

    step_edited = Signal(int, object, object)
    defaults_edited = Signal(str)

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setObjectName("properties")
        self.index = -1
        self.step: Step | None = None
        self.defaults: dict[str, Any] | None = None
        self.defaults_kind = ""
        self.editors: dict[str, Any] = {}
        self._token = 0
        self._updating = False
        layout = QVBoxLayout(self)
        layout.setContentsMargins(8, 8, 8, 8)
        self.title = QLabel("No step selected")
        self.title.setObjectName("propertiesTitle")
        self.title.setStyleSheet("font-weight: 600; font-size: 13px;")
        layout.addWidget(self.title)
        self.form_host = QWidget()
        self.form = QFormLayout(self.form_host)
        self.form.setFieldGrowthPolicy(QFormLayout.FieldGrowthPolicy.AllNonFixedFieldsGrow)
        # In a narrow dock a label goes above its field rather than pushing the dock wider.
        self.form.setRowWrapPolicy(QFormLayout.RowWrapPolicy.WrapLongRows)
        layout.addWidget(self.form_host)
        self.message = QLabel("")
        self.message.setTextFormat(Qt.TextFormat.PlainText)  # messages quote the file's text
        self.message.setWordWrap(True)
        self.message.setStyleSheet("color: #b00020;")
        layout.addWidget(self.message)
        layout.addStretch(1)

    # -- building -------------------------------------------------------------------------

    def _clear(self) -> None:
        while self.form.rowCount():
            self.form.removeRow(0)
        self.editors = {}
        self.message.setText("")

    def clear_selection(self) -> None:
        """Show nothing."""
        self._clear()
        self.index, self.step, self.defaults = -1, None, None
        self.title.setText("No step selected")
        self.title.setToolTip("")

    def show_step(self, index: int, step: Step) -> None:
        """Edit ``step`` (``session.steps[index]``); keeps the editors when the type matches."""
        if self.step is not None and self.index == index and type(step) is type(self.step) \
                and self.defaults is None and _shape_kind(step) == _shape_kind(self.step) \
                and _list_len(step) == _list_len(self.step):
            self.step = step
            self._set_values(self._values_of(step))
            return
        self._clear()
        self.index, self.step, self.defaults = index, step, None
        self.title.setText(f"Step {index + 1}: {step.type}")
        self.title.setToolTip("")
        values = self._values_of(step)
        patterned = _has_pattern_editor(step)
        for name in _ORDER:
            if name in values and not (patterned and name == "pattern"):
                self._add_editor(name, values[name], self._step_field_changed)
        if patterned:  # last: it is the largest editor
            self._add_editor("pattern", values.get("pattern"), self._step_field_changed)
        self._set_values(values)

    def show_defaults(self, kind: str, defaults: dict[str, Any]) -> None:
        """Edit the defaults of tool ``kind`` (used by the next drag)."""
        self._clear()
        self.index, self.step, self.defaults, self.defaults_kind = -1, None, defaults, kind
        info = TOOL_BY_KIND.get(kind)
        self.title.setText(f"{info.label if info else kind}: defaults for the next drag")
        self.title.setToolTip("Given for a model of the unit sphere's size: the drag scales "
                              "lengths (decay, spacing, wave period) to the scene's size")
        for name in _ORDER:
            if name in defaults and (name != "pattern" or kind == "wave"):
                self._add_editor(name, defaults[name], self._default_changed)
        self._set_values(defaults)

    @staticmethod
    def _values_of(step: Step) -> dict[str, Any]:
        data = step_dict(step)
        data.pop("type", None)
        if "shape" in data and isinstance(data["shape"], dict):
            shape = data.pop("shape")
            data.update({k: v for k, v in shape.items() if k not in ("path", "kind")})
        if not isinstance(step, WaveStep) and not _has_pattern_editor(step):
            data.pop("pattern", None)
        if data.get("label") is None:
            data["label"] = ""
        return {k: v for k, v in data.items()
                if v is not None or k in ("spine", "axis", "pattern")}

    def _add_editor(self, name: str, value: Any, changed: Callable[[str], None]) -> None:
        if name == "pattern" and self.step is not None and _has_pattern_editor(self.step):
            editor: Any = PatternEditor()
            editor.changed.connect(lambda: changed(name))
            editor.started.connect(self.new_token)
            editor.setObjectName("edit_pattern")
            self.editors[name] = editor
            self.form.addRow(editor)
            return
        if name == "enabled":
            editor = QCheckBox("applied")
            editor.toggled.connect(lambda _=None: changed(name))
        elif name in ("label", "name"):
            editor = QLineEdit()
            editor.setPlaceholderText("(none)")
            editor.editingFinished.connect(lambda: changed(name))
        elif name == "color":
            editor = QPushButton()
            editor.setObjectName("colorButton")
            editor.clicked.connect(lambda: self._pick_color(changed))
        elif name in ENUMS or (name == "kind" and self.defaults is not None):
            editor = QComboBox()
            editor.addItems(list(ENUMS[name]))
            editor.currentTextChanged.connect(lambda _=None: changed(name))
        elif name in VECTOR_FIELDS:
            editor = _VectorEditor(optional=name in ("spine", "axis"))
            editor.changed.connect(lambda: changed(name))
        elif isinstance(value, list):
            editor = _VectorEditor(count=len(value), name=name)
            editor.changed.connect(lambda: changed(name))
        elif isinstance(value, int | float) and not isinstance(value, bool):
            editor = _NumberEditor(name)
            editor.changed.connect(lambda: changed(name))
            editor.started.connect(self.new_token)
        else:
            return
        editor.setObjectName(f"edit_{name}")
        self.editors[name] = editor
        self.form.addRow(name, editor)

    def new_token(self) -> None:
        """Start a new undo group (a slider was pressed, a spin box lost focus...)."""
        self._token += 1

    def _set_values(self, values: dict[str, Any]) -> None:
        self._updating = True
        try:
            for name, editor in self.editors.items():
                value = values.get(name)
                if isinstance(editor, QCheckBox):
                    editor.setChecked(bool(value))
                elif isinstance(editor, QLineEdit):
                    if editor.text() != (value or ""):
                        editor.setText(value or "")
                elif isinstance(editor, QPushButton):
                    color = value or "#cccccc"
                    editor.setText(color)
                    editor.setProperty("color", color)
                    editor.setStyleSheet(f"background: {color}; color: "
                                         f"{'#000' if QColor(color).lightness() > 128 else '#fff'}")
                elif isinstance(editor, QComboBox):
                    editor.setCurrentText(str(value))
                elif isinstance(editor, PatternEditor):
                    editor.set_fallback(default_pattern(
                        values.get("color"), values.get("center")))
                    editor.set_value(value)
                else:
                    editor.set_value(value)
        finally:
            self._updating = False

    def _pick_color(self, changed: Callable[[str], None]) -> None:
        button = self.editors["color"]
        color = QColorDialog.getColor(QColor(button.property("color") or "#cccccc"), self)
        if color.isValid():
            self.set_color(color.name())

    def set_color(self, color: str) -> None:
        """Set the colour editor (as if picked in the dialog)."""
        button = self.editors["color"]
        button.setProperty("color", color)
        self._step_field_changed("color") if self.defaults is None else None

    # -- reading ----------------------------------------------------------------------------

    def _read(self, name: str) -> Any:
        editor = self.editors[name]
        if isinstance(editor, QCheckBox):
            return editor.isChecked()
        if isinstance(editor, QLineEdit):
            return editor.text() or None
        if isinstance(editor, QPushButton):
            return editor.property("color")
        if isinstance(editor, QComboBox):
            return editor.currentText()
        return editor.value()

    def _step_field_changed(self, name: str) -> None:
        if self._updating or self.step is None:
            return
        value = self._read(name)
        try:
            step = _updated(self.step, name, value)
        except (ValueError, TypeError) as exc:
            self.message.setText(_first_line(exc))
            return
        self.message.setText("")
        if step == self.step:
            return
        token = (self.index, name, self._token)
        self.step = step
        self.step_edited.emit(self.index, step, token)

    def _default_changed(self, name: str) -> None:
        if self._updating or self.defaults is None:
            return
        self.defaults[name] = self._read(name)
        self.defaults_edited.emit(self.defaults_kind)


def _has_pattern_editor(step: Step) -> bool:
    """``object`` and ``sphere`` steps edit their colour pattern."""
    return isinstance(step, ObjectStep | SphereStep)


def _shape_kind(step: Step) -> str | None:
    shape = getattr(step, "shape", None)
    return getattr(shape, "kind", None) if not isinstance(shape, str) else shape


def _list_len(step: Step) -> int:
    return len(getattr(step, "amplitude", []) or [])


def _first_line(exc: Exception) -> str:
    text = str(exc)
    for line in text.splitlines():
        if "must" in line or "Value error" in line:
            return line.strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _updated(step: Step, name: str, value: Any) -> Step:
    """``step`` with field ``name`` (a JSON key, or a key of its shape) set to ``value``."""
    if name == "label":
        return step.model_copy(update={"label": value})
    if name == "pattern" and _has_pattern_editor(step):
        pattern = None if value is None else Pattern.model_validate(value)
        return step.model_copy(update={"pattern": pattern})
    shape = getattr(step, "shape", None)
    if shape is not None and not isinstance(shape, str) and name in type(shape).model_fields:
        return step.model_copy(update={"shape": shape.model_copy(update={name: value})})
    field = "lam" if name == "lambda" else name
    update: dict[str, Any] = {field: value}
    if isinstance(step, WaveStep) and name == "pattern" and value != step.pattern:
        count = 2 if value == "eggcrate" else 1

        def fit(v: list[float] | None) -> list[float] | None:
            if v is None:
                return None
            return (list(v) * 2)[:count]

        update.update(amplitude=fit(step.amplitude), frequency=fit(step.frequency),
                      phase=fit(step.phase))
    return step.model_copy(update=update)


class _NumberEditor(QWidget):
    """A spin box, with a slider for the main amounts."""

    changed = Signal()
    started = Signal()

    def __init__(self, name: str) -> None:
        super().__init__()
        self.name = name
        lay = QHBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        self.spin = _spin(name)
        self.spin.valueChanged.connect(self._spin_changed)
        self.spin.editingFinished.connect(self.started.emit)
        lay.addWidget(self.spin, 2)
        spec = FLOAT_SPECS.get(name)
        self.slider: QSlider | None = None
        self.soft = spec[4] if spec else None
        if self.soft is not None:
            self.slider = QSlider(Qt.Orientation.Horizontal)
            self.slider.setRange(0, 1000)
            self.slider.sliderPressed.connect(self.started.emit)
            self.slider.sliderReleased.connect(self.started.emit)
            self.slider.valueChanged.connect(self._slider_changed)
            lay.addWidget(self.slider, 3)
        self._sync = False

    def set_value(self, value: Any) -> None:
        self._sync = True
        try:
            v = float(value or 0.0)
            if abs(self.spin.value() - v) > 1e-12:
                self.spin.setValue(v)
            self._place_slider(v)
        finally:
            self._sync = False

    def _place_slider(self, v: float) -> None:
        if self.slider is not None and self.soft is not None:
            lo, hi = self.soft
            pos = int(round((min(max(v, lo), hi) - lo) / (hi - lo) * 1000))
            if self.slider.value() != pos:
                self.slider.blockSignals(True)
                self.slider.setValue(pos)
                self.slider.blockSignals(False)

    def value(self) -> float:
        return float(self.spin.value())

    def _spin_changed(self, v: float) -> None:
        if self._sync:
            return
        self._place_slider(v)
        self.changed.emit()

    def _slider_changed(self, pos: int) -> None:
        if self._sync or self.soft is None:
            return
        lo, hi = self.soft
        self._sync = True
        self.spin.setValue(lo + (hi - lo) * pos / 1000)
        self._sync = False
        self.changed.emit()


class _VectorEditor(QWidget):
    """``count`` spin boxes (a 3-vector by default); optional vectors have an "auto" box."""

    changed = Signal()

    def __init__(self, count: int = 3, optional: bool = False, name: str = "") -> None:
        super().__init__()
        lay = QHBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        self.boxes = []
        for _ in range(count):
            box = _spin(name) if name in FLOAT_SPECS else _spin("")
            if not name:
                box.setRange(-1000.0, 1000.0)
            box.valueChanged.connect(lambda _=None: self._changed())
            lay.addWidget(box)
            self.boxes.append(box)
        self.auto: QCheckBox | None = None
        if optional:
            self.auto = QCheckBox("auto")
            self.auto.toggled.connect(lambda _=None: self._changed())
            lay.addWidget(self.auto)
        self._sync = False

    def _changed(self) -> None:
        if self.auto is not None:
            for box in self.boxes:
                box.setEnabled(not self.auto.isChecked())
        if not self._sync:
            self.changed.emit()

    def set_value(self, value: Any) -> None:
        self._sync = True
        try:
            if self.auto is not None:
                self.auto.setChecked(value is None)
            for box, v in zip(self.boxes, list(value or [0.0] * len(self.boxes)), strict=False):
                if abs(box.value() - float(v)) > 1e-12:
                    box.setValue(float(v))
        finally:
            self._sync = False
            if self.auto is not None:
                for box in self.boxes:
                    box.setEnabled(not self.auto.isChecked())

    def value(self) -> list[float] | None:
        if self.auto is not None and self.auto.isChecked():
            return None
        return [float(b.value()) for b in self.boxes]
