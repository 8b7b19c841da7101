"""Crash recovery: the committed session is autosaved to a per-process recovery file.

The folder is ``$MARBLE_RECOVERY_DIR`` or ``<AppDataLocation>/recovery``. Each running window
writes ``session-<pid>-<n>.marble.json`` plus a ``.meta.json`` sidecar (original file, folder
for relative mesh paths, time). On start, files left by a process that no longer runs are
offered for recovery; a recovered file is kept until the user saves or discards it. Writing is
atomic, so a crash while autosaving leaves the previous recovery file intact.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

from marble_core.fileutil import atomic_write_bytes, pid_alive
from marble_core.session import Session, dumps_session, loads_session

__all__ = ["RecoveryEntry", "RecoveryStore", "default_recovery_dir"]

ENV_VAR = "MARBLE_RECOVERY_DIR"
_counter = itertools.count()


def default_recovery_dir() -> Path:
    """``$MARBLE_RECOVERY_DIR``, else Qt's per-user application data folder + ``recovery``."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env)
    try:
        from PySide6.QtCore import QStandardPaths

        base = QStandardPaths.writableLocation(QStandardPaths.StandardLocation.AppDataLocation)
    except ImportError:  # pragma: no cover
        base = ""
    if not base:
        base = str(Path.home() / ".local" / "share" / "marble")
    return Path(base) / "recovery"


@dataclass(frozen=True)
class RecoveryEntry:
    """A recovery file: the session file, its sidecar and what the sidecar says."""

    path: Path
    meta: dict[str, object]

    @property
    def original(self) -> Path | None:
        """The file the session was opened from or saved to (``None`` if never saved)."""
        p = self.meta.get("original")
        return Path(str(p)) if p else None

    @property
    def saved_at(self) -> float:
        """When it was autosaved (seconds since the epoch)."""
        return float(self.meta.get("time", 0.0))  # type: ignore[arg-type]

    def load(self) -> Session:
        """The recovered session (raises :class:`SessionError` if the file is damaged)."""
        base = self.meta.get("base_dir")
        # This app wrote the file from a session the user had open (any outside mesh was
        # confirmed then), so its mesh paths may leave the folder.
        return loads_session(self.path.read_bytes(), source=self.path.name,
                             base_dir=Path(str(base)) if base else None, allow_outside=True)


class RecoveryStore:
    """This process's recovery file, and the orphans of crashed processes.

    Parameters
    ----------
    folder : Path, optional
        Default :func:`default_recovery_dir`.
    """

    def __init__(self, folder: Path | None = None) -> None:
        self.folder = Path(folder) if folder is not None else default_recovery_dir()
        self.path = self.folder / f"session-{os.getpid()}-{next(_counter)}.marble.json"
        self.writes = 0

    @staticmethod
    def _meta_path(path: Path) -> Path:
        return path.with_name(path.name.removesuffix(".marble.json") + ".meta.json")

    def write(self, session: Session, original: Path | None) -> Path:
        """Autosave ``session`` (atomic); returns the recovery file."""
        self.folder.mkdir(parents=True, exist_ok=True)
        base = session.base_dir or (original.parent if original else None)
        meta = {"pid": os.getpid(), "original": str(original) if original else None,
                "base_dir": str(base) if base else None, "time": time.time(),
                "title": session.metadata.get("title")}
        atomic_write_bytes(self.path, dumps_session(session).encode("utf-8"))
        atomic_write_bytes(self._meta_path(self.path), json.dumps(meta).encode("utf-8"))
        self.writes += 1
        return self.path

    def adopt(self, entry: RecoveryEntry) -> None:
        """Continue writing into a recovered file (it is kept until saved or discarded)."""
        self.discard()
        self.path = entry.path

    def discard(self) -> None:
        """Delete this process's recovery file (after a save, or when the user discards)."""
        for p in (self.path, self._meta_path(self.path)):
            with contextlib.suppress(OSError):
                p.unlink()

    def orphans(self) -> list[RecoveryEntry]:
        """Recovery files of processes that are not running (newest first)."""
        out = []
        if not self.folder.is_dir():
            return out
        for path in self.folder.glob("session-*.marble.json"):
            if path == self.path:
                continue
            try:
                meta = json.loads(self._meta_path(path).read_text("utf-8"))
            except (OSError, ValueError):
                meta = {}
            pid = meta.get("pid")
            if isinstance(pid, int) and pid_alive(pid):
                continue
            out.append(RecoveryEntry(path, meta))
        return sorted(out, key=lambda e: e.saved_at, reverse=True)

    @classmethod
    def remove(cls, entry: RecoveryEntry) -> None:
        """Delete an orphan (the user discarded it)."""
        for p in (entry.path, cls._meta_path(entry.path)):
            with contextlib.suppress(OSError):
                p.unlink()

