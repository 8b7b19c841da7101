"""Atomic file writes: temporary file in the same folder, fsync, rename, directory fsync."""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "atomic_write_bytes", "fsync_dir", "pid_alive", "temporary_glob"]


def temporary_glob(path: str | Path, pid: int | str = "*") -> str:
    """The glob pattern of :func:`atomic_path`'s temporary files for ``path`` (by process)."""
    path = Path(path)
    return f".{path.stem}.{pid}-*.tmp{path.suffix}"


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same suffix, for writers that go by it).

    On success the temporary file replaces ``path`` and the folder is fsynced; on any
    exception it is removed and ``path`` is left as it was.
    """
    path = Path(path)
    tmp = path.parent / f".{path.stem}.{os.getpid()}-{secrets.token_hex(4)}.tmp{path.suffix}"
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the new one, never half.

    Raises
    ------
    OSError
        The folder is missing or not writable; the target is left untouched.
    """
    with atomic_path(path) as tmp:
        # 0o666 minus the umask, like open(); mkstemp would make the file private (0o600).
        fd = os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())


def fsync_dir(folder: str | Path) -> None:
    """Flush a directory entry change (rename) to disk where the platform allows."""
    with contextlib.suppress(OSError):
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists (POSIX ``kill(pid, 0)``; a process of another user counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True
