"""``marble section``: the exact cross section of a session through a plane, as a PNG.

    marble section SESSION --plane PX,PY,PZ,NX,NY,NZ -o slice.png [--size WxH] [--extent L]
                   [--background "#rrggbb"] [--backend auto|opencl|numpy] [--device SEL]

The image is centred on the plane point; its shorter side spans ``2 L`` (default: half the
scene's rest bounding-box diagonal), pixels are square, right and up are the plane's ``u`` and
``v`` of the wave tool's frame rule (:func:`marble_core.section.plane_frame`). Every pixel is
walked backwards through the history with the closed-form inverses (on the OpenCL device when
one works, else in float64 numpy) and coloured by the object it belongs to at rest.

A plane whose first value is negative needs ``=``: ``--plane=-1,0,0,1,0,0``.

:func:`fig5_figure` composes the README's Fig. 5 (slices through the bars of
``assets/sessions/fig5-weld.marble.json``)::

    python -m app.section_cmd --fig5 assets/gallery/fig5-slices.png
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from marble_core.render import png_bytes
from marble_core.text import one_line, printable

from .common import add_allow_outside_option, parse_size, positive_float

__all__ = [
    "add_section_parser",
    "cmd_section",
    "fig5_figure",
    "parse_background",
    "parse_plane",
    "section_walker",
]

EXIT_OK, EXIT_FAILURE, EXIT_INVALID = 0, 1, 2


def parse_plane(text: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """``"PX,PY,PZ,NX,NY,NZ"`` -> (point, normal); a zero or non-finite normal is refused."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 6:
        raise argparse.ArgumentTypeError(
            f"must be 6 comma-separated numbers PX,PY,PZ,NX,NY,NZ, got {len(parts)} in {text!r}"
        )
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be 6 numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"must be finite numbers, got {text!r}")
    point, normal = tuple(values[:3]), tuple(values[3:])
    if not math.hypot(*normal) > 1e-12:
        raise argparse.ArgumentTypeError(f"the normal must be nonzero, got {text!r}")
    return point, normal  # type: ignore[return-value]


def parse_background(text: str) -> tuple[int, int, int]:
    """``"#rrggbb"`` -> RGB."""
    from marble_core.pattern import hex_to_rgb

    try:
        if not all(c in "0123456789abcdefABCDEF" for c in text[1:]):
            raise ValueError(text)
        return hex_to_rgb(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must look like '#rrggbb', got {text!r}") from None


def add_section_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``section`` subcommand to ``marble``'s subparsers; returns its parser."""
    p = subparsers.add_parser(
        "section", help="exact cross section of a session through a plane (PNG)",
        description="Colour a plane by walking every pixel backwards through the history "
                    "with the tools' closed-form inverses (no mesh involved).",
    )
    p.add_argument("session", type=Path)
    p.add_argument("--plane", type=parse_plane, required=True, metavar="PX,PY,PZ,NX,NY,NZ",
                   help="plane point (the image centre) and normal; write --plane=-1,... when "
                        "the first value is negative")
    p.add_argument("-o", "--output", type=Path, required=True, help="output .png")
    add_allow_outside_option(p)
    p.add_argument("--size", type=parse_size, default=(1024, 768),
                   help="WxH (default 1024x768)")
    p.add_argument("--extent", type=positive_float, default=None, metavar="L",
                   help="the shorter side spans 2L (default: half the scene's bounding-box "
                        "diagonal)")
    p.add_argument("--background", type=parse_background, default=(255, 255, 255),
                   metavar="#RRGGBB", help="colour where no object is (default #ffffff)")
    p.add_argument("--backend", choices=("auto", "opencl", "numpy"), default="auto",
                   help="backward walk: OpenCL (float32) when a device works, else numpy "
                        "(float64)")
    p.add_argument("--device", default=None, metavar="SELECTOR",
                   help="OpenCL device, e.g. 0 or 0:1 or a name substring "
                        "(default $MARBLE_OPENCL, else the first GPU, else the first device)")
    p.set_defaults(func=cmd_section)
    return p


def section_walker(name: str = "auto", device: str | None = None) -> tuple[Any, str | None]:
    """``(walker, notice)`` for ``--backend``/``--device``, as ``app.backends.resolve_backend``.

    ``auto`` takes the OpenCL walker when a device works, else numpy with a one-line notice.

    Raises
    ------
    app.backends.BackendError
        ``opencl`` was requested and cannot be used, or ``name`` is unknown.
    """
    from marble_core.section import NumpySectionWalker

    from .backends import BACKEND_NAMES, BackendError

    if name == "numpy":
        return NumpySectionWalker(), None
    if name not in BACKEND_NAMES:
        raise BackendError(f"unknown backend {name!r}: use one of {', '.join(BACKEND_NAMES)}")
    try:
        try:
            from opencl import OpenCLError
            from opencl.section import OpenCLSectionWalker
        except ImportError as exc:  # pyopencl or the ICD loader missing
            raise BackendError(f"OpenCL backend unavailable: {one_line(exc)}") from None
        try:
            return OpenCLSectionWalker(device), None
        except OpenCLError as exc:
            raise BackendError(one_line(exc)) from None
        except Exception as exc:  # pyopencl raises its own error types from the driver
            raise BackendError(f"OpenCL backend failed: {one_line(exc)}") from None
    except BackendError as exc:
        if name == "opencl":
            raise
        return NumpySectionWalker(), f"OpenCL unavailable ({exc}); using the numpy backend"




def cmd_section(args: argparse.Namespace) -> int:
    """Run ``marble section``; returns the exit status (raises ``CliError`` for user errors)."""
    from marble_core.fileutil import atomic_write_bytes
    from marble_core.section import SectionHistory, section_image
    from marble_core.session import load_session

    from .common import CliError, backend_of

    if args.output.suffix.lower() != ".png":
        raise CliError(f"{args.output}: output must be a .png file", EXIT_INVALID)
    from .common import check_output_path

    check_output_path(args.output)
    session = load_session(args.session, allow_outside=args.allow_outside)
    history = SectionHistory.from_session(session)
    walker = backend_of(args, section_walker)
    point, normal = args.plane
    t0 = time.perf_counter()
    image = section_image(history, point, normal, args.size, extent=args.extent,
                          background=args.background, backend=walker)
    seconds = time.perf_counter() - t0
    try:
        atomic_write_bytes(args.output, png_bytes(image, optimize=True))
    except OSError as exc:
        raise CliError(f"{args.output}: {exc.strerror or exc}", EXIT_FAILURE) from None
    w, h = args.size
    print(f"wrote {printable(args.output)} ({w}x{h} section of {len(history.objects)} objects, "
          f"{seconds:.2f} s, {walker.name})")
    return EXIT_OK


# ---------------------------------------------------------------------------------------------
# the README figure


def fig5_figure(
    output: Path,
    session_path: Path | None = None,
    *,
    backend: Any = None,
    length: int = 1000,
) -> np.ndarray:
    """Slices through the five bars of ``fig5-weld`` (0, 1/2, 1, 2, 4 full twists), stacked.

    Each bar (along x, square section of side s) is cut by the plane z = 0 through its axis,
    normal (0, 0, 1); image up is then -x by the frame rule, so each panel is turned a quarter
    turn counter-clockwise to lay the bar along the page (x to the right). Panels are
    ``length`` pixels long and tall enough for the twisted bar's widest chord, s * sqrt(2).

    Returns the composed RGB image (also written to ``output``).
    """
    from PIL import Image, ImageDraw, ImageFont

    from marble_core.fileutil import atomic_write_bytes
    from marble_core.section import section_history, section_image
    from marble_core.session import load_session

    root = Path(__file__).resolve().parents[1]
    path = session_path or root / "assets" / "sessions" / "fig5-weld.marble.json"
    history = section_history(load_session(path))
    bars = sorted(history.objects, key=lambda o: o.shape.center[0])
    bar_len = max(float(o.shape.size[0]) for o in bars)
    side = max(float(o.shape.size[1]) for o in bars)
    pixel = 1.06 * bar_len / length
    height = 2 * math.ceil(0.53 * math.sqrt(2.0) * side / pixel)
    try:
        font = ImageFont.load_default(size=22)
    except TypeError:  # Pillow < 10.1: the fixed bitmap font
        font = ImageFont.load_default()
    label_w, gap, top0 = 190, 14, 16
    sheet = Image.new("RGB", (label_w + length + 16, top0 + len(bars) * (height + gap)),
                      (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for i, obj in enumerate(bars):
        cx = float(obj.shape.center[0])
        img = section_image(history, (cx, 0.0, 0.0), (0.0, 0.0, 1.0), (height, length),
                            extent=0.5 * height * pixel, background=(242, 238, 228),
                            backend=backend)
        top = top0 + i * (height + gap)
        sheet.paste(Image.fromarray(img).transpose(Image.Transpose.ROTATE_90), (label_w, top))
        turns = obj.name.split()[0] if obj.name else "?"
        text = {"0.5": "1/2"}.get(turns, turns)
        unit = "twist" if turns in ("1", "0.5") else "twists"
        draw.text((14, top + height // 2), f"({'abcdefgh'[i % 8]}) {text} {unit}",
                  fill=(40, 40, 40), font=font, anchor="lm")
    atomic_write_bytes(output, png_bytes(np.asarray(sheet), optimize=True))
    return np.asarray(sheet)


def _main(argv: list[str] | None = None) -> int:  # pragma: no cover - figure script
    parser = argparse.ArgumentParser(prog="python -m app.section_cmd")
    parser.add_argument("--fig5", type=Path, required=True, help="output PNG of Fig. 5")
    parser.add_argument("--backend", choices=("auto", "opencl", "numpy"), default="numpy")
    args = parser.parse_args(argv)
    walker, notice = section_walker(args.backend)
    if notice:
        print(notice, file=sys.stderr)
    fig5_figure(args.fig5, backend=walker)
    print(f"wrote {args.fig5}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(_main())
