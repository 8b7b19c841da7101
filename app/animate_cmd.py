"""``marble animate``: a session's history as a film (MP4 or GIF), each step growing in turn.

The frames are planned and evaluated by :mod:`marble_core.animation` (the incremental evaluator
re-evaluates only the growing step of each frame) and rendered with one off-screen VTK plotter
(:class:`app.offscreen.OffscreenRenderer`) whose points and normals are updated in place. The
camera frames the union of all frames' bounds, so it never jumps; an optional turntable orbit of
the final model follows. MP4 is encoded with imageio-ffmpeg (libx264, yuv420p), GIF with
imageio's pillow plugin. The film is written to a temporary file beside the target and renamed
over it, so a failure never leaves a partial file.

Every frame is adaptively remeshed by default, as ``render`` remeshes a still (each frame starts
from the previous frame's remesh, so a frame costs what its growing step changed);
``--no-remesh`` (or the session's ``remesh.enabled: false``) renders every frame on the fixed
tessellation (``--max-edge``, default the session's ``remesh.max_edge``), a fast preview.
``--remesh-timeout`` bounds each frame's remesh: past it the command stops with an error and
writes nothing.

With ``--progress-json`` the command reports on stdout one JSON object per line, for a
program driving it (the desktop application's Export Animation dialog): ``{"event": "start",
"frames": N, ...}``, ``{"event": "progress", "frame": k, "frames": N}`` after every frame and
``{"event": "done", "path": ..., "frames": N, ...}`` (see :class:`JsonProgress`); SIGTERM then
stops it cleanly (the temporary file is removed, exit status 1).

This module also holds pieces shared with ``marble vary``: :class:`ProgressBar` and
:func:`run_subcommand` (run one subcommand outside ``app.cli``); the renderer is
:class:`app.offscreen.OffscreenRenderer`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from marble_core.fileutil import atomic_path
from marble_core.render import png_bytes
from marble_core.text import one_line, printable

from .batch import add_cluster_options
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
    positive_int,
)
from .offscreen import OffscreenRenderer

__all__ = [
    "ANIMATION_SUFFIXES",
    "JsonProgress",
    "ProgressBar",
    "add_animate_parser",
    "cmd_animate",
    "film_range_task",
    "frame_name",
    "main",
    "run_subcommand",
    "write_frames",
]

ANIMATION_SUFFIXES = (".mp4", ".gif")
#: Most frames per second accepted by ``--fps``.
MAX_FPS = 240


# ---------------------------------------------------------------------------------------------
# progress and atomic output


class ProgressBar:
    """A one-line progress bar, ``[#####.....]  50% frame 30/60``, redrawn with ``\\r``.

    Drawn only when ``stream`` is a terminal (or ``enabled=True``), so piped or captured output
    stays clean.

    Parameters
    ----------
    total : int
        Number of items.
    stream : file, optional
        Default ``sys.stderr``.
    enabled : bool, optional
        Force on or off (default: ``stream.isatty()``).
    width : int
        Characters inside the brackets.
    unit : str
        Word before the counter.
    """

    def __init__(
        self,
        total: int,
        stream: IO[str] | None = None,
        *,
        enabled: bool | None = None,
        width: int = 30,
        unit: str = "frame",
    ) -> None:
        self.total = max(int(total), 0)
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled = enabled
        self.width = width
        self.unit = unit
        self._shown = False

    @staticmethod
    def format(done: int, total: int, width: int = 30, unit: str = "frame") -> str:
        """The bar's text for ``done`` of ``total`` items."""
        frac = done / total if total else 1.0
        filled = min(width, int(frac * width))
        return f"[{'#' * filled}{'.' * (width - filled)}] {frac * 100:3.0f}% {unit} {done}/{total}"

    def update(self, done: int) -> None:
        """Show that ``done`` items are finished."""
        if self.enabled:
            self.stream.write("\r" + self.format(done, self.total, self.width, self.unit))
            self.stream.flush()
            self._shown = True

    def close(self) -> None:
        """End the line (if anything was drawn)."""
        if self.enabled and self._shown:
            self.stream.write("\n")
            self.stream.flush()
            self._shown = False


class JsonProgress:
    """Machine-readable progress: one JSON object per line (``--progress-json``).

    Has :class:`ProgressBar`'s interface (``update``, ``close``) plus :meth:`event`. Every line
    is flushed at once, so a reading process sees it immediately.

    Parameters
    ----------
    total : int
        Number of frames.
    stream : file, optional
        Default ``sys.stdout``.
    """

    def __init__(self, total: int, stream: IO[str] | None = None) -> None:
        self.total = max(int(total), 0)
        self.stream = stream if stream is not None else sys.stdout

    def event(self, name: str, **fields: Any) -> None:
        """Write ``{"event": name, **fields}`` as one line."""
        self.stream.write(json.dumps({"event": name, **fields}) + "\n")
        self.stream.flush()

    def update(self, done: int) -> None:
        """``done`` frames are finished."""
        self.event("progress", frame=int(done), frames=self.total)

    def close(self) -> None:
        """Nothing to end (each line is complete)."""


@contextlib.contextmanager
def _sigterm_interrupts(enabled: bool):
    """While active (and ``enabled``), SIGTERM raises :class:`KeyboardInterrupt` (clean stop)."""
    if not enabled:
        yield
        return

    def interrupt(_signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGTERM, interrupt)
    except ValueError:  # not the main thread: leave the default
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


# ---------------------------------------------------------------------------------------------
# the film


def _frame_sink(path: Path, suffix: str, fps: float):
    """An object with ``append(image)`` and ``close()`` writing MP4 or GIF frames to ``path``."""
    import imageio.v2 as imageio_v2
    import imageio.v3 as iio

    if suffix == ".mp4":
        writer = imageio_v2.get_writer(
            str(path), format="FFMPEG", mode="I", fps=fps, codec="libx264",
            pixelformat="yuv420p", quality=8, macro_block_size=2, ffmpeg_log_level="error",
            output_params=["-movflags", "+faststart"],
        )

        class _Mp4:
            def append(self, image: np.ndarray) -> None:
                writer.append_data(image)

            def close(self) -> None:
                writer.close()

        return _Mp4()

    duration = 1000.0 / fps
    file = iio.imopen(str(path), "w", extension=".gif", plugin="pillow")

    class _Gif:
        def append(self, image: np.ndarray) -> None:
            file.write(image, is_batch=False, duration=duration, loop=0)

        def close(self) -> None:
            file.close()

    return _Gif()


def write_frames(
    frames: Any,
    path: Path,
    *,
    fps: float,
    size: tuple[int, int],
    progress: ProgressBar | JsonProgress | None = None,
) -> int:
    """Encode ``frames`` (an iterable of uint8 ``(H, W, 3)`` images of ``size`` = (W, H)) to
    ``path`` atomically, at ``fps`` frames per second; ``progress`` is advanced per frame.

    The format is chosen by the suffix (``.mp4`` or ``.gif``). Note that a GIF stores a run
    of identical consecutive frames as one longer frame (pillow merges them).

    Returns
    -------
    int
        Number of frames written.
    """
    suffix = Path(path).suffix.lower()
    if suffix not in ANIMATION_SUFFIXES:
        raise ValueError(f"unsupported animation format {suffix!r}")
    count = 0
    with atomic_path(Path(path)) as tmp:
        sink = _frame_sink(tmp, suffix, fps)
        try:
            for image in frames:
                if image.shape != (size[1], size[0], 3):
                    raise ValueError(f"frame {count} has shape {image.shape}, expected "
                                     f"{(size[1], size[0], 3)}")
                sink.append(image)
                count += 1
                if progress is not None:
                    progress.update(count)
        finally:
            try:
                sink.close()
            finally:
                close = getattr(frames, "close", None)
                if close is not None:  # a generator: release its renderer now
                    close()
                if progress is not None:
                    progress.close()
    return count


class _RendererState:
    """What the frame loop has sent to the renderer, kept without rendering.

    Frames before a range's first are evaluated (and remeshed) but not drawn; at the range's
    first frame :meth:`apply` hands the renderer the mesh, colours and camera that the whole
    film's loop would have left in it, so the range's frames are those of the whole film.
    """

    def __init__(self) -> None:
        self.points: np.ndarray | None = None
        self.faces: np.ndarray | None = None
        self.rgba: np.ndarray | None = None
        self.camera: Mapping[str, Any] | None = None

    def set_mesh(self, points: np.ndarray, faces: np.ndarray, rgba: np.ndarray) -> None:
        self.points, self.faces, self.rgba = points, faces, rgba

    def set_points(self, points: np.ndarray) -> None:
        if self.faces is not None and len(self.faces):  # as the renderer: no mesh, no-op
            self.points = points

    def set_colors(self, rgba: np.ndarray) -> None:
        if self.faces is not None and len(self.faces):
            self.rgba = rgba

    def set_camera(self, camera: Mapping[str, Any]) -> None:
        self.camera = camera

    def apply(self, renderer: OffscreenRenderer) -> None:
        """Put this state into ``renderer``."""
        if self.faces is not None:
            renderer.set_mesh(self.points, self.faces, self.rgba)
        if self.camera is not None:
            renderer.set_camera(self.camera)


def _announced(states: Any, on_frame: Callable[[int], None] | None) -> Any:
    """``states``, calling ``on_frame(i)`` before frame ``i`` is made (evaluated, remeshed)."""
    if on_frame is None:
        yield from states
        return
    iterator = iter(states)
    try:
        i = 0
        while True:
            on_frame(i)
            try:
                state = next(iterator)
            except StopIteration:
                return
            yield state
            i += 1
    finally:
        close = getattr(iterator, "close", None)
        if close is not None:
            close()


def render_animation(
    scene: Any,
    plan: Any,
    backend: Any,
    size: tuple[int, int],
    *,
    view: Any = None,
    remesh: bool = False,
    cancel: Callable[[], bool] | None = None,
    frame_range: tuple[int, int] | None = None,
    on_frame: Callable[[int], None] | None = None,
) -> Any:
    """Yield the rendered frames of ``plan`` (uint8 images), framing the union of all frames.

    Evaluates the history three times (cheap: one tool per frame): for the bounds, for the
    radius of the sphere about their centre that holds every frame, and to render. With
    ``remesh`` every frame is adaptively remeshed (:func:`~marble_core.animation.
    remeshed_frames`; ``cancel`` is polled by the remesher); the framing uses the fixed
    tessellation, whose vertices lie on the same surfaces.

    ``frame_range=(start, stop)`` yields only those frames, identical to the whole film's: the
    frames before ``start`` are still evaluated and, with ``remesh``, remeshed (each frame's
    remesh starts from the previous one), but not drawn. ``on_frame(i)`` is called before
    frame ``i`` is made.
    """
    from marble_core.animation import (
        evaluate_frames,
        frame_bounds,
        frame_radius,
        framing_camera,
        orbit_camera,
        remeshed_frames,
    )

    mesh = scene.rest_mesh()
    bounds = frame_bounds(evaluate_frames(scene, plan, backend, mesh=mesh))
    radius = frame_radius(evaluate_frames(scene, plan, backend, mesh=mesh), bounds.mean(axis=0))
    camera = framing_camera(bounds, view, aspect=size[0] / size[1], radius=radius)
    offsets = np.cumsum([0] + [len(o.rest_vertices) for o in scene.objects])
    base_rgba = _opaque(mesh.colors)
    start, stop = frame_range if frame_range is not None else (0, plan.n_frames)
    frames = plan.frames[:stop]
    states = (remeshed_frames(scene, plan, backend, cancel=cancel, frames=frames) if remesh
              else evaluate_frames(scene, plan, backend, mesh=mesh, frames=frames))
    with OffscreenRenderer(size) as real:
        renderer: Any = real if start == 0 else _RendererState()
        renderer.set_camera(camera)
        alpha_dirty = False
        for index, state in enumerate(_announced(states, on_frame)):
            n = state.n_points
            if state.faces is not None:  # a remeshed frame: its own triangles and colours
                faces, rgba = state.faces, _opaque(state.colors)
                appearing = state.owner == state.appearing
            else:
                faces, rgba = mesh.faces[: state.n_faces], base_rgba[:n]
                appearing = np.zeros(n, dtype=bool)
                if state.appearing is not None:
                    appearing[offsets[state.appearing]:offsets[state.appearing + 1]] = True
            if state.appearing is not None:
                rgba = rgba.copy()
                rgba[appearing, 3] = max(1, round(255 * state.opacity))
            if state.topology_changed:
                renderer.set_mesh(state.points, faces, rgba)
            else:
                renderer.set_points(state.points)
                if state.appearing is not None or alpha_dirty:
                    renderer.set_colors(rgba)
            alpha_dirty = state.appearing is not None
            if state.frame.segment is None:
                renderer.set_camera(orbit_camera(camera, state.frame.azimuth))
            if index < start:
                continue
            if renderer is not real:  # the range's first frame: draw from here on
                real.set_camera(camera)
                renderer.apply(real)
                renderer = real
            yield renderer.snapshot()


def _opaque(colors: np.ndarray) -> np.ndarray:
    """RGBA of RGB ``colors``, fully opaque."""
    return np.concatenate([colors, np.full((len(colors), 1), 255, np.uint8)], axis=1)


# ---------------------------------------------------------------------------------------------
# command line


def _fps(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not (math.isfinite(value) and 0 < value <= MAX_FPS):
        raise argparse.ArgumentTypeError(f"must be in (0, {MAX_FPS}], got {text!r}")
    return value


def _seconds(*, allow_zero: bool) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
            bound = ">= 0" if allow_zero else "> 0"
            raise argparse.ArgumentTypeError(f"must be a number {bound}, got {text!r}")
        return value

    return parse


def add_animate_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``animate`` subcommand to ``subparsers`` (of ``marble``'s parser)."""
    from marble_core.animation import EASINGS

    p = subparsers.add_parser(
        "animate", help="render the history growing, step by step, to an MP4 or GIF",
        description="Render the session's history as a film: each enabled step grows from "
                    "zero to its full strength, objects appear at their creation step, "
                    "optionally followed by a turntable orbit of the final model.",
    )
    p.add_argument("session", type=Path)
    p.add_argument("-o", "--output", type=Path, required=True, help="output .mp4 or .gif")
    add_allow_outside_option(p)
    p.add_argument("--size", type=parse_size, default=(640, 480),
                   help="WxH (default 640x480; MP4 needs even sizes)")
    p.add_argument("--fps", type=_fps, default=24.0, help="frames per second (default 24)")
    p.add_argument("--seconds-per-step", type=_seconds(allow_zero=False), default=1.0,
                   metavar="S", help="duration of each step (default 1)")
    p.add_argument("--turntable", type=_seconds(allow_zero=True), default=0.0,
                   metavar="SECONDS", help="then orbit the final model for SECONDS (default 0)")
    p.add_argument("--easing", choices=tuple(EASINGS), default="smoothstep",
                   help="how each step's strength grows (default smoothstep)")
    p.add_argument("--max-edge", type=positive_float, default=None, metavar="L",
                   help="tessellation edge length (default the session's remesh.max_edge)")
    p.add_argument("--no-remesh", action="store_true",
                   help="render every frame on the fixed tessellation (fast; default: each "
                        "frame adaptively remeshed unless the session disables remeshing)")
    p.add_argument("--remesh-timeout", type=positive_float, default=300.0, metavar="SECONDS",
                   help="stop with an error when one frame's remesh takes longer "
                        "(default 300)")
    add_budget_options(p)
    p.add_argument("--progress-json", action="store_true",
                   help="report progress on stdout as JSON lines (for programs); SIGTERM "
                        "then stops cleanly")
    add_backend_options(p)
    add_cluster_options(p)
    p.add_argument("--frames-per-task", type=positive_int, default=None, metavar="K",
                   help="with --workers/--scheduler: frames per Dask task (default: the "
                        "frames split evenly over the workers)")
    p.set_defaults(handler=cmd_animate)
    return p


class _FrameDeadline:
    """A remesher's ``cancel`` that gives each frame ``seconds`` from when it is asked for."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.frame = 0
        self.start = time.monotonic()

    def __call__(self) -> bool:
        return time.monotonic() - self.start > self.seconds

    def frames(self, images: Any) -> Any:
        """``images``, the clock restarted before each next frame is made."""
        iterator = iter(images)
        try:
            while True:
                self.start = time.monotonic()
                try:
                    image = next(iterator)
                except StopIteration:
                    return
                yield image
                self.frame += 1
        finally:
            close = getattr(iterator, "close", None)
            if close is not None:
                close()


def cmd_animate(args: argparse.Namespace) -> int:
    """Run ``marble animate`` (see :func:`add_animate_parser`).

    With ``--workers``/``--scheduler``/``--shared-dir`` the frames are rendered as Dask tasks,
    one frame range each (:func:`film_range_task`), and encoded here in order.
    """
    from marble_core.remesh import RemeshCancelled

    from .batch import uses_dask
    from .common import backend_of, check_output_path, remeshing

    out: Path = args.output
    suffix = out.suffix.lower()
    if suffix not in ANIMATION_SUFFIXES:
        raise CliError(f"{out}: unsupported format {out.suffix!r}; use .mp4 or .gif")
    width, height = args.size
    if suffix == ".mp4" and (width % 2 or height % 2):
        raise CliError(f"--size: MP4 (H.264, yuv420p) needs an even width and height, "
                       f"got {width}x{height}")
    folder = out.parent if str(out.parent) else Path(".")
    if not folder.is_dir():
        raise CliError(f"{out}: folder {str(folder)!r} does not exist", EXIT_FAILURE)
    check_output_path(out)
    session, scene, plan = _film_plan(args)
    backend = backend_of(args)
    as_json = bool(getattr(args, "progress_json", False))
    progress: ProgressBar | JsonProgress
    if as_json:
        progress = JsonProgress(plan.n_frames)
        progress.event("start", frames=plan.n_frames, size=[width, height], fps=args.fps,
                       steps=len(plan.segments), pid=os.getpid())
    else:
        progress = ProgressBar(plan.n_frames)
    remesh = remeshing(args, session)
    deadline = _FrameDeadline(args.remesh_timeout)
    with _sigterm_interrupts(as_json):
        if uses_dask(args):
            count = _film_on_dask(args, plan, progress)
        else:
            frames = render_animation(scene, plan, backend, (width, height),
                                      view=session.view, remesh=remesh, cancel=deadline)
            try:
                count = write_frames(deadline.frames(frames), out, fps=args.fps,
                                     size=(width, height), progress=progress)
            except RemeshCancelled:
                raise CliError(_timeout_message(args, deadline.frame), EXIT_FAILURE) from None
    if isinstance(progress, JsonProgress):
        progress.event("done", path=str(out), frames=count, size=[width, height],
                       seconds=plan.duration)
    else:
        print(f"wrote {printable(out)} ({count} frames, {width}x{height}, "
              f"{plan.duration:.3g} s at {args.fps:g} fps, {len(plan.segments)} steps)")
    return EXIT_OK


def _timeout_message(args: argparse.Namespace, frame: int) -> str:
    return (f"{args.session.name}: remeshing frame {frame + 1} took longer than "
            f"{args.remesh_timeout:g} s (--remesh-timeout); nothing written (--no-remesh "
            f"renders the fixed tessellation)")


def _film_plan(args: argparse.Namespace) -> tuple[Any, Any, Any]:
    """``(session, scene, plan)`` of ``animate``'s arguments (the same on every worker)."""
    from marble_core.animation import plan_animation
    from marble_core.scene import Scene, check_scene
    from marble_core.session import load_session

    from .common import remeshing

    session = load_session(args.session, allow_outside=getattr(args, "allow_outside", False))
    checked = check_scene(session, budget=budget_of(args), max_edge=args.max_edge,
                          remesh=remeshing(args, session))
    try:
        scene = Scene.from_session(session, max_edge=args.max_edge, mesh_cache=checked.meshes)
    except ValueError as exc:  # e.g. a max_edge that would need too many faces
        raise CliError(f"{args.session.name}: {exc}") from None
    if not scene.objects:
        raise CliError(f"{args.session.name}: the session has no objects to animate")
    try:
        plan = plan_animation(scene, fps=args.fps, seconds_per_step=args.seconds_per_step,
                              turntable_seconds=args.turntable, easing=args.easing)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if plan.n_frames == 0:
        raise CliError(f"{args.session.name}: nothing to animate (no enabled steps)")
    return session, scene, plan


def frame_name(index: int) -> str:
    """File name of frame ``index`` (from 0) in a distributed film's work folder."""
    return f"frame-{index:06d}.png"


def film_range_task(options: dict[str, Any], start: int, stop: int, folder: str
                    ) -> dict[str, Any]:
    """Dask task: :func:`_film_range` while holding :data:`app.batch.TASK_LOCK` (VTK)."""
    from .batch import TASK_LOCK

    with TASK_LOCK:
        return _film_range(options, start, stop, folder)


def _film_range(options: dict[str, Any], start: int, stop: int, folder: str
                ) -> dict[str, Any]:
    """Render frames ``start`` to ``stop - 1`` of the film to PNGs in ``folder``.

    ``options`` are ``animate``'s arguments. The range re-runs the film from frame 0 without
    drawing the frames before ``start`` (with remeshing, each frame's remesh starts from the
    previous one's), so its frames are byte-identical to the whole film's. Returns
    ``{"frames", "seconds", "error", "code"}``.
    """
    from marble_core.fileutil import atomic_write_bytes
    from marble_core.remesh import RemeshCancelled
    from marble_core.render import RenderError

    from .backends import BackendError, resolve_backend
    from .common import remeshing

    t0 = time.perf_counter()
    args = argparse.Namespace(**options)
    deadline = _FrameDeadline(args.remesh_timeout)

    def restart(i: int) -> None:
        deadline.frame, deadline.start = i, time.monotonic()

    count = 0
    try:
        session, scene, plan = _film_plan(args)
        backend, _ = resolve_backend(args.backend, args.device)
        remesh = remeshing(args, session)
        frames = render_animation(scene, plan, backend, tuple(args.size), view=session.view,
                                  remesh=remesh, cancel=deadline, frame_range=(start, stop),
                                  on_frame=restart)
        for i, image in enumerate(frames, start):
            atomic_write_bytes(Path(folder) / frame_name(i), png_bytes(image))
            count += 1
    except RemeshCancelled:
        return _range_error(_timeout_message(args, deadline.frame), EXIT_FAILURE, t0)
    except (CliError, BackendError) as exc:
        return _range_error(str(exc), getattr(exc, "code", EXIT_INVALID), t0)
    except (RenderError, OSError) as exc:
        return _range_error(one_line(exc), EXIT_FAILURE, t0)
    except ValueError as exc:  # SessionError, MeshError, ToolError
        return _range_error(str(exc), EXIT_INVALID, t0)
    return {"frames": count, "seconds": round(time.perf_counter() - t0, 3), "error": None}


def _range_error(message: str, code: int, t0: float) -> dict[str, Any]:
    return {"frames": 0, "seconds": round(time.perf_counter() - t0, 3), "error": message,
            "code": code}




def _film_on_dask(args: argparse.Namespace, plan: Any,
                  progress: ProgressBar | JsonProgress) -> int:
    """Render ``plan``'s frames as Dask tasks (one frame range each) and encode them in order.

    Ranges hold ``--frames-per-task`` frames (default: the frames split evenly over the
    cluster's worker threads). Frames go through a hidden work folder beside the output (or
    in ``--shared-dir``), removed at the end.
    """
    import shutil

    from PIL import Image

    from .batch import BatchProgress, dask_client, run_calls, stage_session, work_folder

    out: Path = args.output
    n = plan.n_frames
    options = {k: v for k, v in vars(args).items() if k != "handler"}
    with dask_client(args.scheduler, args.workers) as client:
        threads = max(1, sum(client.nthreads().values()))
        per_task = args.frames_per_task or max(1, math.ceil(n / threads))
        ranges = [(a, min(a + per_task, n)) for a in range(0, n, per_task)]
        folder = work_folder(out.absolute().parent, args.shared_dir, "frames")
        try:
            if args.shared_dir is not None:
                options["session"] = stage_session(args.session, folder, args.allow_outside)
            bar = BatchProgress(len(ranges), enabled=False if isinstance(progress, JsonProgress)
                                else None, unit="ranges")
            with bar:
                results = run_calls(
                    client, film_range_task,
                    [(options, a, b, str(folder)) for a, b in ranges],
                    lambda _i, r: bar.result(failed=r.get("error") is not None))
            for result in results:  # the first range that failed, as the whole film would
                if result.get("error") is not None:
                    raise CliError(result["error"], result.get("code", EXIT_FAILURE))
            size = tuple(args.size)

            def frames() -> Any:
                for i in range(n):
                    with Image.open(folder / frame_name(i)) as image:
                        yield np.asarray(image.convert("RGB"))

            return write_frames(frames(), out, fps=args.fps, size=size, progress=progress)
        finally:
            shutil.rmtree(folder, ignore_errors=True)


# ---------------------------------------------------------------------------------------------
# running a subcommand on its own (before, or besides, app.cli's wiring)


def run_subcommand(
    add_parser: Callable[[Any], argparse.ArgumentParser],
    handler: Callable[[argparse.Namespace], int],
    argv: Sequence[str] | None,
) -> int:
    """Parse ``argv`` for one subcommand and run it with ``marble``'s error handling.

    ``argv`` starts with the subcommand's name (e.g. ``["animate", "s.marble.json", ...]``).
    Exit codes and one-line messages are those of :func:`app.cli.main`.
    """
    from marble_core.mesh_io import MeshError
    from marble_core.render import RenderError
    from marble_core.session import MeshPathError, SessionError
    from marble_core.tools import ToolError

    from .common import Parser

    parser = Parser(prog="marble")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    add_parser(sub)
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help(sys.stderr)
            return EXIT_INVALID
        return handler(args)
    except CliError as exc:
        print(f"marble: {printable(exc)}", file=sys.stderr)
        return exc.code
    except (SessionError, MeshError, ToolError, MeshPathError) as exc:
        print(f"marble: {printable(exc)}", file=sys.stderr)
        return EXIT_INVALID
    except KeyboardInterrupt:
        print("marble: interrupted", file=sys.stderr)
        return EXIT_FAILURE
    except (RenderError, OSError) as exc:
        name = getattr(exc, "filename", None)
        prefix = f"{name}: " if name else ""
        text = f"{prefix}{getattr(exc, 'strerror', None) or exc}"
        print(f"marble: {printable(text)}", file=sys.stderr)
        return EXIT_FAILURE


def main(argv: Sequence[str] | None = None) -> int:
    """``marble animate ...`` on its own: ``argv`` without the leading ``animate``."""
    return run_subcommand(add_animate_parser, cmd_animate,
                          ["animate", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
