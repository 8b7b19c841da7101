"""Benchmark: OpenCL vs the numpy reference, printed as JSON lines.

Rows (one JSON object per line)::

    {"backend": "numpy"|"opencl", "mode": ..., "device": ..., "vertices": V, "tools": K,
     "seconds": s, "evals_per_s": V*K/s, "cpu_s": c, "evals_per_cpu_s": V*K/c}

``mode`` is ``"deform"`` (the full ``backend.deform(tools, points)`` call: float64 in and out,
conversion and transfers included) or ``"resident"`` (OpenCL only: one launch on points
already on the device, as the incremental evaluator does; kernel time plus launch overhead).
Then one ``{"build_s": ..., "build_warm_s": ...}`` row (cold: a fresh process with an empty
PoCL kernel cache; warm: program cached by PoCL) and one ``{"launch_overhead_ms": ...,
"deform_overhead_ms": ...}`` row (a launch on 16 points, and a whole ``deform`` of one point).

Usage::

    python benchmarks/bench_opencl.py [--quick] [--device SELECTOR] [--no-numpy]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.bench import bench_points, mixed_tools  # noqa: E402
from marble_core.evaluate import NumpyBackend  # noqa: E402
from opencl import OpenCLBackend  # noqa: E402


def _best(fn, repeat: int) -> tuple[float, float]:
    """Best wall time and best process CPU time (PoCL's threads included) of ``repeat`` runs."""
    best, cpu = np.inf, np.inf
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        best = min(best, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return float(best), float(cpu)


def _row(backend: str, mode: str, device: str, v: int, k: int, t: tuple[float, float]) -> dict:
    seconds, cpu = t
    return {"backend": backend, "mode": mode, "device": device, "vertices": v, "tools": k,
            "seconds": round(seconds, 6), "evals_per_s": round(v * k / seconds, 1),
            "cpu_s": round(cpu, 6), "evals_per_cpu_s": round(v * k / max(cpu, 1e-9), 1)}


def cold_build_seconds(device: str | None) -> float:
    """Backend construction in a fresh process with an empty PoCL kernel cache."""
    root = str(Path(__file__).resolve().parents[1])
    code = (f"import sys; sys.path.insert(0, {root!r}); from opencl import OpenCLBackend; "
            f"print(OpenCLBackend({device!r}).build_seconds)")
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, POCL_CACHE_DIR=cache)
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                             text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes only")
    parser.add_argument("--device", default=None, help="OpenCL selector (default $MARBLE_OPENCL)")
    parser.add_argument("--no-numpy", action="store_true", help="skip the numpy rows")
    args = parser.parse_args(argv)

    sizes = (20_000, 100_000) if args.quick else (100_000, 1_000_000, 4_000_000)
    counts = (1, 10) if args.quick else (1, 10, 50)
    print(json.dumps({"loadavg": [round(x, 2) for x in os.getloadavg()],
                      "cpus": os.cpu_count()}), flush=True)
    cl_backend = OpenCLBackend(args.device)
    device = cl_backend.device_name
    ref = NumpyBackend()
    for v in sizes:
        pts = bench_points(v)
        for k in counts:
            tools = mixed_tools(k)
            reps = 3 if v * k <= 10_000_000 else 1
            if not args.no_numpy:
                s = _best(lambda: ref.deform(tools, pts), reps)  # noqa: B023
                print(json.dumps(_row("numpy", "deform", "cpu", v, k, s)), flush=True)
            cl_backend.deform(tools, pts)  # warm the scratch buffers
            s = _best(lambda: cl_backend.deform(tools, pts), 3)  # noqa: B023
            print(json.dumps(_row("opencl", "deform", device, v, k, s)), flush=True)
            ev = cl_backend.evaluator(pts)
            ev.set_tools(tools)
            src, dst = ev._checkpoints[0], ev._new_buffer()

            def resident() -> None:
                cl_backend.launch(ev._layout, src, dst, ev._birth_buf,  # noqa: B023
                                  ev._record_buf, 0, k)  # noqa: B023
                cl_backend.queue.finish()

            resident()  # untimed: the first write to dst faults its pages in
            s = _best(resident, 5)
            print(json.dumps(_row("opencl", "resident", device, v, k, s)), flush=True)
            del ev

    warm = OpenCLBackend(args.device).build_seconds
    print(json.dumps({"build_s": round(cold_build_seconds(args.device), 4),
                      "build_warm_s": round(warm, 4), "device": device}), flush=True)

    tiny = bench_points(16)
    tools = mixed_tools(1)
    ev = cl_backend.evaluator(tiny)
    ev.set_tools(tools)
    src, dst = ev._checkpoints[0], ev._new_buffer()
    n = 300
    t0 = time.perf_counter()
    for _ in range(n):
        cl_backend.launch(ev._layout, src, dst, ev._birth_buf, ev._record_buf, 0, 1)
        cl_backend.queue.finish()
    launch = (time.perf_counter() - t0) / n
    one = bench_points(1)
    t0 = time.perf_counter()
    for _ in range(n):
        cl_backend.deform(tools, one)
    whole = (time.perf_counter() - t0) / n
    drag = []
    for i in range(50):
        t0 = time.perf_counter()
        ev.set_tools(mixed_tools(1, seed=i))
        drag.append(time.perf_counter() - t0)
    print(json.dumps({"launch_overhead_ms": round(launch * 1e3, 4),
                      "deform_overhead_ms": round(whole * 1e3, 4),
                      "evaluator_update_ms_16_points": round(float(np.median(drag)) * 1e3, 4),
                      "device": device}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
