"""The document model (Qt-free): the current session, its file, revision and dirty state.

Views subscribe with :meth:`Document.subscribe` and are told of every change (napari style);
the document never imports Qt. Every change of the session in the application goes through
:class:`~app.gui.commands.SessionCommand` (undoable), which calls :meth:`Document.set_session`.
The pure helpers below build edited sessions (each returns a new, validated session).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from marble_core.scene import resolved_max_edge
from marble_core.session import (
    ObjectStep,
    Session,
    SphereStep,
    Step,
    View,
    load_session,
    outside_mesh_paths,
    rebase_mesh_paths,
    save_session,
)

__all__ = [
    "Document",
    "append_step",
    "move_step",
    "remove_step",
    "replace_step",
    "session_title",
    "set_enabled",
    "with_resolution",
]

Listener = Callable[["Document", str], None]


def session_title(session: Session, path: Path | None) -> str:
    """The name shown in the window title: the file name, else the metadata title."""
    if path is not None:
        name = Path(path).name
        return name.removesuffix(".json").removesuffix(".marble") if name else str(path)
    return session.metadata.get("title") or "Untitled"


class Document:
    """The open session: content, file path, revision counter and dirty flag.

    Parameters
    ----------
    session : Session, optional
        Initial content (an empty session when omitted).
    path : Path, optional
        The file it was loaded from (``None`` for an unsaved document).

    Attributes
    ----------
    revision : int
        Incremented on every change of the content (including undo); tags remesh requests.
    """

    def __init__(self, session: Session | None = None, path: Path | None = None) -> None:
        self.session = session if session is not None else Session.new()
        self.path = Path(path) if path is not None else None
        self.revision = 0
        self._saved: Session | None = self.session
        self._listeners: list[Listener] = []

    # -- observation ----------------------------------------------------------------------

    def subscribe(self, listener: Listener) -> Callable[[], None]:
        """Call ``listener(document, reason)`` on changes; returns an unsubscribe function.

        ``reason`` is ``"session"`` (content), ``"path"`` (saved or renamed) or ``"reset"``
        (a new document replaced everything: undo history is cleared by the owner).
        """
        self._listeners.append(listener)
        return lambda: self._listeners.remove(listener) if listener in self._listeners else None

    def _emit(self, reason: str) -> None:
        for listener in list(self._listeners):
            listener(self, reason)

    # -- state ----------------------------------------------------------------------------

    @property
    def dirty(self) -> bool:
        """True when the content differs from the last saved (or opened) content."""
        return self._saved is None or self.session != self._saved

    @property
    def title(self) -> str:
        """The document's display name."""
        return session_title(self.session, self.path)

    def set_session(self, session: Session) -> None:
        """Replace the content (only :class:`~app.gui.commands.SessionCommand` calls this)."""
        if session is self.session:
            return
        self.session = session
        self.revision += 1
        self._emit("session")

    def reset(self, session: Session, path: Path | None, *, dirty: bool = False) -> None:
        """Start over with ``session`` (New, Open, recovery); ``dirty`` marks it unsaved."""
        self.session = session
        self.path = Path(path) if path is not None else None
        self._saved = None if dirty else session
        self.revision += 1
        self._emit("reset")

    # -- files ----------------------------------------------------------------------------

    @classmethod
    def open(cls, path: str | Path) -> Document:
        """Load a session file (raises :class:`~marble_core.session.SessionError`)."""
        p = Path(path)
        return cls(load_session(p), p)

    def save(self, path: str | Path | None = None, view: View | None = None) -> Path:
        """Save atomically to ``path`` (default: the current file); the document is clean after.

        ``view`` (the camera) is stored in the file when given, without making the content
        dirty or creating an undo step. Saved into another folder, mesh paths are rewritten to
        resolve from there: a mesh inside the new folder gets a relative path (the file then
        opens without a question), one outside keeps pointing out of it (opening the file
        asks first, as for any such session).
        """
        target = Path(path) if path is not None else self.path
        if target is None:
            raise ValueError("no file name: use Save As")
        session = self.session
        if view is not None and view != session.view:
            session = session.model_copy(update={"view": view})
        folder = target.absolute().parent
        if session.base_dir != folder and any(
            isinstance(s, ObjectStep) and s.shape.kind == "mesh" for s in session.steps
        ):
            # A new session has no folder: its (imported, absolute) paths resolve from the cwd.
            src = session if session.base_dir is not None else session.located(Path.cwd())
            rebased = rebase_mesh_paths(src, folder)
            # Meshes this app already shows stay allowed; the saved file asks when reopened.
            session = rebased.located(folder, allow_outside=session.allow_outside
                                      or bool(outside_mesh_paths(rebased)))
        save_session(session, target)
        self.session = session
        self._saved = session
        self.path = target
        self._emit("path")
        return target


# ---------------------------------------------------------------------------------------------
# pure session edits


def with_resolution(session: Session, shown: float | None = None) -> Session:
    """``session`` with its tessellation ``max_edge`` written in, once it has an object.

    A session that names no ``max_edge`` is tessellated at 2% of its objects' diagonal, which
    moves whenever an object is added; the app keeps each object's (remeshed) surface as it
    is, so without a fixed value what it shows and what ``render`` makes of the saved file
    would drift apart. The first edit with an object fixes the value: ``shown``, the one the
    app tessellates at now (an opened file), else the one ``session`` resolves to (its first
    object). An explicit value is left alone.
    """
    if session.remesh.max_edge is not None or not any(
        isinstance(s, ObjectStep | SphereStep) and s.enabled for s in session.steps
    ):
        return session
    value = resolved_max_edge(session) if shown is None else float(shown)
    remesh = session.remesh.model_copy(update={"max_edge": value})
    return session.model_copy(update={"remesh": remesh})


def append_step(session: Session, step: Step | dict[str, Any]) -> Session:
    """``session`` with ``step`` added at the end of the history."""
    return session.with_steps([*session.steps, step])


def replace_step(session: Session, index: int, step: Step) -> Session:
    """``session`` with ``steps[index]`` replaced."""
    steps = list(session.steps)
    steps[index] = step
    return session.with_steps(steps)


def remove_step(session: Session, index: int) -> Session:
    """``session`` without ``steps[index]``."""
    steps = list(session.steps)
    del steps[index]
    return session.with_steps(steps)


def move_step(session: Session, src: int, dst: int) -> Session:
    """``session`` with ``steps[src]`` moved to position ``dst`` (in the resulting list)."""
    steps = list(session.steps)
    step = steps.pop(src)
    steps.insert(max(0, min(dst, len(steps))), step)
    return session.with_steps(steps)


def set_enabled(session: Session, index: int, enabled: bool) -> Session:
    """``session`` with ``steps[index].enabled`` set."""
    step = session.steps[index]
    return replace_step(session, index, step.model_copy(update={"enabled": bool(enabled)}))
