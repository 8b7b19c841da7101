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
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .animate_cmd import OffscreenRenderer, ProgressBar, run_subcommand
from .cli import (
    EXIT_FAILURE,
    EXIT_OK,
    CliError,
    _add_backend_options,
    add_budget_options,
    budget_of,
    parse_size,
    positive_float,
)

__all__ = [
    "CONTACT_SHEET",
    "LABEL_HEIGHT",
    "NotFinite",
    "add_vary_parser",
    "cmd_vary",
    "contact_sheet",
    "main",
    "rebase_mesh_paths",
    "render_thumbnail",
    "sheet_layout",
    "thumbnail_process_main",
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


class NotFinite(ValueError):  # noqa: N818 - says what is wrong
    """A session does not replay to finite points."""


def render_thumbnail(
    renderer: OffscreenRenderer, session: Any, backend: Any = None, *,
    max_edge: float | None = None,
) -> np.ndarray:
    """Render ``session`` with ``renderer`` (its size), framed like ``marble vary``'s sheet.

    The camera looks along the session's ``view`` (or the three-quarter default) and frames the
    sphere about the model's bounding-box centre that holds every vertex.

    Returns
    -------
    numpy.ndarray
        uint8 ``(height, width, 3)``.

    Raises
    ------
    NotFinite
        The session does not replay to finite points.
    ValueError
        The session cannot be tessellated at ``max_edge``.
    """
    from marble_core.animation import framing_camera
    from marble_core.evaluate import NumpyBackend
    from marble_core.scene import Scene

    scene = Scene.from_session(session, max_edge=max_edge)
    mesh = scene.evaluate(backend or NumpyBackend())
    if not np.all(np.isfinite(mesh.points)):
        raise NotFinite("the session does not replay to finite points")
    renderer.set_mesh(mesh.points, mesh.faces, mesh.colors)
    pts = mesh.points if len(mesh.points) else np.zeros((1, 3))
    bounds = np.array([pts.min(axis=0), pts.max(axis=0)])
    radius = float(np.linalg.norm(pts - bounds.mean(axis=0), axis=1).max())
    w, h = renderer.size
    renderer.set_camera(framing_camera(bounds, session.view, radius=radius,
                                       aspect=w / h))
    return renderer.snapshot()


def thumbnail_process_main(
    texts: Sequence[str], base_dir: str | None, size: tuple[int, int],
    max_edge: float | None, conn: Any,
) -> None:
    """Child-process entry: render session JSON ``texts`` and send them through ``conn``.

    Sends ``("thumb", i, image)`` per session (``("error", i, message)`` for one that fails,
    the others are still rendered), then ``("done", n)``; ``("fatal", message)`` when the
    renderer cannot start. Used by the desktop application's Variations panel, so that VTK's
    off-screen rendering never runs in the GUI process.
    """
    from marble_core.session import loads_session

    try:
        with OffscreenRenderer(tuple(size)) as renderer:
            for i, text in enumerate(texts):
                try:
                    session = loads_session(text, source=f"variant {i + 1}",
                                            base_dir=Path(base_dir) if base_dir else None)
                    conn.send(("thumb", i, render_thumbnail(renderer, session,
                                                            max_edge=max_edge)))
                except Exception as exc:  # noqa: BLE001 - reported per variant
                    conn.send(("error", i, " ".join(str(exc).split()) or type(exc).__name__))
        conn.send(("done", len(texts)))
    except Exception as exc:  # noqa: BLE001 - reported to the parent
        conn.send(("fatal", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


def rebase_mesh_paths(session: Any, out_dir: Path) -> Any:
    """Rewrite relative mesh paths of ``session`` so they resolve from ``out_dir``."""
    from marble_core.session import MeshShape, ObjectStep

    base = session.base_dir
    if base is None:
        return session
    steps = list(session.steps)
    changed = False
    for i, step in enumerate(steps):
        if isinstance(step, ObjectStep) and isinstance(step.shape, MeshShape):
            if Path(step.shape.path).is_absolute():
                continue
            target = os.path.relpath(step.shape.resolve(base).absolute(), out_dir.absolute())
            shape = MeshShape(kind="mesh", path=Path(target).as_posix())
            steps[i] = step.model_copy(update={"shape": shape})
            changed = True
    return session.with_steps(steps) if changed else session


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
    _add_backend_options(p)
    p.set_defaults(handler=cmd_vary)
    return p


def cmd_vary(args: argparse.Namespace) -> int:
    """Run ``marble vary`` (see :func:`add_vary_parser`)."""
    from marble_core.fileutil import atomic_write_bytes
    from marble_core.scene import Scene, check_scene
    from marble_core.session import dumps_session, load_session
    from marble_core.variations import make_variations

    from .cli import _backend

    if args.last < 0:
        raise CliError(f"--last: must be >= 0, got {args.last}")
    out_dir: Path = args.output
    if out_dir.exists() and not out_dir.is_dir():
        raise CliError(f"{out_dir}: exists and is not a folder")
    parent = out_dir.absolute().parent
    if not parent.is_dir():
        raise CliError(f"{out_dir}: folder {str(parent)!r} does not exist", EXIT_FAILURE)

    session = load_session(args.session)
    # the thumbnails are not remeshed; variants keep the session's objects, so one check holds
    checked = check_scene(session, budget=budget_of(args), max_edge=args.max_edge, remesh=False)
    try:  # refuse a resolution that cannot be tessellated before writing anything
        Scene.from_session(session, max_edge=args.max_edge, mesh_cache=checked.meshes)
    except ValueError as exc:
        raise CliError(f"{args.session.name}: {exc}") from None
    variants = make_variations(session, args.count, args.seed, args.strength,
                               append_tool=not args.no_append, last=args.last)
    backend = _backend(args)
    out_dir.mkdir(exist_ok=True)
    names = variant_names(args.session, args.count)
    paths = [out_dir / name for name in names]
    for variant, path in zip(variants, paths, strict=True):
        variant = rebase_mesh_paths(variant, out_dir)
        atomic_write_bytes(path, dumps_session(variant).encode("utf-8"))

    thumb = args.thumb_size
    images = []
    progress = ProgressBar(len(paths), unit="variant")
    with OffscreenRenderer(thumb) as renderer:
        for i, path in enumerate(paths):
            loaded = load_session(path)  # every variant must load and replay
            try:
                images.append(render_thumbnail(renderer, loaded, backend,
                                               max_edge=args.max_edge))
            except NotFinite:
                raise CliError(f"{path.name}: the variant does not replay to finite points",
                               EXIT_FAILURE) from None
            except ValueError as exc:  # e.g. a max_edge that would need too many faces
                raise CliError(f"{path.name}: {exc}") from None
            progress.update(i + 1)
    progress.close()
    sheet = contact_sheet(images, names, thumb)
    buf = io.BytesIO()
    sheet.save(buf, format="PNG")  # no timestamp: the same variants give the same bytes
    atomic_write_bytes(out_dir / CONTACT_SHEET, buf.getvalue())
    cols, rows, size = sheet_layout(len(paths), thumb)
    print(f"wrote {len(paths)} variants of {args.session.name} to {out_dir} and "
          f"{CONTACT_SHEET} ({cols}x{rows}, {size[0]}x{size[1]})")
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """``marble vary ...`` on its own: ``argv`` without the leading ``vary``."""
    return run_subcommand(add_vary_parser, cmd_vary,
                          ["vary", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
