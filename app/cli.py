"""The ``marble`` command line: render, export, inspect and validate sessions; benchmark.

Exit codes: 0 success, 1 failure (e.g. an image cannot be written), 2 invalid input or usage.
User errors print one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from marble_core import __version__
from marble_core.text import printable

from .common import (
    EXIT_FAILURE,
    EXIT_INVALID,
    EXIT_OK,
    EXPORT_SUFFIXES,
    CliError,
    Parser,
    add_allow_outside_option,
    add_backend_options,
    add_budget_options,
    add_remesh_option,
    backend_of,
    parse_size,
    user_errors,
)
from .scene_cmds import cmd_export, cmd_info, cmd_render, cmd_validate

_SESSIONS_HELP = ("a session; several, a quoted glob or a folder run as a Dask batch "
                  "(see --workers, --scheduler)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``marble``."""
    from .batch import add_batch_options

    parser = Parser(prog="marble", description="Marbling-based creative 3D modelling.")
    parser.add_argument("--version", action="version", version=f"marble {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)

    p = sub.add_parser("render", help="render a session to a PNG image (headless)")
    p.add_argument("session", type=Path, nargs="+", help=_SESSIONS_HELP)
    p.add_argument("-o", "--output", type=Path, required=True,
                   help="output .png (a folder DIR for several sessions: DIR/NAME.png)")
    p.add_argument("--size", type=parse_size, default=(1024, 768), help="WxH (default 1024x768)")
    p.add_argument("--transparent", action="store_true", help="transparent background")
    add_allow_outside_option(p)
    add_remesh_option(p)
    add_budget_options(p)
    add_backend_options(p)
    add_batch_options(p)

    p = sub.add_parser("export", help="export all objects of a session into one mesh file")
    p.add_argument("session", type=Path, nargs="+", help=_SESSIONS_HELP)
    p.add_argument("-o", "--output", type=Path, required=True,
                   help="output file: " + ", ".join(EXPORT_SUFFIXES)
                   + " (a folder DIR for several sessions: DIR/NAME.FORMAT)")
    add_allow_outside_option(p)
    add_remesh_option(p)
    add_budget_options(p)
    add_backend_options(p)
    add_batch_options(p, format_flag=True)

    p = sub.add_parser("info", help="per-object statistics of a session")
    p.add_argument("session", type=Path, nargs="+", help=_SESSIONS_HELP)
    p.add_argument("--json", action="store_true",
                   help="machine-readable output (several sessions: one result per line)")
    p.add_argument("-o", "--output", type=Path, default=None, metavar="DIR",
                   help="several sessions: write DIR/NAME.info.json for each")
    add_allow_outside_option(p)
    add_remesh_option(p)
    add_budget_options(p)
    add_backend_options(p)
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
    add_backend_options(p)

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
        print(json.dumps({"batch": run_batch_bench(build_parser(), extra=extra,
                                                         quick=args.quick)}, indent=2))
        return EXIT_OK
    backend = backend_of(args)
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
    except user_errors() as exc:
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
