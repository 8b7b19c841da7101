"""Batch work on dask.distributed: many sessions, variants or frame ranges as independent tasks.

``marble render|export|info SESSIONS... -o DIR`` (several sessions, a glob or a folder) runs one
task per session on a Dask cluster: a running one (``--scheduler ADDRESS``) or a
:class:`~distributed.LocalCluster` of worker processes on this machine (``--workers N``, default
the number of cores), so the same code path runs everywhere. ``marble vary`` and ``marble
animate`` use the same machinery (:func:`dask_client`, :func:`run_calls`) for one variant or one
frame range per task.

A task calls the same function as the single-session command (the command's handler in
:mod:`app.cli`, its printed lines captured), so a batch output is byte-identical to running that
item alone; it returns a small result dict (paths, seconds, an error line), never arrays.

Faults: a task that fails with a user error (invalid session, unwritable output) reports its one
line and the others go on; any other exception is retried (``retries=2``); a worker that dies
mid-task (killed, out of memory) is replaced by its nanny and the task retried, at most
:data:`MAX_RETRIES` times (``distributed.scheduler.allowed-failures``), then reported as failed.
Outputs are written atomically; a batch run again skips outputs newer than their session
(``--force`` redoes them).
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import io
import json
import logging
import os
import secrets
import shutil
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import IO, Any

from marble_core.text import one_line

__all__ = [
    "BATCH_COMMANDS",
    "BATCH_ONLY_OPTIONS",
    "LOCAL_CLUSTER_QUIET",
    "MAX_RETRIES",
    "TASK_LOCK",
    "BatchProgress",
    "add_batch_options",
    "add_cluster_options",
    "batch_dispatch",
    "dask_client",
    "expand_sessions",
    "is_batch_form",
    "output_name",
    "run_batch",
    "run_calls",
    "run_item",
    "session_stem",
    "stage_session",
    "sweep_temporaries",
    "uses_dask",
    "work_folder",
]

#: Retries of a task, for an exception and for a worker that died running it.
MAX_RETRIES = 2
#: The commands with a batch form and the suffix of their outputs (export: ``--format``).
BATCH_COMMANDS = {"render": ".png", "export": None, "info": ".info.json"}
#: The command line's options that only steer the batch (not passed to a task).
BATCH_ONLY_OPTIONS = ("workers", "scheduler", "shared_dir", "force", "format", "batch_json")
_GLOB_CHARS = frozenset("*?[")
#: Held by a task while it runs a command, renders or captures output: VTK's off-screen
#: rendering is not thread-safe and redirecting stdout is process-wide, so a worker started
#: with several threads still runs one item at a time (start workers with ``--nthreads 1``).
TASK_LOCK = threading.Lock()
#: Suffixes that make a missing ``-o`` look like a file, not a batch's folder.
_FILE_SUFFIXES = (".png", ".vtp", ".ply", ".obj", ".stl", ".glb", ".json")
#: No dashboard, and the scheduler's health-check HTTP server on a free port (its default
#: 8787 is often taken by another cluster, which makes Dask warn).
LOCAL_CLUSTER_QUIET: dict[str, Any] = {"scheduler_kwargs": {"dashboard_address": ":0"}}


# ---------------------------------------------------------------------------------------------
# command-line options and the batch form


def _workers(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if not 1 <= value <= 256:
        raise argparse.ArgumentTypeError(f"must be in [1, 256], got {text!r}")
    return value


def add_cluster_options(p: argparse.ArgumentParser) -> None:
    """``--workers``, ``--scheduler`` and ``--shared-dir`` (every command that can use Dask)."""
    p.add_argument("--workers", type=_workers, default=None, metavar="N",
                   help="worker processes of the local Dask cluster (default: the number "
                        "of cores)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="send the tasks to a running Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--shared-dir", type=Path, default=None, metavar="DIR",
                   help="a folder this machine and every worker read and write at the same "
                        "path: inputs are staged there and outputs come back through it")


def add_batch_options(p: argparse.ArgumentParser, *, json_flag: bool = True,
                      format_flag: bool = False) -> None:
    """The options of the batch form of ``render``, ``export`` and ``info``."""
    add_cluster_options(p)
    p.add_argument("--force", action="store_true",
                   help="batch: redo outputs that are complete and newer than their session")
    if json_flag:
        p.add_argument("--json", dest="batch_json", action="store_true",
                       help="batch: print one JSON result object per session")
    if format_flag:
        from .common import EXPORT_SUFFIXES

        p.add_argument("--format", choices=[s[1:] for s in EXPORT_SUFFIXES], default=None,
                       help="batch: the format of DIR/NAME.FORMAT (default vtp)")


def uses_dask(args: argparse.Namespace) -> bool:
    """Whether ``vary``/``animate`` split their work into Dask tasks (asked with an option)."""
    return (getattr(args, "workers", None) is not None
            or getattr(args, "scheduler", None) is not None
            or getattr(args, "shared_dir", None) is not None)


def session_stem(path: Path) -> str:
    """``NAME`` of ``NAME.marble.json`` (or ``NAME.json``, or the name as it is)."""
    name = Path(path).name
    for suffix in (".marble.json", ".json"):
        if name.lower().endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    return name


def output_name(command: str, session: Path, fmt: str | None = None) -> str:
    """The file name of ``session``'s output in a batch of ``command``."""
    suffix = BATCH_COMMANDS[command] or f".{fmt or 'vtp'}"
    return session_stem(session) + suffix


def _has_glob(text: str) -> bool:
    return any(c in _GLOB_CHARS for c in text)


def is_batch_form(sessions: Sequence[Path], output: Path | None) -> bool:
    """Several sessions, a glob, a folder, or an output folder (existing or ending in ``/``)."""
    if len(sessions) > 1:
        return True
    one = sessions[0]
    # A missing name with glob characters is a glob only if it matches something: otherwise
    # the single command says the file is not found, naming it as given.
    if one.is_dir() or (not one.exists() and _has_glob(str(one))
                        and any(True for _ in glob.iglob(str(one)))):
        return True
    if output is None:
        return False
    return output.is_dir() or str(output).endswith(("/", os.sep))


def expand_sessions(patterns: Sequence[Path]) -> list[Path]:
    """The session files named by ``patterns``: files as given, folders' ``*.json`` sorted,
    globs (quoted, so the shell left them) sorted; each path once, in that order.

    Raises
    ------
    CliError
        A folder holds no ``.json`` file, or a glob matches nothing.
    """
    from .common import CliError

    found: list[Path] = []
    for pattern in patterns:
        if pattern.is_dir():
            files = sorted(p for p in pattern.iterdir()
                           if p.name.lower().endswith(".json") and p.is_file())
            if not files:
                raise CliError(f"{pattern}: folder holds no .json session")
            found.extend(files)
        elif not pattern.exists() and _has_glob(str(pattern)):
            files = sorted(Path(p) for p in glob.glob(str(pattern)) if Path(p).is_file())
            if not files:
                raise CliError(f"{pattern}: no file matches")
            found.extend(files)
        else:  # a file, or a missing one: its task reports it
            found.append(pattern)
    seen: set[Path] = set()
    unique = []
    for path in found:
        key = path.absolute()
        if key not in seen:
            seen.add(key)
            unique.append(path)
    return unique


# ---------------------------------------------------------------------------------------------
# the cluster


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None,
                cores: int | None = None) -> Iterator[Any]:
    """A :class:`distributed.Client` of ``scheduler``, else of a new local cluster.

    The local cluster has ``workers`` single-threaded worker processes (default
    ``os.cpu_count()``), no dashboard, and a scheduler that gives up on a task after
    :data:`MAX_RETRIES` worker deaths. A remote scheduler keeps its own setting (see the
    README's *Batch work*). ``cores``: the cores the local workers' libraries share out
    (:func:`worker_environment`; default all of this machine's).
    """
    import dask
    from distributed import Client, LocalCluster

    from .common import EXIT_FAILURE, CliError

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise CliError(f"--scheduler: cannot connect to {scheduler}: "
                           f"{' '.join(str(exc).split())}", EXIT_FAILURE) from None
        try:
            yield client
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    with dask.config.set({"distributed.scheduler.allowed-failures": MAX_RETRIES,
                          # an item can take minutes; never spill or pause a worker for it
                          "distributed.worker.memory.spill": False}):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.CRITICAL,
                               env=worker_environment(n, cores), **LOCAL_CLUSTER_QUIET)
        try:
            client = Client(cluster)
            try:
                yield client
            finally:
                client.close()
        finally:
            cluster.close()


#: Libraries that start a thread per core of their own: Mesa's llvmpipe rasteriser, PoCL's
#: CPU device (two spellings across versions), numba and OpenMP/BLAS.
THREAD_VARIABLES = ("LP_NUM_THREADS", "POCL_MAX_PTHREAD_COUNT", "POCL_CPU_MAX_CU_COUNT",
                    "NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def worker_environment(n_workers: int, cores: int | None = None) -> dict[str, str]:
    """Environment of local worker processes: the cores shared out among them.

    Each worker's renderer, OpenCL device and numba would otherwise use every core, so N
    workers on N cores fight over them (measured: 2 workers rendered the demos 1.44x faster
    than one on 2 cores). A variable the user set is left as it is.
    """
    cores = cores or os.cpu_count() or 1
    share = str(max(1, cores // max(1, n_workers)))
    return {name: share for name in THREAD_VARIABLES if name not in os.environ}


def work_folder(near: Path, shared_dir: Path | None, label: str) -> Path:
    """A new hidden folder for intermediate files: in ``shared_dir`` if given, else in
    ``near`` (a folder the workers see at the same path as this machine)."""
    base = shared_dir if shared_dir is not None else near
    folder = Path(base) / f".marble-{label}-{os.getpid()}-{secrets.token_hex(4)}"
    folder.mkdir(parents=False)
    return folder


def stage_session(path: Path, folder: Path, allow_outside: bool = False) -> Path:
    """Copy session ``path`` into ``folder`` (a ``--shared-dir``), with the mesh files it names.

    The copy's mesh paths point at the copied meshes (relative to ``folder``), so a worker that
    sees only the shared folder replays the same session. ``allow_outside``: the session may
    name meshes outside its folder (``--allow-outside``). Returns the copy's path.

    Raises
    ------
    SessionError
        The session is invalid (reported as that item's error).
    """
    from marble_core.session import MeshShape, ObjectStep, dumps_session, load_session

    session = load_session(path, allow_outside=allow_outside)
    steps = list(session.steps)
    folder = folder / secrets.token_hex(4)  # its own folder: the file keeps its name
    folder.mkdir()
    meshes = folder / "meshes"
    for i, step in enumerate(steps):
        if isinstance(step, ObjectStep) and isinstance(step.shape, MeshShape):
            source = step.shape.resolve(session.base_dir, allow_outside=allow_outside)
            meshes.mkdir(exist_ok=True)
            target = meshes / f"{i}-{source.name}"
            shutil.copyfile(source, target)
            shape = MeshShape(kind="mesh", path=target.relative_to(folder).as_posix())
            steps[i] = step.model_copy(update={"shape": shape})
    staged = folder / Path(path).name
    from marble_core.fileutil import atomic_write_bytes

    atomic_write_bytes(staged, dumps_session(session.with_steps(steps)).encode("utf-8"))
    return staged


# ---------------------------------------------------------------------------------------------
# progress


class BatchProgress:
    """``[####......] 4/10 done, 1 failed, 2 running, 12.5 items/min`` on a terminal.

    Redrawn on every result and once a second by a ticker thread (``running`` from the
    scheduler, via ``running``), only when ``stream`` is a terminal or ``enabled=True``.
    """

    def __init__(self, total: int, stream: IO[str] | None = None, *,
                 enabled: bool | None = None, running: Callable[[], int] | None = None,
                 unit: str = "items", width: int = 24) -> None:
        self.total = total
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled = enabled
        self.done = self.failed = self.skipped = 0
        self.unit = unit
        self.width = width
        self.running = running
        self._start = time.monotonic()
        self._end: float | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._shown = False

    def text(self, running: int) -> str:
        """The bar's line for the counts so far (``done`` includes skipped items; the rate
        counts the items done, not skipped, per minute since the start)."""
        finished = self.done + self.failed
        frac = finished / self.total if self.total else 1.0
        filled = min(self.width, int(frac * self.width))
        end = self._end if self._end is not None else time.monotonic()
        minutes = max(end - self._start, 1e-9) / 60.0
        rate = (self.done - self.skipped) / minutes
        skipped = f", {self.skipped} skipped" if self.skipped else ""
        return (f"[{'#' * filled}{'.' * (self.width - filled)}] {self.done}/{self.total} "
                f"done, {self.failed} failed, {running} running{skipped}, "
                f"{rate:.1f} {self.unit}/min")

    def _draw(self) -> None:
        if not self.enabled:
            return
        running = 0
        if self.running is not None and self._end is None:
            try:
                running = self.running()
            except Exception:  # noqa: BLE001 - a bar must never stop the batch
                running = 0
        with self._lock:
            self.stream.write("\r" + self.text(running) + "\x1b[K")
            self.stream.flush()
            self._shown = True

    def __enter__(self) -> BatchProgress:
        if self.enabled:
            self._draw()
            self._thread = threading.Thread(target=self._tick, daemon=True)
            self._thread.start()
        return self

    def _tick(self) -> None:
        while not self._stop.wait(1.0):
            self._draw()

    def result(self, *, failed: bool = False, skipped: bool = False) -> None:
        """Count one finished item."""
        if failed:
            self.failed += 1
        else:
            self.done += 1
            self.skipped += bool(skipped)
        if self.done + self.failed >= self.total:
            self._end = time.monotonic()
            self._stop.set()  # nothing more to tick (closing the cluster takes seconds)
        self._draw()

    def message(self, line: str) -> None:
        """Print ``line`` on ``stream`` above the bar."""
        with self._lock:
            if self._shown:
                self.stream.write("\r\x1b[K")
            self.stream.write(line + "\n")
            self.stream.flush()
        self._draw()

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self._shown:
            with self._lock:
                self.stream.write("\n")
                self.stream.flush()


def _running_count(client: Any) -> Callable[[], int]:
    def count() -> int:  # a worker's queued tasks count as processing: cap at its threads
        nthreads = client.nthreads()
        return sum(min(len(keys), nthreads.get(worker, 1))
                   for worker, keys in client.processing().items())

    return count


# ---------------------------------------------------------------------------------------------
# submitting tasks




def _failure(exc: BaseException) -> str:
    """The one-line error of a task that raised (after its retries) or kept killing workers."""
    from distributed import KilledWorker

    if isinstance(exc, KilledWorker):
        return (f"its worker died {MAX_RETRIES + 1} times (killed or out of memory); "
                f"not retried again")
    return f"internal error: {type(exc).__name__}: {one_line(exc)}"


def run_calls(
    client: Any,
    fn: Callable[..., dict[str, Any]],
    calls: Sequence[tuple[Any, ...]],
    on_result: Callable[[int, dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Run ``fn(*call)`` for every call as a Dask task; the result dicts in ``calls``' order.

    Each task may be retried :data:`MAX_RETRIES` times; a task that raised after them, or whose
    worker died too often, gives ``{"error": line}``. ``on_result(index, result)`` is called as
    each task finishes (in completion order).
    """
    from distributed import as_completed

    futures = [client.submit(fn, *call, retries=MAX_RETRIES, pure=False) for call in calls]
    index = {f.key: i for i, f in enumerate(futures)}
    results: list[dict[str, Any]] = [{} for _ in calls]
    try:
        for future in as_completed(futures):
            i = index[future.key]
            if future.status == "error":
                result = {"error": _failure(future.exception())}
            else:
                result = future.result()
            results[i] = result
            if on_result is not None:
                on_result(i, result)
    except BaseException:  # interrupted: nothing more to run
        client.cancel(futures)
        raise
    return results


# ---------------------------------------------------------------------------------------------
# the render / export / info task


def _call_command(command: str, ns: argparse.Namespace) -> tuple[str | None, str, str]:
    """Run ``marble COMMAND`` on ``ns`` as :func:`app.cli.main` does, its output captured.

    Returns ``(error line or None, stdout, stderr)``; an unexpected exception propagates (a
    bug: Dask retries it, then reports it).
    """
    from marble_core.render import RenderError

    from .common import CliError, user_errors
    from .scene_cmds import SCENE_COMMANDS as COMMANDS

    out, err = io.StringIO(), io.StringIO()
    error: str | None = None
    with TASK_LOCK, contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            COMMANDS[command](ns)
        except CliError as exc:
            error = str(exc)
        except user_errors() as exc:
            error = str(exc)
        except (RenderError, OSError) as exc:
            name = getattr(exc, "filename", None)
            prefix = f"{name}: " if name else ""
            error = f"{prefix}{getattr(exc, 'strerror', None) or exc}"
    return error, out.getvalue(), err.getvalue()


def run_item(command: str, options: dict[str, Any], session: str, output: str,
             target: str | None = None) -> dict[str, Any]:
    """The task of one session: ``marble COMMAND SESSION -o OUTPUT`` with ``options``.

    ``info`` writes its ``--json`` document to ``output`` (atomically). ``target`` is where the
    client wants the output (when ``output`` is in a shared folder); it is what the result names.
    Returns ``{"session", "output", "seconds", "error", "notice"}``.
    """
    from marble_core.fileutil import atomic_write_bytes

    t0 = time.perf_counter()
    ns = argparse.Namespace(**options)
    ns.session = Path(session)
    ns.command = command
    if command == "info":
        ns.json = True
    else:
        ns.output = Path(output)
    error, stdout, stderr = _call_command(command, ns)
    if error is None and command == "info":
        try:
            atomic_write_bytes(output, stdout.encode("utf-8"))
        except OSError as exc:
            error = f"{output}: {exc.strerror or exc}"
    notice = " ".join(line.removeprefix("marble: ") for line in stderr.splitlines()) or None
    return {"session": session, "output": target or output,
            "seconds": round(time.perf_counter() - t0, 3), "error": error, "notice": notice,
            "worker_pid": os.getpid()}


def sweep_temporaries(outputs: Sequence[Path]) -> int:
    """Remove the temporary files of ``outputs`` left by processes of this machine that are
    gone (a worker killed while it wrote); returns how many."""
    from marble_core.fileutil import remove_stale_temporaries

    return sum(len(remove_stale_temporaries(out)) for out in outputs)


def _up_to_date(output: Path, session: Path) -> bool:
    try:
        return output.stat().st_mtime > session.stat().st_mtime
    except OSError:
        return False


def _move_into(source: Path, target: Path) -> None:
    """Move a finished output from the shared folder to ``target``, atomically."""
    from marble_core.fileutil import atomic_write_bytes, fsync_dir

    try:
        os.replace(source, target)
        fsync_dir(target.parent)
    except OSError:  # another filesystem: copy, then drop the original
        atomic_write_bytes(target, source.read_bytes())
        source.unlink()


def batch_dispatch(args: argparse.Namespace) -> int | None:
    """For ``render``/``export``/``info``: run the batch form and return its exit status, or
    return ``None`` after making ``args.session`` the single session (the command as before)."""
    sessions: list[Path] = list(args.session)
    output = getattr(args, "output", None)
    if not (is_batch_form(sessions, output) or (args.command == "info" and output is not None)):
        given = [f"--{name.replace('_', '-').removeprefix('batch-')}" for name in BATCH_ONLY_OPTIONS
                 if getattr(args, name, None) not in (None, False)]
        if given:
            from .common import CliError

            verb = "is" if len(given) == 1 else "are"
            raise CliError(f"{args.command}: {', '.join(given)} {verb} only for several "
                           f"sessions, a glob or a folder with -o DIR")
        args.session = sessions[0]
        return None
    return run_batch(args.command, args)


def run_batch(command: str, args: argparse.Namespace, *,
              stdout: IO[str] | None = None, stderr: IO[str] | None = None) -> int:
    """The batch form of ``command``: one Dask task per session, outputs in ``-o DIR``."""
    from .common import EXIT_FAILURE, EXIT_OK, CliError

    stdout = stdout or sys.stdout
    stderr = stderr or sys.stderr
    out_dir: Path | None = getattr(args, "output", None)
    if out_dir is None:
        raise CliError(f"{command}: several sessions need -o DIR (the output folder)")
    if out_dir.exists() and not out_dir.is_dir():
        raise CliError(f"{out_dir}: several sessions need -o DIR, a folder; this is a file")
    if not out_dir.exists() and out_dir.suffix.lower() in _FILE_SUFFIXES:
        raise CliError(f"{out_dir}: several sessions need -o DIR, a folder; this names a "
                       f"{out_dir.suffix} file")
    if not out_dir.absolute().parent.is_dir():
        raise CliError(f"{out_dir}: folder {str(out_dir.absolute().parent)!r} does not exist",
                       EXIT_FAILURE)
    shared: Path | None = getattr(args, "shared_dir", None)
    if shared is not None and not shared.is_dir():
        raise CliError(f"--shared-dir: {shared} is not a folder", EXIT_FAILURE)
    sessions = expand_sessions(args.session)
    outputs = [out_dir / output_name(command, s, getattr(args, "format", None))
               for s in sessions]
    by_name: dict[str, Path] = {}
    for session, out in zip(sessions, outputs, strict=True):
        if out.name in by_name:
            raise CliError(f"{session}: same output name {out.name!r} as {by_name[out.name]}")
        by_name[out.name] = session
    out_dir.mkdir(exist_ok=True)
    options = {k: v for k, v in vars(args).items()
               if k not in BATCH_ONLY_OPTIONS and k not in ("session", "output")}
    as_json = bool(getattr(args, "batch_json", False)
                   or (command == "info" and getattr(args, "json", False)))
    force = bool(getattr(args, "force", False))
    t0 = time.perf_counter()
    counts = {"written": 0, "skipped": 0, "failed": 0}

    def report(result: dict[str, Any], progress: BatchProgress) -> None:
        failed = result.get("error") is not None
        counts["failed" if failed else "skipped" if result.get("skipped") else "written"] += 1
        if as_json:
            line = {k: result.get(k) for k in ("session", "output", "seconds", "error",
                                                "notice")}
            stdout.write(json.dumps({**line, "skipped": bool(result.get("skipped"))}) + "\n")
            stdout.flush()
        elif failed:
            name, error = Path(result["session"]).name, result["error"]
            progress.message(f"marble: {error}" if name in error else f"marble: {name}: {error}")
        progress.result(failed=failed, skipped=bool(result.get("skipped")))

    todo: list[int] = []
    with contextlib.ExitStack() as stack:
        progress = stack.enter_context(BatchProgress(len(sessions), stderr))
        for i, (session, out) in enumerate(zip(sessions, outputs, strict=True)):
            if not force and _up_to_date(out, session):
                report({"session": str(session), "output": str(out), "seconds": 0.0,
                        "error": None, "skipped": True}, progress)
            else:
                todo.append(i)
        if todo:
            client = stack.enter_context(dask_client(args.scheduler, args.workers))
            stage = None
            if shared is not None:
                stage = work_folder(shared, shared, command)
                stack.callback(shutil.rmtree, stage, True)
            calls = []
            staged_errors: dict[int, str] = {}
            for i in todo:
                session, out = sessions[i], outputs[i]
                if stage is None:
                    calls.append((command, options, str(session), str(out), None))
                    continue
                try:
                    staged = stage_session(session, stage,
                                           getattr(args, "allow_outside", False))
                except Exception as exc:  # noqa: BLE001 - reported as that item's error
                    staged_errors[i] = one_line(exc)
                    staged = session
                calls.append((command, options, str(staged), str(stage / out.name), str(out)))
            progress.running = _running_count(client)
            for i, message in staged_errors.items():
                report({"session": str(sessions[i]), "output": str(outputs[i]),
                        "seconds": 0.0, "error": message}, progress)
            live = [k for k, i in enumerate(todo) if i not in staged_errors]

            def done(k: int, result: dict[str, Any]) -> None:
                i = todo[live[k]]
                result = {**result, "session": str(sessions[i]), "output": str(outputs[i])}
                if stage is not None and result.get("error") is None:
                    _move_into(stage / outputs[i].name, outputs[i])
                report(result, progress)

            run_calls(client, run_item, [calls[k] for k in live], done)
    if args.scheduler is None:  # workers of this machine: a dead one's pid is gone here
        sweep_temporaries(outputs)
    seconds = time.perf_counter() - t0
    summary = (f"{command}: {len(sessions)} sessions to {out_dir}: {counts['written']} "
               f"written, {counts['skipped']} skipped, {counts['failed']} failed "
               f"({seconds:.1f} s)")
    if counts["failed"]:
        print(f"marble: {summary}", file=stderr)
        return EXIT_FAILURE
    print(summary, file=stderr if as_json else stdout)
    return EXIT_OK
