"""The command line's shared plumbing: exit codes, the one-line error, the parser that raises it,
option types and option groups, the backend choice and the output check.

Every subcommand module (``cli``'s own commands, ``scene_cmds``, ``animate_cmd``,
``vary_cmd``, ``section_cmd``, ``batch``) imports these from here, and ``cli`` imports the
subcommands: the command line is a tree, not a circle.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any, NoReturn

from marble_core.text import printable

__all__ = [
    "EXIT_FAILURE", "EXIT_INVALID", "EXIT_OK", "EXPORT_SUFFIXES", "REMESH_BY_DEFAULT", "CliError",
    "Parser", "add_allow_outside_option", "add_backend_options", "add_budget_options",
    "add_remesh_option", "backend_of", "budget_of", "check_output_path", "parse_size",
    "positive_float", "positive_int", "remeshing", "user_errors",
]


EXIT_OK, EXIT_FAILURE, EXIT_INVALID = 0, 1, 2
EXPORT_SUFFIXES = (".vtp", ".ply", ".obj", ".stl", ".glb")
#: render, export and info remesh adaptively unless --no-remesh (or the session's
#: remesh.enabled is false).
REMESH_BY_DEFAULT = True


class CliError(Exception):
    """A user-facing error: ``code`` is the exit status, ``str(e)`` the one-line message."""

    def __init__(self, message: str, code: int = EXIT_INVALID) -> None:
        super().__init__(message)
        self.code = code


class Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise CliError(f"{self.prog}: {message}", EXIT_INVALID)


def parse_size(text: str) -> tuple[int, int]:
    """``"WxH"`` with both sides in [16, 8192] (the ``--size`` of every image command)."""
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must look like WIDTHxHEIGHT, got {text!r}") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise argparse.ArgumentTypeError(f"width and height must be in [16, 8192], got {text!r}")
    return w, h


def positive_float(text: str) -> float:
    """A finite number > 0 (``--extent``, ``--max-edge``)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1 (``--max-faces``, ``--max-remesh-vertices``)."""
    try:
        value = int(text.replace("_", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {text!r}")
    return value


def add_budget_options(p: argparse.ArgumentParser) -> None:
    """``--max-faces`` and ``--max-remesh-vertices``: the scene-wide budget checked (by
    :func:`marble_core.scene.check_scene`) before any work starts."""
    from marble_core.scene import DEFAULT_MAX_FACES, DEFAULT_MAX_REMESH_VERTICES

    p.add_argument("--max-faces", type=positive_int, default=DEFAULT_MAX_FACES, metavar="N",
                   help="refuse a scene whose objects would have more faces in all "
                        f"(default {DEFAULT_MAX_FACES:,})")
    p.add_argument("--max-remesh-vertices", type=positive_int,
                   default=DEFAULT_MAX_REMESH_VERTICES, metavar="N",
                   help="when remeshing, refuse a session whose remesh.max_vertices, or "
                        "the tessellation the remesher starts from, has more vertices "
                        f"(default {DEFAULT_MAX_REMESH_VERTICES:,})")


def budget_of(args: argparse.Namespace) -> Any:
    """The :class:`~marble_core.scene.Budget` of parsed budget options."""
    from marble_core.scene import Budget

    return Budget(max_faces=args.max_faces, max_remesh_vertices=args.max_remesh_vertices)


def add_remesh_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-remesh", action="store_true",
                   help="use the tessellation as deformed (no adaptive remeshing)")
    p.add_argument("--remesh-timeout", type=positive_float, default=300.0, metavar="SECONDS",
                   help="give up remeshing after this long and use the tessellation "
                        "(default 300)")


def add_backend_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", choices=("auto", "opencl", "numpy"), default="auto",
                   help="deformation backend (default auto: OpenCL when a device works)")
    p.add_argument("--device", default=None, metavar="SELECTOR",
                   help="OpenCL device, e.g. 0 or 0:1 or a name substring "
                        "(default $MARBLE_OPENCL, else the first GPU, else the first device)")


def add_allow_outside_option(p: argparse.ArgumentParser) -> None:
    """``--allow-outside``: the session may name mesh files outside its own folder."""
    p.add_argument("--allow-outside", action="store_true",
                   help="let the session read mesh files outside its folder (absolute paths, "
                        "'..', symlinks); refused by default so that a shared session cannot "
                        "read your other files")


def remeshing(args: argparse.Namespace, session: Any) -> bool:
    """Whether a command remeshes: by default, unless ``--no-remesh`` or the session's
    ``remesh.enabled`` is false."""
    return bool(REMESH_BY_DEFAULT and not args.no_remesh and session.remesh.enabled)


def backend_of(args: argparse.Namespace, resolve: Any = None):
    """The backend named by ``--backend``/``--device``; prints auto's fallback notice.

    ``resolve(name, device) -> (backend, notice)``: default
    :func:`app.backends.resolve_backend` (the section command passes its walker's).
    """
    from .backends import BackendError, resolve_backend

    try:
        backend, notice = (resolve or resolve_backend)(args.backend, args.device)
    except BackendError as exc:
        raise CliError(str(exc), EXIT_INVALID) from None
    if notice:
        print(f"marble: {printable(notice)}", file=sys.stderr)
    return backend


def check_output_path(path: Path) -> None:
    """Refuse a read-only (or non-file) output before any work, as the writer would after."""
    from marble_core.fileutil import OutputRefused, check_output

    try:
        check_output(path)
    except OutputRefused as exc:
        raise CliError(f"{path}: {exc.strerror}", EXIT_FAILURE) from None


def user_errors() -> tuple[type[BaseException], ...]:
    from marble_core.mesh_io import MeshError
    from marble_core.session import MeshPathError, SessionError
    from marble_core.tools import ToolError

    return (SessionError, MeshError, ToolError, MeshPathError)
