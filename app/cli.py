"""The ``marble`` command line: render, export, inspect and validate sessions; benchmark.

Exit codes: 0 success, 1 failure (e.g. an image cannot be written), 2 invalid input or usage.
User errors print one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from marble_core import __version__
from marble_core.text import printable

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


class _Parser(argparse.ArgumentParser):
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


_size = parse_size  # the private name other subcommand modules used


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


def _add_remesh_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-remesh", action="store_true",
                   help="use the tessellation as deformed (no adaptive remeshing)")
    p.add_argument("--remesh-timeout", type=positive_float, default=300.0, metavar="SECONDS",
                   help="give up remeshing after this long and use the tessellation "
                        "(default 300)")


def _scene_mesh(args: argparse.Namespace, scene: Any, backend: Any) -> tuple[Any, Any]:
    """The deformed scene mesh, remeshed unless asked not to; and the remesh result or None.

    A remesh that runs past ``--remesh-timeout`` is cancelled: the tessellation is used, with a
    one-line notice (a tool whose singular set lies on the surface can refine for very long).
    """
    from marble_core.remesh import RemeshCancelled

    remesh = REMESH_BY_DEFAULT and not args.no_remesh and scene.session.remesh.enabled
    if not remesh:
        return scene.evaluate(backend), None
    deadline = time.monotonic() + args.remesh_timeout
    try:
        return scene.remeshed(backend, cancel=lambda: time.monotonic() > deadline)
    except RemeshCancelled:
        print(f"marble: remeshing {printable(args.session.name)} stopped after "
              f"{args.remesh_timeout:g} s (--remesh-timeout); using the tessellation",
              file=sys.stderr)
        return scene.evaluate(backend), None


def _add_backend_options(p: argparse.ArgumentParser) -> None:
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


_SESSIONS_HELP = ("a session; several, a quoted glob or a folder run as a Dask batch "
                  "(see --workers, --scheduler)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``marble``."""
    from .batch import add_batch_options

    parser = _Parser(prog="marble", description="Marbling-based creative 3D modelling.")
    parser.add_argument("--version", action="version", version=f"marble {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    p = sub.add_parser("render", help="render a session to a PNG image (headless)")
    p.add_argument("session", type=Path, nargs="+", help=_SESSIONS_HELP)
    p.add_argument("-o", "--output", type=Path, required=True,
                   help="output .png (a folder DIR for several sessions: DIR/NAME.png)")
    p.add_argument("--size", type=parse_size, default=(1024, 768), help="WxH (default 1024x768)")
    p.add_argument("--transparent", action="store_true", help="transparent background")
    add_allow_outside_option(p)
    _add_remesh_option(p)
    add_budget_options(p)
    _add_backend_options(p)
    add_batch_options(p)

    p = sub.add_parser("export", help="export all objects of a session into one mesh file")
    p.add_argument("session", type=Path, nargs="+", help=_SESSIONS_HELP)
    p.add_argument("-o", "--output", type=Path, required=True,
                   help="output file: " + ", ".join(EXPORT_SUFFIXES)
                   + " (a folder DIR for several sessions: DIR/NAME.FORMAT)")
    add_allow_outside_option(p)
    _add_remesh_option(p)
    add_budget_options(p)
    _add_backend_options(p)
    add_batch_options(p, format_flag=True)

    p = sub.add_parser("info", help="per-object statistics of a session")
    p.add_argument("session", type=Path, nargs="+", help=_SESSIONS_HELP)
    p.add_argument("--json", action="store_true",
                   help="machine-readable output (several sessions: one result per line)")
    p.add_argument("-o", "--output", type=Path, default=None, metavar="DIR",
                   help="several sessions: write DIR/NAME.info.json for each")
    add_allow_outside_option(p)
    _add_remesh_option(p)
    add_budget_options(p)
    _add_backend_options(p)
    add_batch_options(p, json_flag=False)

    p = sub.add_parser("validate", help="load a session and report its errors (every check "
                                        "render, export and info make before their work)")
    p.add_argument("session", type=Path)
    add_allow_outside_option(p)
    add_budget_options(p)

    p = sub.add_parser("bench", help="measure deformation throughput")
    p.add_argument("--json", action="store_true", help="print the JSON document only")
    p.add_argument("--quick", action="store_true", help="small sizes (a smoke test)")
    p.add_argument("--gui", action="store_true",
                   help="interactive drag frame times in an off-screen window")
    p.add_argument("--no-remesh", action="store_true",
                   help="skip the remeshing rows (adaptive remesh vs one pymeshlab iteration)")
    p.add_argument("--batch", action="store_true",
                   help="render the demos x4 as a Dask batch with 1 and 2 workers: items/s "
                        "and the speed-up, as JSON")
    _add_backend_options(p)

    p = sub.add_parser("gui", help="open the desktop application (default: the rose demo)")
    p.add_argument("session", type=Path, nargs="?")
    p.add_argument("--allow-outside", action="store_true",
                   help="open a session that names mesh files outside its folder without "
                        "asking first")

    from .animate_cmd import add_animate_parser
    from .section_cmd import add_section_parser
    from .vary_cmd import add_vary_parser

    add_section_parser(sub)
    add_animate_parser(sub)
    add_vary_parser(sub)

    sub.add_parser("devices", help="list OpenCL platforms and devices")
    return parser


def _backend(args: argparse.Namespace):
    """The backend named by ``--backend``/``--device``; prints auto's fallback notice."""
    from .backends import BackendError, resolve_backend

    try:
        backend, notice = resolve_backend(args.backend, args.device)
    except BackendError as exc:
        raise CliError(str(exc), EXIT_INVALID) from None
    if notice:
        print(f"marble: {printable(notice)}", file=sys.stderr)
    return backend


def _load_scene(args: argparse.Namespace):
    """Load, check (:func:`~marble_core.scene.check_scene`, as ``validate`` does) and build
    the scene of ``args.session``."""
    from marble_core.scene import Scene, check_scene
    from marble_core.session import load_session

    session = load_session(args.session, allow_outside=getattr(args, "allow_outside", False))
    remesh = REMESH_BY_DEFAULT and not args.no_remesh and session.remesh.enabled
    checked = check_scene(session, budget=budget_of(args), remesh=remesh)
    try:
        return session, Scene.from_session(session, mesh_cache=checked.meshes)
    except ValueError as exc:  # a tessellation past its limit that the estimate missed
        raise CliError(f"{args.session.name}: {exc}") from None


def _deformed(args: argparse.Namespace, scene: Any, backend: Any) -> tuple[Any, Any]:
    """:func:`_scene_mesh`, refused unless its points and volumes are finite."""
    from marble_core.scene import check_deformed

    mesh, result = _scene_mesh(args, scene, backend)
    check_deformed(scene, mesh)
    return mesh, result


def _check_output(path: Path) -> None:
    """Refuse a read-only (or non-file) output before any work, as the writer would after."""
    from marble_core.fileutil import OutputRefused, check_output

    try:
        check_output(path)
    except OutputRefused as exc:
        raise CliError(f"{path}: {exc.strerror}", EXIT_FAILURE) from None


def cmd_render(args: argparse.Namespace) -> int:
    from marble_core.render import render_png

    if args.output.suffix.lower() != ".png":
        raise CliError(f"{args.output}: output must be a .png file")
    _check_output(args.output)
    session, scene = _load_scene(args)
    mesh, _ = _deformed(args, scene, _backend(args))
    render_png(mesh, args.output, size=args.size, view=session.view,
               transparent=args.transparent)
    print(f"wrote {printable(args.output)} ({args.size[0]}x{args.size[1]}, "
          f"{len(mesh.faces)} triangles)")
    return EXIT_OK


def cmd_export(args: argparse.Namespace) -> int:
    from marble_core.export import export_scene_mesh

    if args.output.suffix.lower() not in EXPORT_SUFFIXES:
        raise CliError(
            f"{args.output}: unsupported format {args.output.suffix!r}; "
            f"use one of {', '.join(EXPORT_SUFFIXES)}"
        )
    _check_output(args.output)
    _, scene = _load_scene(args)
    mesh, _ = _deformed(args, scene, _backend(args))
    from marble_core.mesh_io import MeshError

    try:
        export_scene_mesh(mesh, args.output)
    except MeshError as exc:  # the input was fine: writing failed
        raise CliError(str(exc), EXIT_FAILURE) from exc
    print(f"wrote {printable(args.output)} ({len(mesh.points)} vertices, {len(mesh.faces)} "
          f"faces, "
          f"{len(scene.objects)} objects)")
    return EXIT_OK


def scene_info(scene: Any, mesh: Any) -> dict[str, Any]:
    """The ``info`` document of an evaluated scene."""
    from marble_core.meshutil import signed_volume

    objects = []
    for obj in scene.objects:
        pts, faces = mesh.object_slice(obj.id)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        objects.append({
            "id": obj.id,
            "name": obj.name,
            "kind": obj.shape.kind,
            "step": obj.step_index,
            "vertices": int(len(pts)),
            "faces": int(len(faces)),
            "closed": obj.closed,
            "volume": float(signed_volume(pts, faces)) if obj.closed else None,
            "rest_volume": obj.rest_volume,
            "exact_rest_volume": obj.exact_rest_volume(),
            "bounds": [lo.tolist(), hi.tolist()],
        })
    return {
        "title": scene.session.metadata.get("title"),
        "steps": len(scene.session.steps),
        "tools": len(scene.tools),
        "max_edge": scene.max_edge,
        "min_edge": scene.min_edge,
        "vertices": int(len(mesh.points)),
        "faces": int(len(mesh.faces)),
        "evaluation_seconds": mesh.seconds,
        "objects": objects,
    }


def remesh_info(scene: Any, mesh: Any, result: Any) -> dict[str, Any]:
    """Statistics of an adaptive remesh for ``info``."""
    from marble_core.meshutil import signed_volume

    p, f = mesh.points, mesh.faces
    a, b, c = p[f[:, 0]], p[f[:, 1]], p[f[:, 2]]
    edges = np.stack([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1),
                      np.linalg.norm(a - c, axis=1)], axis=1)

    def corner(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        cos = np.einsum("ij,ij->i", u, v) / np.maximum(
            np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1), 1e-300)
        return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))

    min_angle = np.minimum.reduce([corner(b - a, c - a), corner(a - b, c - b),
                                   corner(a - c, b - c)])
    errors = []
    for obj in scene.objects:
        exact = obj.exact_rest_volume() or obj.rest_volume
        if not obj.closed or not exact:
            continue
        pts, faces = mesh.object_slice(obj.id)
        errors.append({"id": obj.id, "volume": float(signed_volume(pts, faces)),
                       "exact": float(exact),
                       "relative_error": float(signed_volume(pts, faces) / exact - 1.0)})
    q = np.quantile(min_angle, [0.0, 0.01, 0.05, 0.5]) if len(min_angle) else np.zeros(4)
    return {
        "splits": result.splits, "collapses": result.collapses, "flips": result.flips,
        "cores": result.cores, "tangled": result.tangled,
        "passes": result.passes, "seconds": result.seconds, "converged": result.converged,
        "stopped_by_max_vertices": result.stopped_by_max_vertices,
        "max_edge": float(edges.max()) if len(edges) else 0.0,
        "max_edge_limit": scene.max_edge,
        "min_angle_quantiles": {"min": q[0], "q01": q[1], "q05": q[2], "median": q[3]},
        "volume_error": errors,
    }


def cmd_info(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    _, scene = _load_scene(args)
    build_s = time.perf_counter() - t0
    backend = _backend(args)
    mesh, result = _deformed(args, scene, backend)
    info = scene_info(scene, mesh)
    info["remesh"] = remesh_info(scene, mesh, result) if result is not None else None
    info["build_seconds"] = build_s
    info["backend"] = backend.name
    info["device"] = getattr(backend, "device_name", None)
    info["kernel_build_seconds"] = getattr(backend, "build_seconds", None)
    if args.json:
        print(json.dumps(info, indent=2))
        return EXIT_OK
    # Titles and names come from the session file: escaped, they cannot drive the terminal.
    title = printable(info["title"] or args.session.name)
    print(f"{title}: {info['steps']} steps ({info['tools']} tools), {len(info['objects'])} "
          f"objects, {info['vertices']} vertices, {info['faces']} faces")
    device = f" on {printable(info['device'])}" if info["device"] else ""
    print(f"tessellation max_edge {info['max_edge']:.4g}, build {build_s * 1e3:.1f} ms, "
          f"evaluation {mesh.seconds * 1e3:.1f} ms ({info['backend']}{device})")
    rm = info["remesh"]
    if rm is not None:
        stop = "converged" if rm["converged"] else (
            "stopped at max_vertices" if rm["stopped_by_max_vertices"] else "not converged")
        angles = rm["min_angle_quantiles"]
        from marble_core.remesh import cores_note

        cores = cores_note(rm["cores"], rm["tangled"])
        print(f"remesh: {rm['splits']} splits, {rm['collapses']} collapses, {rm['flips']} "
              f"flips{cores}, {rm['passes']} passes, {rm['seconds']:.2f} s, {stop}; max edge "
              f"{rm['max_edge']:.4g} (limit {rm['max_edge_limit']:.4g}); min angle "
              f"q01 {angles['q01']:.1f}°, median {angles['median']:.1f}°")
        for e in rm["volume_error"]:
            print(f"  volume of [{e['id']}] {e['volume']:.6g} vs exact {e['exact']:.6g} "
                  f"({e['relative_error'] * 100:+.3f}%)")
    for o in info["objects"]:
        if o["closed"]:
            vol = f"volume {o['volume']:.6g} (rest {o['rest_volume']:.6g})"
        else:
            vol = "open (volume undefined)"
        lo, hi = np.round(o["bounds"][0], 4).tolist(), np.round(o["bounds"][1], 4).tolist()
        print(f"  [{o['id']}] {printable(o['name'])} ({o['kind']}, step {o['step']}): "
              f"{o['vertices']} vertices, {o['faces']} faces, {vol}, bounds {lo} .. {hi}")
    return EXIT_OK


def cmd_validate(args: argparse.Namespace) -> int:
    from marble_core.scene import check_scene
    from marble_core.session import load_session

    session = load_session(args.session, allow_outside=args.allow_outside)
    checked = check_scene(session, budget=budget_of(args))
    print(f"{printable(args.session.name)}: valid ({len(session.steps)} steps, about "
          f"{checked.faces:,} faces at max_edge {checked.max_edge:.4g})")
    return EXIT_OK


def cmd_bench(args: argparse.Namespace) -> int:
    from marble_core.evaluate import NumpyBackend

    from .bench import run_bench

    if args.gui:
        from app.gui.gui_bench import run_gui_bench

        run_gui_bench()
        return EXIT_OK
    if args.batch:
        from .bench import run_batch_bench

        extra = ["--backend", args.backend] + (["--device", args.device] if args.device else [])
        print(json.dumps({"batch": run_batch_bench(extra=extra, quick=args.quick)}, indent=2))
        return EXIT_OK
    backend = _backend(args)
    backends = [NumpyBackend(), backend] if backend.name != "numpy" else [backend]
    if args.quick:
        doc = run_bench(backends, sizes=(10_000,), tool_counts=(1, 10), repeat=1)
    else:
        doc = run_bench(backends)
    if not args.no_remesh:
        from .bench import run_remesh_bench

        doc["remesh"] = run_remesh_bench(backend, quick=args.quick)
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        for row in doc["deform"]:
            print(f"{row['backend']:>8}  V={row['vertices']:>9,}  K={row['tools']:>3}  "
                  f"{row['evals_per_s'] / 1e6:9.1f} M evals/s  ({row['seconds'] * 1e3:.1f} ms)")
        for row in doc.get("remesh", []):
            ref = row["reference_seconds"]
            print(f"  remesh {row['case']}: {row['faces_in']:,} -> {row['faces_out']:,} faces, "
                  f"{row['passes']} passes, {row['seconds']:.2f} s"
                  + ("" if row["converged"] else " (not converged)")
                  + ("" if ref is None else f"; pymeshlab one iteration {ref:.2f} s"))
    return EXIT_OK


def cmd_devices(args: argparse.Namespace) -> int:
    try:
        from opencl import list_devices

        devices = list_devices()
    except ImportError:
        devices = []
    if not devices:
        print("no OpenCL device (the numpy backend is used)")
    for device in devices:
        print(printable(device))
    return EXIT_OK


def cmd_animate(args: argparse.Namespace) -> int:
    from .animate_cmd import cmd_animate as run

    return run(args)


def cmd_vary(args: argparse.Namespace) -> int:
    from .vary_cmd import cmd_vary as run

    return run(args)


def cmd_gui(args: argparse.Namespace) -> int:
    from app.gui import run_gui

    return run_gui(args.session, demo=args.session is None, allow_outside=args.allow_outside)


def cmd_section(args: argparse.Namespace) -> int:
    from .section_cmd import cmd_section as run

    return run(args)


#: The commands whose session argument may be several sessions (see :mod:`app.batch`).
BATCH_COMMANDS = ("render", "export", "info")

COMMANDS = {
    "render": cmd_render,
    "export": cmd_export,
    "info": cmd_info,
    "validate": cmd_validate,
    "bench": cmd_bench,
    "devices": cmd_devices,
    "section": cmd_section,
    "gui": cmd_gui,
    "animate": cmd_animate,
    "vary": cmd_vary,
}


def _user_errors() -> tuple[type[BaseException], ...]:
    from marble_core.mesh_io import MeshError
    from marble_core.session import MeshPathError, SessionError
    from marble_core.tools import ToolError

    return (SessionError, MeshError, ToolError, MeshPathError)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``marble`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            from app.gui import run_gui

            return run_gui(None, demo=True)
        if args.command in BATCH_COMMANDS:
            from .batch import batch_dispatch

            code = batch_dispatch(args)
            if code is not None:
                return code
        return COMMANDS[args.command](args)
    except CliError as exc:
        print(f"marble: {printable(exc)}", file=sys.stderr)
        return exc.code
    except _user_errors() as exc:
        print(f"marble: {printable(exc)}", file=sys.stderr)
        return EXIT_INVALID
    except KeyboardInterrupt:
        print("marble: interrupted", file=sys.stderr)
        return EXIT_FAILURE
    except Exception as exc:
        from marble_core.render import RenderError

        if isinstance(exc, RenderError | OSError):
            name = getattr(exc, "filename", None)
            prefix = f"{name}: " if name else ""
            text = f"{prefix}{getattr(exc, 'strerror', None) or exc}"
            print(f"marble: {printable(text)}", file=sys.stderr)
            return EXIT_FAILURE
        raise


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
