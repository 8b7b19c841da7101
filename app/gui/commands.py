"""Undoable commands: every change of the session is a :class:`SessionCommand` on a QUndoStack.

A command stores the whole session before and after (sessions are small, immutable values), so
undo and redo are exact. Commands with the same ``merge_key`` merge (``QUndoCommand.mergeWith``):
the properties panel gives every slider drag or run of edits of one field one key, so a drag is
one undo step.
"""

from __future__ import annotations

from collections.abc import Hashable

from PySide6.QtGui import QUndoCommand

from marble_core.session import Session

from .document import Document

__all__ = ["SessionCommand", "MERGE_ID"]

#: ``QUndoCommand.id()`` of mergeable commands (commands with no merge key return -1).
MERGE_ID = 4242


class SessionCommand(QUndoCommand):
    """Replace the document's session by ``after`` (undo restores ``before``).

    Parameters
    ----------
    document : Document
    after : Session
        The new content.
    text : str
        The Edit menu's "Undo <text>".
    merge_key : hashable, optional
        Consecutive commands with equal keys merge into one undo step.
    """

    def __init__(
        self, document: Document, after: Session, text: str, merge_key: Hashable | None = None
    ) -> None:
        super().__init__(text)
        self.document = document
        self.before = document.session
        self.after = after
        self.merge_key = merge_key

    def redo(self) -> None:  # noqa: D102 - Qt API
        self.document.set_session(self.after)

    def undo(self) -> None:  # noqa: D102 - Qt API
        self.document.set_session(self.before)

    def id(self) -> int:  # noqa: D102 - Qt API
        return MERGE_ID if self.merge_key is not None else -1

    def mergeWith(self, other: QUndoCommand) -> bool:  # noqa: N802, D102 - Qt API
        if not isinstance(other, SessionCommand) or other.merge_key != self.merge_key:
            return False
        if self.merge_key is None:
            return False
        self.after = other.after
        if self.after == self.before:
            self.setObsolete(True)
        return True
