"""Side-by-side kernel profiling on a shared machine (CPU time, not only wall time).

Builds each given kernel source (default: the current ``opencl/kernels/marble.cl``) with the
given option sets, launches it on device-resident points (``app.bench.bench_points``) with
``app.bench.mixed_tools(K)`` records, and prints one JSON line per (source, options, V, K)
with the best wall time and the best process CPU time (PoCL's worker threads belong to this
process, so ``time.process_time`` counts the kernel's work even when other processes compete
for the cores). Variants are interleaved round by round so that load changes hit all alike.

A source ``X.cl`` with a sibling ``X.records.py`` (a copy of an older ``opencl/records.py``)
is built and fed with that module's layout and ``pack_tools``, so an older kernel can be timed
beside the current one after a record layout change.

Usage::

    python benchmarks/profile_kernel.py [--src A.cl --src B.cl] [--opts "-DGROUPS=2"]
        [--local 64] [-V 1000000] [-K 1 -K 10 -K 50] [--rounds 5]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import pyopencl as cl

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.bench import bench_points, mixed_tools  # noqa: E402
from opencl.backend import SPAN, VARIANT_OPTIONS, build_program  # noqa: E402
from opencl.device import select_device  # noqa: E402
from opencl.records import layout_defines, pack_tools  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--src", action="append", default=None)
    ap.add_argument("--opts", action="append", default=None,
                    help="extra build options (one set per flag)")
    ap.add_argument("--local", action="append", type=int, default=None)
    ap.add_argument("--span", type=int, default=SPAN["vector"],
                    help="vertices per work-item (LANES*GROUPS)")
    ap.add_argument("-V", action="append", type=int, default=None)
    ap.add_argument("-K", action="append", type=int, default=None)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--tool", action="append", type=int, default=None,
                    help="repeat only mixed_tools(12)[i] K times (per-tool cost); may repeat")
    args = ap.parse_args(argv)
    srcs = args.src or [str(ROOT / "opencl" / "kernels" / "marble.cl")]
    optsets = args.opts or [""]
    locals_ = args.local or [64]
    sizes = args.V or [1_000_000]
    counts = args.K or [1, 10, 50]

    dev = select_device(None)
    ctx = cl.Context([dev])
    queue = cl.CommandQueue(ctx)
    print(json.dumps({"loadavg": [round(x, 2) for x in os.getloadavg()], "device": dev.name}),
          flush=True)

    variants = []
    for src in srcs:
        layout, pack = layout_defines, pack_tools
        sibling = Path(src).with_suffix(".records.py")
        if sibling.exists():
            spec = importlib.util.spec_from_file_location(f"_rec_{sibling.stem}", sibling)
            mod = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(mod)
            layout, pack = mod.layout_defines, mod.pack_tools
        text = layout() + Path(src).read_text()
        for extra in optsets:
            opts = list(VARIANT_OPTIONS["vector"]) + extra.split()
            span = args.span
            for o in extra.split():
                if o.startswith("-DGROUPS="):
                    span = 8 * int(o.split("=")[1])
            t0 = time.perf_counter()
            prog = build_program(ctx, text, opts)
            kern = cl.Kernel(prog, "deform_history")
            for loc in locals_:
                variants.append({"src": Path(src).name, "opts": extra, "local": loc,
                                 "pack": pack,
                                 "span": span, "kernel": kern,
                                 "build_s": time.perf_counter() - t0})

    mf = cl.mem_flags
    for v in sizes:
        pts = bench_points(v)
        cases = [(k, None) for k in counts] if args.tool is None else [
            (k, j) for j in args.tool for k in counts]
        for k, j in cases:
            tools = mixed_tools(k) if j is None else [mixed_tools(12)[j]] * k
            origin = np.zeros(3)
            setups = []
            for var in variants:
                rec = var["pack"](tools, origin=origin)
                rbuf = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=rec)
                chunk = var["span"] * var["local"]
                stride = -(-v // chunk) * chunk
                host = np.zeros((3, stride), np.float32)
                host[:, :v] = pts.T
                birth = np.full(stride, 2**31 - 1, np.int32)
                birth[:v] = 0
                src_b = cl.Buffer(ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=host)
                dst_b = cl.Buffer(ctx, mf.READ_WRITE, host.nbytes)
                bb = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=birth)
                gs = stride // var["span"]
                kern = var["kernel"]

                def launch(kern=kern, src_b=src_b, dst_b=dst_b, bb=bb, stride=stride, gs=gs,
                           loc=var["local"], rbuf=rbuf, k=k, v=v):
                    kern.set_args(src_b, dst_b, bb, rbuf, np.int32(0), np.int32(k),
                                  np.int32(v), np.int32(stride))
                    cl.enqueue_nd_range_kernel(queue, kern, (gs,), (loc,))
                    queue.finish()

                launch()  # first launch compiles the work-group function
                setups.append((var, launch, [np.inf, np.inf]))
            for _ in range(args.rounds):
                for _var, launch, best in setups:
                    w0, c0 = time.perf_counter(), time.process_time()
                    launch()
                    best[0] = min(best[0], time.perf_counter() - w0)
                    best[1] = min(best[1], time.process_time() - c0)
            for var, _launch, best in setups:
                print(json.dumps({
                    "src": var["src"], "opts": var["opts"], "local": var["local"], "V": v,
                    "K": k, "tool": None if j is None else tools[0].type,
                    "wall_s": round(best[0], 5), "cpu_s": round(best[1], 5),
                    "G_evals_per_s_wall": round(v * k / best[0] / 1e9, 4),
                    "G_evals_per_cpu_s": round(v * k / best[1] / 1e9, 4),
                }), flush=True)
    print(json.dumps({"loadavg": [round(x, 2) for x in os.getloadavg()]}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
