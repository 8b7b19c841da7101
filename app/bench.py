"""``marble bench``: deformation throughput of the backends, measured side by side."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from marble_core.evaluate import DeformBackend, NumpyBackend
from marble_core.tools import Comb, Line, Shell, SphereInsertion, Tool, Vortex, Wave, Weld

__all__ = ["BUNNY_CASES", "bunny_case", "mixed_tools", "bench_deform", "bench_resident",
           "run_batch_bench", "run_bench", "run_remesh_bench"]


def mixed_tools(k: int, seed: int = 0) -> list[Tool]:
    """``k`` tools cycling through every type and variant, with random placements."""
    rng = np.random.default_rng(seed)
    makers = [
        lambda a, m: Line(a, m, alpha=0.3, lam=0.4),
        lambda a, m: Comb(a, m, alpha=0.2, lam=0.3, spacing=0.4),
        lambda a, m: Comb(a, m, alpha=0.2, lam=0.3, spacing=0.4, layout="rake"),
        lambda a, m: Shell(a, m, radius=0.6, alpha=0.8, lam=0.3),
        lambda a, m: Vortex(a, m, radius=0.6, alpha=0.8, lam=0.3, shape="cylindrical"),
        lambda a, m: Wave(a, m, amplitude=(0.05, 0.04), frequency=(6.0, 5.0)),
        lambda a, m: Weld(a, m, twist=1.0),
        lambda a, m: Line(a, m, alpha=0.3, lam=0.5, decay="hyperbolic"),
        lambda a, m: Shell(a, m, radius=0.5, alpha=0.6, lam=0.3, shape="cylindrical"),
        lambda a, m: SphereInsertion(a, 0.2),
        lambda a, m: Vortex(a, m, radius=0.4, alpha=0.6, lam=0.4),
        lambda a, m: Wave(a, m, amplitude=(0.05,), frequency=(8.0,), pattern="rings"),
    ]
    tools = []
    for i in range(k):
        a = tuple(rng.uniform(-0.5, 0.5, 3))
        m = tuple(rng.normal(size=3))
        tools.append(makers[i % len(makers)](a, m))
    return tools


def bench_points(n: int, seed: int = 1) -> np.ndarray:
    """``n`` points on and around the unit sphere."""
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True) * rng.uniform(0.8, 1.2, (n, 1))


def bench_deform(
    backend: DeformBackend, tools: Sequence[Tool], points: np.ndarray, *, repeat: int = 3
) -> float:
    """Best wall time of ``repeat`` full-history evaluations (seconds)."""
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        backend.deform(tools, points)
        best = min(best, time.perf_counter() - t0)
    return float(best)


def bench_resident(backend: Any, tools: Sequence[Tool], points: np.ndarray, *,
                   repeat: int = 3) -> float | None:
    """Best wall time of one launch on device-resident points (the interactive path: the
    backend's evaluator re-evaluates the whole history from its rest checkpoint), or ``None``
    where the backend has no ``evaluator``."""
    make = getattr(backend, "evaluator", None)
    if make is None:
        return None
    ev = make(points, checkpoint_every=max(1, len(tools)), max_checkpoints=1)
    ev.set_tools(tools)
    queue = getattr(backend, "queue", None)
    if queue is None:
        return None
    best = np.inf
    ev.replay()  # untimed: allocates the output buffer
    queue.finish()
    for _ in range(max(repeat, 5)):  # a launch takes milliseconds: more tries, less noise
        t0 = time.perf_counter()
        ev.replay()
        queue.finish()
        best = min(best, time.perf_counter() - t0)
    return float(best)


def run_bench(
    backends: Sequence[DeformBackend] | None = None,
    *,
    sizes: Sequence[int] = (100_000, 1_000_000, 4_000_000),
    tool_counts: Sequence[int] = (1, 10, 50),
    repeat: int = 3,
    cold_build: bool = True,
) -> dict[str, Any]:
    """Measure every backend on every (V, K) in one run; returns the ``--json`` document."""
    backends = list(backends or [NumpyBackend()])
    rows = []
    for v in sizes:
        pts = bench_points(v)
        for k in tool_counts:
            tools = mixed_tools(k)
            for backend in backends:
                if backend.name != "numpy":
                    backend.deform(tools, pts)  # first call per size allocates device buffers
                reps = repeat if v * k <= 10_000_000 else 1
                seconds = bench_deform(backend, tools, pts, repeat=reps)
                row = {
                    "backend": backend.name,
                    "vertices": v,
                    "tools": k,
                    "seconds": round(seconds, 6),
                    "evals_per_s": round(v * k / seconds, 1),
                }
                if backend.name != "numpy":
                    res = bench_resident(backend, tools, pts, repeat=reps)
                    if res is not None:
                        row["resident_evals_per_s"] = round(v * k / res, 1)
                device = getattr(backend, "device_name", None)
                if device:
                    row["device"] = device
                rows.append(row)
    doc: dict[str, Any] = {"deform": rows}
    builds = {b.name: b.build_seconds for b in backends if getattr(b, "build_seconds", None)}
    if builds:
        doc["build_s"] = builds
        if "opencl" in builds and cold_build:
            doc["cold_build_s"] = {"opencl": measure_cold_build()}
    return doc


def measure_cold_build() -> float | None:
    """Build + first launch in a fresh process with an empty PoCL kernel cache (seconds).

    In-process numbers are warm: PoCL caches compiled kernels on disk (``POCL_CACHE_DIR``).
    """
    import os
    import subprocess
    import sys
    import tempfile

    code = "from opencl import OpenCLBackend; print(OpenCLBackend().build_seconds)"
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "POCL_CACHE_DIR": cache}
        result = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                                text=True, timeout=300)
    try:
        return round(float(result.stdout.strip().splitlines()[-1]), 4)
    except (ValueError, IndexError):
        return None


ROOT = Path(__file__).resolve().parents[1]
BUNNY_MESH = ROOT / "tests" / "data" / "models" / "bunny-closed.obj"


def pymeshlab_seconds(vertices: np.ndarray, faces: np.ndarray, target: float) -> float | None:
    """One iteration of pymeshlab's isotropic explicit remeshing (None without pymeshlab)."""
    try:
        import pymeshlab
    except ImportError:
        return None
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int32)))
    value = getattr(pymeshlab, "PureValue", None) or pymeshlab.AbsoluteValue
    start = time.perf_counter()
    ms.meshing_isotropic_explicit_remeshing(iterations=1, targetlen=value(target))
    return time.perf_counter() - start


def bunny_vortex_case() -> tuple[Any, list[Tool], float]:
    """The bunny and a cylindrical vortex through its body (axis vertical through its centroid).

    Returns the mesh (vertices and faces), the tools and the ``max_edge`` (1% of the
    bounding-box diagonal, about twice the scan's mean edge, so the detail is kept).
    """
    return bunny_case("vortex")


#: Bunny cases of the remesh bench (and tests): tools placed relative to its bounding box.
BUNNY_CASES = ("vortex", "vortex+weld", "line+vortex")


def bunny_case(name: str) -> tuple[Any, list[Tool], float]:
    """The closed bunny under one of :data:`BUNNY_CASES`: ``vortex`` (a cylindrical vortex
    through its body, axis vertical through the centroid), ``vortex+weld`` (then a weld whose
    axis runs through the body front to back, half a turn across it) or ``line+vortex`` (a line
    across the body, then the vortex along the up axis). Returns mesh, tools, ``max_edge``."""
    from marble_core.mesh_io import read_mesh

    mesh = read_mesh(BUNNY_MESH)
    v = mesh.vertices
    diag = float(np.linalg.norm(v.max(0) - v.min(0)))
    centre = tuple(v.mean(0))
    vortex = Vortex(point=centre, direction=(0, 1, 0), radius=0.3 * diag, alpha=0.06 * diag,
                    lam=0.9, shape="cylindrical")
    tools: list[Tool]
    if name == "vortex":
        tools = [vortex]
    elif name == "vortex+weld":
        tools = [vortex, Weld(point=centre, direction=(1, 0, 0), twist=float(np.pi / diag))]
    elif name == "line+vortex":
        tools = [Line(point=centre, direction=(1, 0, 0), alpha=0.08 * diag, lam=0.3), vortex]
    else:
        raise ValueError(f"unknown bunny case {name!r}; choose from {', '.join(BUNNY_CASES)}")
    return mesh, tools, 0.01 * diag


def small_tools_session(n: int, *, singular: bool = False, seed: int = 0,
                        max_edge: float = 0.05, max_vertices: int | None = None) -> Any:
    """A unit sphere under ``n`` small tools pressed at random points on and near it (the
    memory cases of the remesh bench): lines, combs, shells and spherical vortices in turn,
    each reaching about a tenth of the radius; ``singular``: spherical vortices only, strong
    enough that each one centred on the surface swirls it without bound, so refinement runs to
    ``max_vertices`` (the session's, 2,000,000 by default). Returns a ``Session``."""
    import json

    from marble_core.session import loads_session

    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(n, 3))
    centres *= rng.uniform(0.9, 1.1, (n, 1)) / np.linalg.norm(centres, axis=1, keepdims=True)
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    steps: list[dict[str, Any]] = [{"type": "object", "color": "#d94f70", "shape": {
        "kind": "sphere", "center": [0, 0, 0], "radius": 1.0}}]
    for i, (c, m) in enumerate(zip(centres.tolist(), axes.tolist(), strict=True)):
        kind = "vortex" if singular else ("line", "comb", "shell", "vortex")[i % 4]
        if kind in ("line", "comb"):
            step = {"type": kind, "point": c, "direction": m, "alpha": 0.01, "lambda": 0.05}
            if kind == "comb":
                step["spacing"] = 0.1
        else:
            step = {"type": kind, "shape": "spherical", "point": c, "direction": m,
                    "radius": 0.05, "alpha": 0.5 if singular else 0.05,
                    "lambda": 0.1 if singular else 0.02}
        steps.append(step)
    remesh: dict[str, Any] = {"max_edge": max_edge}
    if max_vertices is not None:
        remesh["max_vertices"] = max_vertices
    return loads_session(json.dumps({"format": "marble-session", "version": 1,
                                     "remesh": remesh, "steps": steps}))


#: Cases of many small tools (rows of the remesh bench): name, tool count, singular.
SMALL_TOOL_CASES = (("sphere + 5,000 small tools", 5000, False),
                    ("sphere + 2,500 singular swirls", 2500, True))


def remesh_bunny_case(backend: DeformBackend | None = None, case: str = "vortex"
                      ) -> tuple[Any, list[Tool], Any, Any]:
    """Remesh :func:`bunny_case`; returns the mesh, tools, settings and the result."""
    mesh, tools, settings, _, res = _remesh_bunny(backend or NumpyBackend(), case=case)
    return mesh, tools, settings, res


class PollClock:
    """A ``cancel`` callback that never cancels and records the longest gap between polls.

    The gap bounds how long a cancellation waits (the remesher's "cancellable within 100 ms").
    """

    def __init__(self) -> None:
        self.last: float | None = None
        self.max_gap = 0.0

    def __call__(self) -> bool:
        now = time.perf_counter()
        if self.last is not None:
            self.max_gap = max(self.max_gap, now - self.last)
        self.last = now
        return False


def _remesh_bunny(backend: DeformBackend, cancel: Callable[[], bool] | None = None,
                  case: str = "vortex") -> tuple[Any, list[Tool], Any, np.ndarray, Any]:
    """:func:`remesh_bunny_case`, also returning the unremeshed deformed points."""
    from marble_core.remesh import RemeshSettings, remesh

    mesh, tools, max_edge = bunny_case(case)
    deformed = np.asarray(backend.deform(tools, mesh.vertices), dtype=np.float64)

    def evaluate(p: np.ndarray, owner: np.ndarray) -> np.ndarray:
        return np.asarray(backend.deform(tools, p), dtype=np.float64)

    settings = RemeshSettings(max_edge=max_edge)
    res = remesh(mesh.vertices, deformed, mesh.faces, np.zeros(len(mesh.vertices), np.int32),
                 evaluate, settings, cancel=cancel)
    return mesh, tools, settings, deformed, res


def numba_compile_seconds() -> dict[str, float | None]:
    """The remesher's compile time with an empty numba cache, and its cache load time, each in
    a fresh process (``NUMBA_CACHE_DIR`` a new folder; the second process finds the first's
    cache there)."""
    import os
    import subprocess
    import sys
    import tempfile

    code = "from marble_core.remesh import warm_up; print(warm_up())"
    out: dict[str, float | None] = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for key in ("compile_seconds", "load_seconds"):
            result = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                                    text=True, timeout=600)
            try:
                out[key] = round(float(result.stdout.strip().splitlines()[-1]), 3)
            except (ValueError, IndexError):
                out[key] = None
    return out


class PeakMemory:
    """Peak resident memory of this process over a block, in MB above its start (Linux: the
    kernel's high-water mark, reset through ``/proc/self/clear_refs``; None elsewhere)."""

    def __enter__(self) -> PeakMemory:
        self.start = self._rss("VmRSS")
        try:
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")
        except OSError:
            self.start = None
        self.peak_mb: float | None = None
        return self

    def __exit__(self, *exc: Any) -> None:
        peak = self._rss("VmHWM")
        if self.start is not None and peak is not None:
            self.peak_mb = round((peak - self.start) / 1024, 1)

    @staticmethod
    def _rss(field: str) -> float | None:
        try:
            with open("/proc/self/status") as f:
                for line in f:
                    if line.startswith(field + ":"):
                        return float(line.split()[1])  # kB
        except OSError:
            return None
        return None


def run_remesh_bench(backend: DeformBackend | None = None, *, quick: bool = False,
                     reference: bool = True, compile_times: bool = True
                     ) -> list[dict[str, Any]]:
    """Adaptive remeshing to convergence vs one pymeshlab iteration, side by side.

    Cases: every bundled demo at its own ``max_edge`` and the bunny cases of
    :data:`BUNNY_CASES` (``quick``: the rose at 0.1 only). Each row: ``case``, ``faces_in``,
    ``faces_out``, ``splits``, ``collapses``, ``flips``, ``ops_per_face`` (edits per output
    face: churn), ``passes``, ``seconds``, ``reference_seconds`` (one pymeshlab isotropic
    iteration at target length ``max_edge`` on the same unremeshed deformed mesh; None without
    pymeshlab), ``ratio`` (seconds / reference_seconds), ``compile_seconds`` and
    ``load_seconds`` (numba, fresh processes; the same for every row), ``peak_mb`` (peak
    resident memory above the start of the remesh), ``converged``, ``cores`` (singular cores
    untangled), ``tangled`` (tangles left, reported) and ``max_poll_gap_ms`` (the longest time
    between two polls of ``cancel``).
    """
    import glob
    import os

    from app.demos import DEMO_SESSION
    from marble_core.remesh import warm_up
    from marble_core.scene import Scene
    from marble_core.scene_remesh import remesh_scene
    from marble_core.session import load_session

    backend = backend or NumpyBackend()
    compiled = numba_compile_seconds() if compile_times and not quick else {
        "compile_seconds": None, "load_seconds": None}
    warm_up()  # this process: load the cache before timing
    if quick:
        sessions = [(DEMO_SESSION, {"max_edge": 0.1})]
    else:
        pattern = os.path.join(os.path.dirname(DEMO_SESSION), "*.marble.json")
        sessions = [(path, {}) for path in sorted(glob.glob(pattern))]
    rows = []
    for path, kw in sessions:
        scene = Scene.from_session(load_session(path), **kw)
        mesh = scene.evaluate(backend)
        clock = PollClock()
        with PeakMemory() as mem:
            res = remesh_scene(scene, backend, mesh=mesh, cancel=clock)
        ref = pymeshlab_seconds(mesh.points, mesh.faces, scene.max_edge) if reference else None
        name = os.path.basename(str(path)).split(".")[0]
        rows.append(_remesh_row(name, mesh.faces, res, ref, clock, mem.peak_mb, compiled))
    if not quick:
        for case in BUNNY_CASES:
            clock = PollClock()
            with PeakMemory() as mem:
                bunny, _, settings, deformed, res = _remesh_bunny(backend, clock, case)
            ref = (pymeshlab_seconds(deformed, bunny.faces, settings.max_edge) if reference
                   else None)
            rows.append(_remesh_row(f"bunny-closed + {case}", bunny.faces, res, ref, clock,
                                    mem.peak_mb, compiled))
        for name, count, singular in SMALL_TOOL_CASES:
            scene = Scene.from_session(small_tools_session(count, singular=singular))
            mesh = scene.evaluate(backend)
            clock = PollClock()
            with PeakMemory() as mem:
                res = remesh_scene(scene, backend, mesh=mesh, cancel=clock)
            # (No reference where refinement runs to max_vertices: pymeshlab would remesh a
            # different, unresolved surface.)
            ref = (pymeshlab_seconds(mesh.points, mesh.faces, scene.max_edge)
                   if reference and not singular else None)
            rows.append(_remesh_row(name, mesh.faces, res, ref, clock, mem.peak_mb, compiled))
    return rows


def _remesh_row(case: str, faces_in: np.ndarray, res: Any, ref: float | None,
                clock: PollClock, peak_mb: float | None, compiled: dict[str, float | None]
                ) -> dict[str, Any]:
    ops = int(res.splits + res.collapses + res.flips)
    return {
        "case": case,
        "faces_in": int(len(faces_in)),
        "faces_out": int(len(res.faces)),
        "splits": int(res.splits),
        "collapses": int(res.collapses),
        "flips": int(res.flips),
        "ops_per_face": round(ops / max(len(res.faces), 1), 2),
        "passes": int(res.passes),
        "seconds": round(float(res.seconds), 4),
        "reference_seconds": None if ref is None else round(ref, 4),
        "ratio": None if not ref else round(float(res.seconds) / ref, 2),
        **compiled,
        "peak_mb": peak_mb,
        "converged": bool(res.converged),
        "stopped_by_max_vertices": bool(res.stopped_by_max_vertices),
        "cores": int(res.cores),
        "tangled": int(res.tangled),
        "max_poll_gap_ms": round(clock.max_gap * 1e3, 1),
    }


def _warm_worker() -> str:
    """Import what a render task needs and load the remesher's compiled kernels (untimed)."""
    import pyvista  # noqa: F401

    import app.scene_cmds  # noqa: F401
    from marble_core.remesh import warm_up

    warm_up()
    return "ok"


def run_batch_bench(parser: Any, workers: Sequence[int] = (1, 2), *, copies: int = 4,
                    extra: Sequence[str] = (), quick: bool = False) -> dict[str, Any]:
    """``marble render`` of every bundled demo ``copies`` times, as a Dask batch on a local
    cluster of each worker count in ``workers``; items per second and the speed-up.

    ``parser``: ``marble``'s argument parser (the options as ``render`` parses them);
    ``extra`` are more ``render`` options (e.g. ``--backend numpy``); ``quick``: one copy of
    each demo, ``--no-remesh`` at 160x120 (a smoke test). Each cluster's workers import and
    load the remesher's kernels before the clock starts; the time is from the first
    submission to the last result. The rows: the first worker count with every core for its
    libraries, one worker on one core's worth of threads, then the other counts sharing the
    cores out. Returns ``{"items", "options", "rows": [{"workers", "threads_each", "seconds",
    "items_per_s", "failed"}], "speedup", "scaling", "load_average"}``: ``speedup`` against
    the first row, ``scaling`` against the single-core one.
    """
    import glob
    import os
    import tempfile

    from app.batch import BATCH_ONLY_OPTIONS, dask_client, output_name, run_calls, run_item

    if quick:
        copies, extra = 1, [*extra, "--no-remesh", "--size", "160x120"]
    folder = Path(__file__).resolve().parents[1] / "assets" / "sessions"
    demos = sorted(glob.glob(str(folder / "*.marble.json")))
    # the options exactly as `marble render` parses them (every default included)
    options = vars(parser.parse_args(["render", demos[0], "-o", "x.png", *extra]))
    options = {k: v for k, v in options.items()
               if k not in ("session", "output", *BATCH_ONLY_OPTIONS)}
    rows = []
    # Rows: 1 worker whose renderer and OpenCL use every core, 1 worker on one core's worth of
    # threads (the baseline of the scaling), then each worker count sharing the cores out.
    cores = os.cpu_count() or 1
    configs = [(workers[0], None), (1, 1), *[(n, None) for n in workers[1:]]]
    with tempfile.TemporaryDirectory(prefix="marble-batch-bench-") as tmp:
        for i, (n, pinned) in enumerate(configs):
            out = Path(tmp) / f"w{i}"
            out.mkdir()
            calls = [("render", options, demo,
                      str(out / f"{k}-{output_name('render', Path(demo))}"), None)
                     for k in range(copies) for demo in demos]
            with dask_client(None, n, cores=pinned) as client:
                client.run(_warm_worker)
                t0 = time.perf_counter()
                results = run_calls(client, run_item, calls)
                seconds = time.perf_counter() - t0
            failed = [r["error"] for r in results if r.get("error") is not None]
            threads = max(1, (pinned or cores) // n)
            rows.append({"workers": n, "threads_each": threads, "seconds": round(seconds, 2),
                         "items_per_s": round(len(calls) / seconds, 3), "failed": failed})
    base = rows[0]["items_per_s"]
    single = rows[1]["items_per_s"]
    shared = [r for i, r in enumerate(rows) if i != 1]
    return {
        "items": len(demos) * copies,
        "options": list(extra),
        "rows": rows,
        # against one worker using every core: what a batch gains on this machine
        "speedup": {str(r["workers"]): round(r["items_per_s"] / base, 2) for r in shared},
        # against one worker on one core: how the batch scales with the workers
        "scaling": {str(r["workers"]): round(r["items_per_s"] / single, 2) for r in shared},
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }
