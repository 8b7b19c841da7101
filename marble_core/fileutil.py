"""The one atomic output writer: temporary file beside the target, fsync, rename, folder fsync.

Every output of Marble (sessions, meshes, images, films) goes through :func:`atomic_path`:

- a symlinked target is followed: the file it points to is replaced and the link is kept;
- an existing target that is read-only, a folder or not a regular file is refused (like ``cp``
  without ``-f``) with :class:`OutputRefused`; a replaced file keeps its mode;
- the temporary file is ``.NAME.<pid>-<hex>.tmp<suffix>`` (the suffix is the target's, for
  writers that go by it); temporaries of the same target left by a dead process (a SIGKILL
  mid-write) are removed before writing;
- a failure leaves the target as it was, removes the temporary file and raises an
  :class:`OSError` whose ``filename`` is the target as the caller named it, never the
  temporary file.
"""

from __future__ import annotations

import contextlib
import errno
import glob
import os
import re
import secrets
import stat
import time
from collections.abc import Callable, Iterator
from pathlib import Path

__all__ = [
    "OutputRefused",
    "atomic_path",
    "atomic_write_bytes",
    "check_output",
    "fsync_dir",
    "output_target",
    "pid_alive",
    "remove_stale_temporaries",
    "temporary_glob",
    "temporary_path",
]


class OutputRefused(OSError):
    """An existing output that must not be replaced (read-only, a folder, a device...).

    ``strerror`` is the reason (e.g. ``"is read-only (refusing to replace it)"``) and
    ``filename`` the target as the caller named it.
    """


def output_target(path: str | os.PathLike[str]) -> Path:
    """The file a write to ``path`` replaces: symlinks are followed, so the link is kept."""
    return Path(os.path.realpath(path))


def temporary_path(target: str | os.PathLike[str], tag: str = "") -> Path:
    """A fresh temporary name beside ``target`` for this process (``tag``: e.g. ``"bak"``)."""
    target = Path(target)
    mark = f".{tag}" if tag else ""
    return target.parent / (
        f".{target.name}.{os.getpid()}-{secrets.token_hex(4)}{mark}.tmp{target.suffix}"
    )


def temporary_glob(path: str | os.PathLike[str], pid: int | str = "*") -> str:
    """The glob pattern of :func:`atomic_path`'s temporary files for ``path`` (by process)."""
    path = Path(path)
    return f".{glob.escape(path.name)}.{pid}-*.tmp{glob.escape(path.suffix)}"


#: A pid-less temporary of an earlier mesh writer older than this is surely abandoned.
LEGACY_TEMPORARY_AGE_S = 24 * 3600


def _stale_patterns(target: Path) -> tuple[re.Pattern[str], re.Pattern[str] | None]:
    """Patterns of the temporaries of ``target`` that carry their writer's pid (group 1), and
    of the pid-less ones of earlier mesh writers (``.NAME.tmp-<hex>.EXT``)."""
    name, suffix, stem = (re.escape(x) for x in (target.name, target.suffix, target.stem))
    hexa = r"[0-9a-f]{8}"
    # This writer; earlier session saves (``.NAME.<pid>-<hex>[.bak].tmp``); earlier films and
    # images (``.STEM.<pid>-<hex>.tmp.EXT``).
    forms = [rf"\.{name}\.(\d+)-{hexa}(?:\.[a-z]+)?\.tmp(?:{suffix})?"]
    if target.suffix:
        forms.append(rf"\.{stem}\.(\d+)-{hexa}\.tmp{suffix}")
    with_pid = re.compile("|".join(f"(?:{f})" for f in forms))
    legacy = re.compile(rf"\.{name}\.tmp-{hexa}{suffix}") if target.suffix else None
    return with_pid, legacy


def remove_stale_temporaries(target: str | os.PathLike[str]) -> list[Path]:
    """Delete the temporary files of ``target`` whose writer process is gone; return them.

    A temporary file of a live process (another writer right now) is kept. A pid-less one of an
    earlier version's mesh writer is removed once older than :data:`LEGACY_TEMPORARY_AGE_S`.
    POSIX only (the pid check); elsewhere nothing is removed.
    """
    target = Path(target)
    if os.name != "posix":
        return []
    with_pid, legacy = _stale_patterns(target)
    removed: list[Path] = []
    try:
        entries = [e for e in os.scandir(target.parent) if e.name.startswith(".")]
    except OSError:
        return removed
    now = time.time()
    for entry in entries:
        match = with_pid.fullmatch(entry.name)
        if match is not None:
            pid = int(next(g for g in match.groups() if g is not None))
            if pid == os.getpid() or pid_alive(pid):
                continue
        elif legacy is None or legacy.fullmatch(entry.name) is None:
            continue
        else:
            try:
                if now - entry.stat(follow_symlinks=False).st_mtime < LEGACY_TEMPORARY_AGE_S:
                    continue
            except OSError:
                continue
        with contextlib.suppress(OSError):
            os.unlink(entry.path)
            removed.append(Path(entry.path))
    return removed


def _existing(target: Path, shown: str) -> os.stat_result | None:
    """The stat of the file ``target`` replaces (None if new); refuses what must not be."""
    try:
        st = os.stat(target)
    except FileNotFoundError:
        return None
    if stat.S_ISDIR(st.st_mode):
        raise OutputRefused(errno.EISDIR, "is a directory", shown)
    if not stat.S_ISREG(st.st_mode):
        raise OutputRefused(errno.EEXIST, "is not a regular file (refusing to replace it)", shown)
    # The mode bits too: root may write any file, but a 0444 file says "keep me".
    if not st.st_mode & 0o222 or not os.access(target, os.W_OK):
        raise OutputRefused(errno.EACCES, "is read-only (refusing to replace it)", shown)
    return st


def check_output(path: str | os.PathLike[str]) -> None:
    """Raise :class:`OutputRefused` now if :func:`atomic_path` would refuse ``path``
    (commands call it before long work, so that a read-only target fails fast)."""
    _existing(output_target(path), os.fspath(path))


def _named(exc: OSError, shown: str) -> OSError:
    """``exc`` re-made to name the target the caller gave (not a temporary file)."""
    if isinstance(exc, OutputRefused):
        return exc
    if exc.errno is None:
        return OSError(errno.EIO, str(exc), shown)
    return OSError(exc.errno, exc.strerror or str(exc), shown)


def _create(tmp: Path) -> None:
    # 0o666 minus the umask, like open(); mkstemp would make the file private (0o600).
    os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY | getattr(os, "O_BINARY", 0),
                     0o666))


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(
    path: str | os.PathLike[str],
    *,
    before_replace: Callable[[Path, os.stat_result | None], None] | None = None,
) -> Iterator[Path]:
    """Yield a new, empty temporary file beside ``path``'s target for the caller to fill.

    On success the temporary file gets the replaced file's mode, is fsynced and renamed over
    the target (a symlink's target: the link stays), and the folder is fsynced; on any
    exception it is removed and the target is left as it was. ``before_replace(target, stat)``
    runs just before the rename (a session's ``.bak``).

    Raises
    ------
    OutputRefused
        The existing target is read-only, a folder or not a regular file.
    OSError
        The folder is missing or not writable, or the write failed; ``filename`` is ``path``.
    """
    shown = os.fspath(path)
    target = output_target(path)
    try:
        st = _existing(target, shown)
        remove_stale_temporaries(target)
        tmp = temporary_path(target)
        _create(tmp)
    except OSError as exc:
        raise _named(exc, shown) from None
    try:
        yield tmp
        _fsync_file(tmp)
        if st is not None:  # after the writer ran: some writers create the file anew
            os.chmod(tmp, stat.S_IMODE(st.st_mode))
        if before_replace is not None:
            before_replace(target, st)
        os.replace(tmp, target)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise _named(exc, shown) from exc
        raise
    fsync_dir(target.parent)


def atomic_write_bytes(
    path: str | os.PathLike[str],
    data: bytes,
    *,
    before_replace: Callable[[Path, os.stat_result | None], None] | None = None,
) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the new one, never half.

    See :func:`atomic_path` (symlinks, read-only targets, modes, stale temporaries).

    Raises
    ------
    OSError
        The target is refused, the folder is missing or not writable; the target is untouched.
    """
    with atomic_path(path, before_replace=before_replace) as tmp, open(tmp, "wb") as fh:
        fh.write(data)


def fsync_dir(folder: str | os.PathLike[str]) -> None:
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
