"""``marble vary``: N variations of a session, and a contact sheet of their renders.

``marble vary SESSION -n N [--seed S] [--strength X] -o DIR`` writes ``DIR/NAME-var01.marble.json``
... (``NAME`` is the input's file name without ``.marble.json``) and ``DIR/contact-sheet.png``:
thumbnails in a grid of ``ceil(sqrt(N))`` columns, each labelled with its variant's file name.
The variants come from :func:`marble_core.variations.make_variations`; the same input, seed and
strength give byte-identical session files (no timestamps; relative mesh paths are rewritten
relative to ``DIR``). Every written file is loaded again and replayed before it is rendered.
"""

from __future__ import annotations

import argparse
import io
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from marble_core.text import one_line, printable

from .animate_cmd import ProgressBar, run_subcommand
from .batch import TASK_LOCK, add_cluster_options, uses_dask
from .common import (
    EXIT_FAILURE,
    EXIT_INVALID,
    EXIT_OK,
    CliError,
    add_allow_outside_option,
    add_backend_options,
    add_budget_options,
    budget_of,
    parse_size,
    positive_float,
)
from .offscreen import NotFinite, OffscreenRenderer, render_thumbnail

__all__ = [
    "CONTACT_SHEET",
    "LABEL_HEIGHT",
    "add_vary_parser",
    "cmd_vary",
    "contact_sheet",
    "main",
    "sheet_layout",
    "thumbnail_task",
    "variant_names",
]

#: File name of the contact sheet inside the output folder.
CONTACT_SHEET = "contact-sheet.png"
#: Height in pixels of the label strip under each thumbnail.
LABEL_HEIGHT = 18
MAX_VARIANTS = 999
_LABEL_BACKGROUND = (255, 255, 255)
_LABEL_COLOR = (40, 40, 40)


def variant_names(session_path: Path, n: int) -> list[str]:
    """File names of the ``n`` variants of ``session_path``: ``NAME-var01.marble.json``, ...

    The number has at least two digits (more when ``n`` needs them).
    """
    name = session_path.name
    for suffix in (".marble.json", ".json"):
        if name.lower().endswith(suffix):
            name = name[: -len(suffix)]
            break
    width = max(2, len(str(n)))
    return [f"{name}-var{i + 1:0{width}d}.marble.json" for i in range(n)]


def sheet_layout(n: int, thumb: tuple[int, int]) -> tuple[int, int, tuple[int, int]]:
    """``(columns, rows, (width, height))`` of the contact sheet of ``n`` thumbnails.

    ``columns = ceil(sqrt(n))``, ``rows = ceil(n / columns)``; each cell is the thumbnail with a
    :data:`LABEL_HEIGHT` label strip below it.
    """
    cols = max(1, math.ceil(math.sqrt(n)))
    rows = max(1, math.ceil(n / cols))
    return cols, rows, (cols * thumb[0], rows * (thumb[1] + LABEL_HEIGHT))


def contact_sheet(
    images: Sequence[np.ndarray], labels: Sequence[str], thumb: tuple[int, int]
) -> Any:
    """A PIL image: ``images`` (uint8 ``(h, w, 3)``, ``thumb`` sized) in a labelled grid."""
    from PIL import Image, ImageDraw, ImageFont

    cols, _, size = sheet_layout(len(images), thumb)
    sheet = Image.new("RGB", size, _LABEL_BACKGROUND)
    draw = ImageDraw.Draw(sheet)
    font = ImageFont.load_default()
    w, h = thumb
    for i, (image, label) in enumerate(zip(images, labels, strict=True)):
        x, y = (i % cols) * w, (i // cols) * (h + LABEL_HEIGHT)
        sheet.paste(Image.fromarray(np.asarray(image, dtype=np.uint8)), (x, y))
        text = label
        while len(text) > 4 and draw.textlength(text, font=font) > w - 4:
            text = text[: len(text) - 4] + "..."  # shorten from the end, keep it readable
        tw = draw.textlength(text, font=font)
        draw.text((x + max(2, (w - tw) / 2), y + h + 3), text, fill=_LABEL_COLOR, font=font)
    return sheet


def _strength(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not (math.isfinite(value) and 0 < value <= 1):
        raise argparse.ArgumentTypeError(f"must be in (0, 1], got {text!r}")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if not 1 <= value <= MAX_VARIANTS:
        raise argparse.ArgumentTypeError(f"must be in [1, {MAX_VARIANTS}], got {text!r}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"must be in [0, 2**63), got {text!r}")
    return value


def add_vary_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``vary`` subcommand to ``subparsers`` (of ``marble``'s parser)."""
    p = subparsers.add_parser(
        "vary", help="write N variations of a session and a contact sheet of their renders",
        description="Write N sessions derived from SESSION (the last steps' parameters "
                    "perturbed within their valid ranges, optionally one random tool appended) "
                    "and DIR/contact-sheet.png. The same input and seed give identical files.",
    )
    p.add_argument("session", type=Path)
    p.add_argument("-n", "--count", type=_count, required=True, metavar="N",
                   help="number of variants")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="DIR",
                   help="output folder (created if missing; its parent must exist)")
    add_allow_outside_option(p)
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    p.add_argument("--strength", type=_strength, default=0.5,
                   help="perturbation strength in (0, 1] (default 0.5)")
    p.add_argument("--last", type=int, default=3, metavar="K",
                   help="perturb the last K enabled tool steps (default 3)")
    p.add_argument("--no-append", action="store_true",
                   help="do not append a random tool to each variant")
    p.add_argument("--thumb-size", type=parse_size, default=(256, 192), metavar="WxH",
                   help="thumbnail size (default 256x192)")
    p.add_argument("--max-edge", type=positive_float, default=None, metavar="L",
                   help="tessellation edge length of the renders (default the session's)")
    add_budget_options(p)
    add_backend_options(p)
    add_cluster_options(p)
    p.set_defaults(handler=cmd_vary)
    return p


def cmd_vary(args: argparse.Namespace) -> int:
    """Run ``marble vary`` (see :func:`add_vary_parser`)."""
    from marble_core.fileutil import atomic_write_bytes
    from marble_core.scene import Scene, check_scene
    from marble_core.session import dumps_session, load_session, rebase_mesh_paths
    from marble_core.variations import make_variations

    from .common import backend_of

    if args.last < 0:
        raise CliError(f"--last: must be >= 0, got {args.last}")
    out_dir: Path = args.output
    if out_dir.exists() and not out_dir.is_dir():
        raise CliError(f"{out_dir}: exists and is not a folder")
    parent = out_dir.absolute().parent
    if not parent.is_dir():
        raise CliError(f"{out_dir}: folder {str(parent)!r} does not exist", EXIT_FAILURE)

    session = load_session(args.session, allow_outside=args.allow_outside)
    # the thumbnails are not remeshed; variants keep the session's objects, so one check holds
    checked = check_scene(session, budget=budget_of(args), max_edge=args.max_edge, remesh=False)
    try:  # refuse a resolution that cannot be tessellated before writing anything
        Scene.from_session(session, max_edge=args.max_edge, mesh_cache=checked.meshes)
    except ValueError as exc:
        raise CliError(f"{args.session.name}: {exc}") from None
    variants = make_variations(session, args.count, args.seed, args.strength,
                               append_tool=not args.no_append, last=args.last)
    backend = backend_of(args)
    out_dir.mkdir(exist_ok=True)
    names = variant_names(args.session, args.count)
    paths = [out_dir / name for name in names]
    for variant, path in zip(variants, paths, strict=True):
        variant = rebase_mesh_paths(variant, out_dir)
        atomic_write_bytes(path, dumps_session(variant).encode("utf-8"))

    thumb = args.thumb_size
    images = []
    progress = ProgressBar(len(paths), unit="variant")
    if uses_dask(args):
        images = _thumbnails_on_dask(args, paths, progress)
    else:
        with OffscreenRenderer(thumb) as renderer:
            for i, path in enumerate(paths):
                # Every variant must load and replay. Its mesh paths point back at the meshes
                # the source session named (inside its folder, or allowed), out of the output
                # folder.
                loaded = load_session(path, allow_outside=True)
                try:
                    images.append(render_thumbnail(renderer, loaded, backend,
                                                   max_edge=args.max_edge))
                except NotFinite:
                    raise CliError(f"{path.name}: {_NOT_FINITE}", EXIT_FAILURE) from None
                except ValueError as exc:  # e.g. a max_edge that would need too many faces
                    raise CliError(f"{path.name}: {exc}") from None
                progress.update(i + 1)
    progress.close()
    sheet = contact_sheet(images, names, thumb)
    buf = io.BytesIO()
    sheet.save(buf, format="PNG")  # no timestamp: the same variants give the same bytes
    atomic_write_bytes(out_dir / CONTACT_SHEET, buf.getvalue())
    cols, rows, size = sheet_layout(len(paths), thumb)
    print(f"wrote {len(paths)} variants of {printable(args.session.name)} to "
          f"{printable(out_dir)} and "
          f"{CONTACT_SHEET} ({cols}x{rows}, {size[0]}x{size[1]})")
    return EXIT_OK


_NOT_FINITE = "the variant does not replay to finite points"


def thumbnail_task(session: str, png: str, thumb: tuple[int, int], max_edge: float | None,
                   backend: str, device: str | None) -> dict[str, Any]:
    """Dask task: load variant ``session``, render its thumbnail and write it to ``png``.

    The same steps as ``vary`` in one process (a fresh renderer per task), so the contact sheet
    is byte-identical. Returns ``{"seconds", "error", "code"}``.
    """
    import time

    from marble_core.fileutil import atomic_write_bytes
    from marble_core.render import RenderError, png_bytes
    from marble_core.session import load_session

    from .backends import BackendError, resolve_backend

    t0 = time.perf_counter()
    name = Path(session).name
    error: tuple[str, int] | None = None
    try:
        loaded = load_session(Path(session), allow_outside=True)  # as vary's own loop
    except ValueError as exc:  # SessionError, MeshError: as the command
        error = (str(exc), EXIT_INVALID)
    else:
        try:
            chosen, _ = resolve_backend(backend, device)
            with TASK_LOCK, OffscreenRenderer(tuple(thumb)) as renderer:
                image = render_thumbnail(renderer, loaded, chosen, max_edge=max_edge)
            atomic_write_bytes(png, png_bytes(image))
        except NotFinite:
            error = (f"{name}: {_NOT_FINITE}", EXIT_FAILURE)
        except BackendError as exc:
            error = (str(exc), EXIT_INVALID)
        except (RenderError, OSError) as exc:
            error = (one_line(exc), EXIT_FAILURE)
        except ValueError as exc:
            error = (f"{name}: {exc}", EXIT_INVALID)
    return {"seconds": round(time.perf_counter() - t0, 3),
            "error": None if error is None else error[0],
            "code": None if error is None else error[1]}


def _thumbnails_on_dask(args: argparse.Namespace, paths: Sequence[Path],
                        progress: ProgressBar) -> list[np.ndarray]:
    """The variants' thumbnails, one Dask task each, in ``paths``' order.

    Thumbnails come back as PNG files (lossless) through a hidden work folder in the output
    folder (or ``--shared-dir``), removed at the end. The first variant that failed, in order,
    raises the error the one-process command would have raised.
    """
    import shutil

    from PIL import Image

    from .batch import dask_client, run_calls, stage_session, work_folder

    out_dir: Path = args.output
    done = [0]

    def advance(_i: int, _result: dict[str, Any]) -> None:
        done[0] += 1
        progress.update(done[0])

    with dask_client(args.scheduler, args.workers) as client:
        folder = work_folder(out_dir.absolute(), args.shared_dir, "thumbs")
        try:
            sources = ([stage_session(p, folder, True) for p in paths]
                       if args.shared_dir is not None else list(paths))
            pngs = [folder / f"{i:04d}.png" for i in range(len(paths))]
            calls = [(str(src), str(png), tuple(args.thumb_size), args.max_edge, args.backend,
                      args.device) for src, png in zip(sources, pngs, strict=True)]
            results = run_calls(client, thumbnail_task, calls, advance)
            for result in results:
                if result.get("error") is not None:
                    raise CliError(result["error"], result.get("code") or EXIT_FAILURE)
            images = []
            for png in pngs:
                with Image.open(png) as image:
                    images.append(np.asarray(image.convert("RGB")))
            return images
        finally:
            shutil.rmtree(folder, ignore_errors=True)


def main(argv: Sequence[str] | None = None) -> int:
    """``marble vary ...`` on its own: ``argv`` without the leading ``vary``."""
    return run_subcommand(add_vary_parser, cmd_vary,
                          ["vary", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
