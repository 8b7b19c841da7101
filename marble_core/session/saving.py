"""Writing session files: deterministic, pretty JSON, saved atomically with a backup.

:func:`dumps_session` gives the same text for the same session (``loads_session(dumps_session(s))
== s``, floats exact). :func:`save_session` writes through :func:`marble_core.fileutil.atomic_path`
(temporary file, fsync, rename, directory fsync) and keeps the previous content as ``NAME.bak``.

Examples
--------
>>> from marble_core.session.schema import Session
>>> print(dumps_session(Session.new()), end="")
{
  "format": "marble-session",
  "version": 1,
  "metadata": {},
  "remesh": {
    "enabled": true,
    "max_angle": 15.0,
    "min_angle": 2.0,
    "max_vertices": 2000000,
    "curvature_weighted": false
  },
  "steps": []
}
"""

from __future__ import annotations

import json
import math
import os
import stat
from pathlib import Path
from typing import Any

from marble_core.fileutil import (
    atomic_write_bytes,
    output_target,
    remove_stale_temporaries,
    temporary_path,
)

from .schema import Session

__all__ = ["dumps_session", "save_session"]


_LAST_STEP_KEYS = ("enabled", "label")


def _document(session: Session) -> dict[str, Any]:
    data = session.model_dump(by_alias=True, exclude_none=True)
    steps = []
    for step in data["steps"]:
        ordered = {"type": step["type"]}
        ordered.update((k, v) for k, v in step.items() if k not in ("type", *_LAST_STEP_KEYS))
        ordered.update((k, step[k]) for k in _LAST_STEP_KEYS if k in step)
        steps.append(ordered)
    data["steps"] = steps
    return data


def _pretty(value: Any, indent: str = "") -> str:
    """Pretty JSON: objects one key a line, lists of scalars inline."""
    if isinstance(value, dict):
        if not value:
            return "{}"
        inner = indent + "  "
        items = [
            f"{inner}{_STRING_ENCODER.encode(k)}: {_pretty(v, inner)}" for k, v in value.items()
        ]
        return "{\n" + ",\n".join(items) + "\n" + indent + "}"
    if isinstance(value, list | tuple):
        if not value:
            return "[]"
        if not any(isinstance(v, dict | list | tuple) for v in value):
            return "[" + ", ".join(_pretty(v) for v in value) + "]"
        inner = indent + "  "
        items = [inner + _pretty(v, inner) for v in value]
        return "[\n" + ",\n".join(items) + "\n" + indent + "]"
    return _scalar(value)


_STRING_ENCODER = json.JSONEncoder(ensure_ascii=False)


def _scalar(value: Any) -> str:
    if value is None:
        return "null"
    if value is True:
        return "true"
    if value is False:
        return "false"
    if isinstance(value, int):
        return int.__repr__(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"cannot save a non-finite number: {value!r}")
        return float.__repr__(value)  # the shortest text that reads back as the same float
    if isinstance(value, str):
        return _STRING_ENCODER.encode(value)
    raise TypeError(f"cannot save a {type(value).__name__} in a session file")


def dumps_session(session: Session) -> str:
    """The session as deterministic, pretty JSON (``load(dumps(s)) == s``, exact floats).

    Keys come in the models' order (``type`` first in steps), unset optional keys are omitted,
    ``metadata`` keeps its order, and the text ends with a newline.
    """
    return _pretty(_document(session)) + "\n"


def _link_or_copy(target: Path, mode: int) -> Path:
    """A new temporary name holding the current content of ``target`` (a hard link or a copy)."""
    for _ in range(100):
        link = temporary_path(target, "bak")
        try:
            os.link(target, link)
            return link
        except FileExistsError:
            continue
        except OSError:  # no hard links on this file system: copy instead
            break
    copy = temporary_path(target, "bak")
    fd = os.open(copy, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), mode)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(target.read_bytes())
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        os.unlink(copy)
        raise
    return copy


def save_session(session: Session, path: str | os.PathLike[str]) -> None:
    """Save atomically; the previous content (if different) becomes ``NAME.bak``.

    The writer is :func:`marble_core.fileutil.atomic_path`: the new text goes to a temporary
    file beside the target (flushed and fsynced); just before it is renamed over the target,
    the current file is hard-linked (or copied) to a temporary name and renamed to
    ``NAME.bak``; then the folder is fsynced. A crash at any moment leaves the target either
    old or new, never partial. A killed save may leave its temporary files
    (``.NAME.<pid>-<hex>[.bak].tmp.json``); the next save removes those of dead processes. A
    symlink target is followed (the file it points to is replaced, the link stays), a
    read-only target is refused and a replaced file keeps its mode. Saving identical content
    again changes nothing.

    Raises
    ------
    OSError
        If the file cannot be written or is read-only; the message names the target and no
        temporary file is left behind.
    """
    target = output_target(path)
    data = dumps_session(session).encode("utf-8")
    bak_tmp: list[Path] = []

    def backup(target: Path, st: os.stat_result | None) -> None:
        if st is None:
            return
        bak = target.with_name(f"{target.name}.bak")
        remove_stale_temporaries(bak)
        link = _link_or_copy(target, stat.S_IMODE(st.st_mode))
        bak_tmp.append(link)
        os.replace(link, bak)
        # rename() does nothing when both names are links to one file (a save killed after
        # its backup step left the backup and the target as one file): drop the extra name.
        if not os.path.lexists(link):
            bak_tmp.clear()

    try:
        try:
            st: os.stat_result | None = os.stat(target)
        except FileNotFoundError:
            st = None
        if st is not None and stat.S_ISREG(st.st_mode) and st.st_size == len(data):
            try:
                if target.read_bytes() == data:
                    return
            except OSError:
                pass
        atomic_write_bytes(path, data, before_replace=backup)
    except OSError as err:
        if err.errno is None:
            raise OSError(f"cannot save {str(path)!r}: {err}") from err
        reason = err.strerror or str(err)
        raise OSError(err.errno, f"cannot save {str(path)!r}: {reason}") from err
    finally:
        for leftover in bak_tmp:
            try:
                os.unlink(leftover)
            except OSError:
                pass
