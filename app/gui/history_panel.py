"""The history panel: one row per step (icon, type, label), checkbox, drag to reorder, Delete.

The list is a view of the document: it is rebuilt from the session after every change, and
user actions are reported as signals that the window turns into undoable commands.
"""

from __future__ import annotations

import json

from PySide6.QtCore import QModelIndex, Qt, QTimer, Signal
from PySide6.QtGui import QKeyEvent
from PySide6.QtWidgets import QAbstractItemView, QListWidget, QListWidgetItem

from marble_core.session import Session
from marble_core.text import printable

from .gestures import step_dict, step_title
from .icons import tool_icon

__all__ = ["HistoryPanel"]

_INDEX = Qt.ItemDataRole.UserRole + 1


class HistoryPanel(QListWidget):
    """The list of steps.

    Signals
    -------
    toggled(int, bool)
        Step index and its new ``enabled``.
    moved(int, int)
        A step was dragged from one index to another.
    delete_requested(int)
        Delete was pressed on a step.
    step_selected(int)
        The selected step (-1: none).
    """

    toggled = Signal(int, bool)
    moved = Signal(int, int)
    delete_requested = Signal(int)
    step_selected = Signal(int)

    def __init__(self, parent=None) -> None:  # noqa: ANN001
        super().__init__(parent)
        self.setObjectName("history")
        self.setDragDropMode(QAbstractItemView.DragDropMode.InternalMove)
        self.setDefaultDropAction(Qt.DropAction.MoveAction)
        self.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        self.setAlternatingRowColors(True)
        self.setUniformItemSizes(True)
        self._building = False
        self.itemChanged.connect(self._item_changed)
        self.currentRowChanged.connect(self._row_changed)
        self.model().rowsMoved.connect(self._rows_moved)

    def set_session(self, session: Session, select: int | None = None) -> None:
        """Show the steps of ``session`` (keeping the selection, or selecting ``select``)."""
        current = self.currentRow() if select is None else select
        self._building = True
        try:
            self.clear()
            for i, step in enumerate(session.steps):
                label = f"  — {step.label}" if step.label else ""
                # Labels and names come from the file: one line, no control characters.
                text = printable(f"{i + 1}. {step_title(step)}{label}")
                item = QListWidgetItem(tool_icon(step.type), text)
                item.setData(_INDEX, i)
                item.setFlags(item.flags() | Qt.ItemFlag.ItemIsUserCheckable
                              | Qt.ItemFlag.ItemIsDragEnabled)
                item.setCheckState(Qt.CheckState.Checked if step.enabled
                                   else Qt.CheckState.Unchecked)
                if not step.enabled:
                    item.setForeground(Qt.GlobalColor.gray)
                item.setToolTip(json.dumps(step_dict(step, exclude_none=True)))
                self.addItem(item)
            if 0 <= current < self.count():
                self.setCurrentRow(current)
        finally:
            self._building = False

    def _item_changed(self, item: QListWidgetItem) -> None:
        if self._building:
            return
        index = item.data(_INDEX)
        if index is not None:
            enabled = item.checkState() == Qt.CheckState.Checked
            QTimer.singleShot(0, lambda: self.toggled.emit(int(index), enabled))

    def _row_changed(self, row: int) -> None:
        if not self._building:
            self.step_selected.emit(row)

    def _rows_moved(self, _parent: QModelIndex, start: int, _end: int, _dest: QModelIndex,
                    row: int) -> None:
        if self._building:
            return
        dst = row if row < start else row - 1
        if dst != start:
            # Rebuilding the list inside the model's own signal would crash Qt: defer it.
            QTimer.singleShot(0, lambda: self.moved.emit(start, dst))

    def keyPressEvent(self, event: QKeyEvent) -> None:  # noqa: N802 - Qt API
        if event.key() in (Qt.Key.Key_Delete, Qt.Key.Key_Backspace) and self.currentRow() >= 0:
            self.delete_requested.emit(self.currentRow())
            event.accept()
            return
        super().keyPressEvent(event)
