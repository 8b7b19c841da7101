"""The OpenCL deformation backend: one generic kernel, the tool history as a record buffer.

:class:`OpenCLBackend` implements :class:`marble_core.evaluate.DeformBackend` (``deform``
returns float64 ``(N, 3)``, the device computes in float32 relative to the bounding-box centre)
and creates :class:`OpenCLEvaluator` objects that keep rest points, birth indices and
checkpoints on the device and upload only records when the history changes.

Kernel variants (chosen by device type, or forced with ``variant=``):

- ``"vector"`` (CPU devices): SoA ``float8`` lanes, four lane groups (32 vertices) per
  work-item, inlined polynomial exp/sincos/cbrt and, on x86, the hardware sqrt/rsqrt/rcp
  instructions; PoCL neither vectorises scalar code nor inlines its builtins.
- ``"scalar"`` (GPUs and others): one vertex per work-item, OpenCL builtin math.

Programs are built once per (device, variant) and cached for the process; the ``Kernel``
object is kept. Global sizes are padded to a multiple of a fixed local size (PoCL re-JITs
for every new global size otherwise). A birth buffer is passed only where some vertex is born
after step 0 (``NULL`` otherwise: no birth traffic). Host copies go through mapped device
buffers (PoCL's CPU device maps without copying).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from typing import Any, Literal

import numpy as np
import pyopencl as cl

from marble_core.evaluate import (
    IncrementalEvaluator,
    NumpyBackend,
    check_birth,
    check_points,
)
from marble_core.tools import Tool, Weld

from .device import OpenCLError, select_device
from .records import RECORD_SIZE, layout_defines, pack_tools

__all__ = ["OpenCLBackend", "OpenCLEvaluator", "Variant", "build_program", "kernel_source"]

Variant = Literal["auto", "vector", "scalar"]

#: Work-group size of every launch (fixed so PoCL compiles the work-group function once).
LOCAL_SIZE = 64
#: Vertices per work-item of each variant.
SPAN = {"vector": 32, "scalar": 1}
#: Preprocessor options of each variant.
VARIANT_OPTIONS = {
    "vector": ["-DLANES=8", "-DGROUPS=4"],
    "scalar": ["-DLANES=1", "-DGROUPS=1", "-DUSE_BUILTIN_MATH"],
}
_BIRTH_PAD = np.iinfo(np.int32).max
_LOG_LINES = 8
#: Point sets above this size take their origin from a subsample (see :func:`_origin`).
_ORIGIN_SAMPLE = 65536
#: Buffers of at least this many floats are filled and read through a map (no extra host
#: copy); smaller ones through ``enqueue_copy`` (a map/unmap pair costs more than the copy).
_MAP_MIN = 65536


def kernel_source() -> str:
    """The kernel source: record-layout ``#define`` lines plus ``kernels/marble.cl``."""
    text = resources.files(__package__).joinpath("kernels", "marble.cl").read_text("utf-8")
    return layout_defines() + text


def build_program(
    context: cl.Context, source: str, options: Sequence[str] = ()
) -> cl.Program:
    """Build ``source`` for every device of ``context``.

    Raises
    ------
    OpenCLError
        The build failed; the message holds the first lines of the build log.
    """
    program = cl.Program(context, source)
    try:
        return program.build(options=list(options))
    except cl.Error as exc:
        log = ""
        try:
            log = "\n".join(
                str(program.get_build_info(dev, cl.program_build_info.LOG))
                for dev in context.devices
            )
        except cl.Error:
            pass
        lines = [ln.strip() for ln in (log or str(exc)).splitlines() if ln.strip()]
        head = " | ".join(lines[:_LOG_LINES]) or type(exc).__name__
        raise OpenCLError(f"OpenCL kernel build failed: {head}") from None


@dataclass
class _DeviceState:
    """Context, queue and built kernels of one device (shared by all backends)."""

    device: cl.Device
    context: cl.Context
    queue: cl.CommandQueue
    kernels: dict[str, cl.Kernel] = field(default_factory=dict)

    def kernel(self, variant: str) -> cl.Kernel:
        if variant not in self.kernels:
            program = build_program(self.context, kernel_source(), VARIANT_OPTIONS[variant])
            self.kernels[variant] = cl.Kernel(program, "deform_history")
        return self.kernels[variant]


_STATES: dict[int, _DeviceState] = {}


def _state(device: cl.Device, private: bool = False) -> _DeviceState:
    key = int(device.int_ptr)
    if private or key not in _STATES:
        try:
            context = cl.Context([device])
            queue = cl.CommandQueue(context)
        except cl.Error as exc:
            raise OpenCLError(f"cannot open OpenCL device {device.name.strip()!r}: {exc}") from None
        if private:
            return _DeviceState(device, context, queue)
        _STATES[key] = _DeviceState(device, context, queue)
    return _STATES[key]


def _centre(points: np.ndarray) -> np.ndarray:
    """Centre of the bounding box (per column: ``min(axis=0)`` on (N, 3) is ~20x slower)."""
    if len(points) == 0:
        return np.zeros(3)
    return np.array([0.5 * (points[:, i].min() + points[:, i].max()) for i in range(3)])


def _origin(points: np.ndarray) -> np.ndarray:
    """An origin inside the bounding box, for float32 coordinates relative to it.

    The bounding-box centre of a strided subsample for large sets: any point of the box
    keeps every ``|p - origin|`` below the box diagonal, which is all float32 precision
    needs, and the scan of every point (~9 ms per million) is saved.
    """
    n = len(points)
    if n <= _ORIGIN_SAMPLE:
        return _centre(points)
    return _centre(points[:: n // (_ORIGIN_SAMPLE // 2)])


class _PointSet:
    """SoA float32 positions (``3 * stride``) and padded birth indices on the device."""

    def __init__(self, backend: OpenCLBackend, n: int) -> None:
        self.n = n
        chunk = backend.span * LOCAL_SIZE
        self.stride = max(1, -(-n // chunk)) * chunk
        self.global_size = self.stride // backend.span
        self.nbytes = 3 * self.stride * 4


def resolve_device_variant(
    device: str | cl.Device | None, variant: str
) -> tuple[cl.Device, str]:
    """The device for a selector and the kernel variant (``auto``: vector on CPUs)."""
    dev = device if isinstance(device, cl.Device) else select_device(device)
    if variant == "auto":
        variant = "vector" if dev.type & cl.device_type.CPU else "scalar"
    if variant not in SPAN:
        raise ValueError(f"variant must be 'auto', 'vector' or 'scalar', got {variant!r}")
    return dev, variant


class OpenCLBackend:
    """OpenCL deformation backend (PoCL on CPUs, any OpenCL GPU).

    Parameters
    ----------
    device : str or pyopencl.Device, optional
        A selector (see :mod:`opencl.device`); default ``$MARBLE_OPENCL``, else the first
        GPU, else the first device.
    variant : {"auto", "vector", "scalar"}
        Kernel variant; ``"auto"`` takes ``"vector"`` on CPU devices, ``"scalar"`` elsewhere.
    private : bool
        Open a context, queue and kernel of its own instead of the device's shared ones: for a
        backend used on another thread (a kernel's arguments are set and launched in two
        calls, so two threads must not share one kernel object).

    Attributes
    ----------
    name : str
        ``"opencl"``.
    device_name : str
        The device's name.
    variant : str
        The kernel variant in use.
    build_seconds : float
        Time of the program build (or cache lookup) plus a first launch, at construction.

    Raises
    ------
    OpenCLError
        Bad selector, no device, or a kernel build failure (one line, with the build log).
    """

    name = "opencl"

    def __init__(self, device: str | cl.Device | None = None, *, variant: Variant = "auto",
                 private: bool = False) -> None:
        t0 = time.perf_counter()
        dev, chosen = resolve_device_variant(device, variant)
        self.variant: str = chosen
        self.span = SPAN[chosen]
        self.device = dev
        self.device_name: str = dev.name.strip()
        self._state = _state(dev, private)
        self.context = self._state.context
        self.queue = self._state.queue
        self._kernel = self._state.kernel(chosen)
        self._scratch: dict[str, tuple[int, Any]] = {}
        # first launch: PoCL compiles the work-group function on the first enqueue
        self.deform([Weld((0, 0, 0), (0, 0, 1), 0.0)], np.zeros((1, 3)))
        self.build_seconds: float = time.perf_counter() - t0

    def __repr__(self) -> str:
        return f"OpenCLBackend(device={self.device_name!r}, variant={self.variant!r})"

    # -- low level ----------------------------------------------------------------------------

    def _buffer(self, key: str, nbytes: int) -> cl.Buffer:
        """A scratch device buffer of at least ``nbytes``, reused between calls."""
        have = self._scratch.get(key)
        if have is None or have[0] < nbytes:
            size = max(nbytes, int(1.25 * have[0]) if have else nbytes)
            have = (size, cl.Buffer(self.context, cl.mem_flags.READ_WRITE, size))
            self._scratch[key] = have
        return have[1]

    def _layout(self, n: int) -> _PointSet:
        return _PointSet(self, n)

    def _map(self, buf: cl.Buffer, flags: Any, shape: tuple[int, ...], dtype: Any) -> np.ndarray:
        host, _ = cl.enqueue_map_buffer(self.queue, buf, flags, 0, shape, dtype, is_blocking=True)
        return host

    def _unmap(self, host: np.ndarray) -> None:
        mapping: Any = host.base  # pyopencl's memory map behind the array
        mapping.release(self.queue)

    def _upload_points(
        self, layout: _PointSet, points: np.ndarray, origin: np.ndarray, buf: cl.Buffer
    ) -> None:
        mapped = layout.stride >= _MAP_MIN
        if mapped:
            host = self._map(buf, cl.map_flags.WRITE_INVALIDATE_REGION, (3, layout.stride),
                             np.float32)
        else:
            host = np.empty((3, layout.stride), dtype=np.float32)
        try:
            host[:, layout.n :] = 0.0
            for i in range(3):
                np.subtract(points[:, i], origin[i], out=host[i, : layout.n], casting="unsafe")
        finally:
            if mapped:
                self._unmap(host)
        if not mapped:
            cl.enqueue_copy(self.queue, buf, host, is_blocking=True)

    def _upload_birth(self, layout: _PointSet, birth: np.ndarray, buf: cl.Buffer) -> None:
        host = self._map(buf, cl.map_flags.WRITE_INVALIDATE_REGION, (layout.stride,), np.int32)
        try:
            host[layout.n :] = _BIRTH_PAD
            host[: layout.n] = birth
        finally:
            self._unmap(host)

    def _download(self, layout: _PointSet, buf: cl.Buffer, origin: np.ndarray) -> np.ndarray:
        mapped = layout.stride >= _MAP_MIN
        if mapped:
            host = self._map(buf, cl.map_flags.READ, (3, layout.stride), np.float32)
        else:
            host = np.empty((3, layout.stride), dtype=np.float32)
            cl.enqueue_copy(self.queue, host, buf, is_blocking=True)
        try:
            out = np.empty((layout.n, 3), dtype=np.float64)
            for i in range(3):
                np.add(host[i, : layout.n], origin[i], out=out[:, i])
        finally:
            if mapped:
                self._unmap(host)
        return out

    def _upload_records(self, key: str, records: np.ndarray) -> cl.Buffer:
        buf = self._buffer(key, max(records.nbytes, RECORD_SIZE * 4))
        if records.size:
            cl.enqueue_copy(self.queue, buf, np.ascontiguousarray(records), is_blocking=True)
        return buf

    def launch(
        self,
        layout: _PointSet,
        pos_in: cl.Buffer,
        pos_out: cl.Buffer,
        birth: cl.Buffer | None,
        records: cl.Buffer,
        k0: int,
        k1: int,
    ) -> cl.Event:
        """Enqueue one launch applying records ``[k0, k1)``; ``pos_in`` may be ``pos_out``;
        ``birth`` ``None``: every vertex is born at step 0."""
        kernel = self._kernel
        kernel.set_args(
            pos_in, pos_out, birth, records,
            np.int32(k0), np.int32(k1), np.int32(layout.n), np.int32(layout.stride),
        )
        return cl.enqueue_nd_range_kernel(
            self.queue, kernel, (layout.global_size,), (LOCAL_SIZE,)
        )

    # -- DeformBackend ------------------------------------------------------------------------

    def deform(
        self, tools: Sequence[Tool], points: np.ndarray, birth: np.ndarray | None = None
    ) -> np.ndarray:
        """Apply ``tools[birth[i]:]`` to each point in one launch (float64 ``(N, 3)`` out).

        Works for any point set, e.g. new midpoints of a remeshing pass with their birth.
        """
        p = np.asarray(points, dtype=np.float64)  # no copy: only read
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {p.shape}")
        if len(p) == 0:
            return p.copy()
        layout = self._layout(len(p))
        births: cl.Buffer | None = None  # all born at 0: no birth buffer
        if birth is not None:
            b = check_birth(birth, len(p), len(tools))
            if b.any():
                births = self._buffer("birth", layout.stride * 4)
                self._upload_birth(layout, b, births)
        origin = _origin(p)
        pos = self._buffer("pos", layout.nbytes)
        self._upload_points(layout, p, origin, pos)
        records = self._upload_records("records", pack_tools(tools, origin=origin))
        self.launch(layout, pos, pos, births, records, 0, len(tools))
        return self._download(layout, pos, origin)

    def inverse(self, tools: Sequence[Tool], points: np.ndarray) -> np.ndarray:
        """Inverse map through the whole history (float64, delegated to :class:`NumpyBackend`)."""
        return NumpyBackend().inverse(tools, points)

    def evaluator(
        self,
        rest_points: np.ndarray,
        birth: np.ndarray | None = None,
        *,
        checkpoint_every: int = 8,
        max_checkpoints: int = 16,
    ) -> OpenCLEvaluator:
        """An incremental evaluator with device-resident checkpoints (see
        :class:`marble_core.evaluate.IncrementalEvaluator`)."""
        return OpenCLEvaluator(
            self, rest_points, birth,
            checkpoint_every=checkpoint_every, max_checkpoints=max_checkpoints,
        )


class OpenCLEvaluator(IncrementalEvaluator):
    """:class:`~marble_core.evaluate.IncrementalEvaluator` on an OpenCL device.

    Rest points, birth indices and checkpoints live in device buffers; a history change
    re-packs the records from the first changed step, uploads the record buffer and launches
    the kernel once per checkpoint segment. Create it with :meth:`OpenCLBackend.evaluator`.
    """

    def __init__(
        self,
        backend: OpenCLBackend,
        rest_points: np.ndarray,
        birth: np.ndarray | None = None,
        *,
        checkpoint_every: int = 8,
        max_checkpoints: int = 16,
    ) -> None:
        self.backend = backend
        rest = check_points(rest_points)
        self._origin = _origin(rest)
        self._layout = backend._layout(len(rest))
        self._records = np.zeros((0, RECORD_SIZE), dtype=np.float32)
        self._record_buf = cl.Buffer(backend.context, cl.mem_flags.READ_ONLY, RECORD_SIZE * 4)
        self._record_cap = 1
        self._free: list[cl.Buffer] = []
        super().__init__(
            rest, birth, checkpoint_every=checkpoint_every, max_checkpoints=max_checkpoints
        )
        # no birth buffer when every point is born at step 0 (the kernel skips birth reads)
        self._birth_buf: cl.Buffer | None = None
        if self._birth.any():
            self._birth_buf = cl.Buffer(
                backend.context, cl.mem_flags.READ_ONLY, self._layout.stride * 4
            )
            backend._upload_birth(self._layout, self._birth, self._birth_buf)

    def _new_buffer(self) -> cl.Buffer:
        if self._free:
            return self._free.pop()
        return cl.Buffer(self.backend.context, cl.mem_flags.READ_WRITE, self._layout.nbytes)

    def _store_rest(self) -> cl.Buffer:
        buf = cl.Buffer(self.backend.context, cl.mem_flags.READ_WRITE, self._layout.nbytes)
        self.backend._upload_points(self._layout, self._rest, self._origin, buf)
        return buf

    def _load_tools(
        self, tools: tuple[Tool, ...], enabled: tuple[bool, ...], first_changed: int
    ) -> None:
        k = len(tools)
        records = np.zeros((k, RECORD_SIZE), dtype=np.float32)
        keep = min(first_changed, len(self._records), k)
        records[:keep] = self._records[:keep]
        if k > keep:  # one stacked packing: opening a long history packs thousands of tools
            records[keep:] = pack_tools(tools[keep:], enabled[keep:], origin=self._origin)
        self._records = records
        if k > self._record_cap:
            self._record_cap = max(k, 2 * self._record_cap)
            self._record_buf = cl.Buffer(
                self.backend.context, cl.mem_flags.READ_ONLY, self._record_cap * RECORD_SIZE * 4
            )
        if k:
            cl.enqueue_copy(self.backend.queue, self._record_buf, records, is_blocking=True)

    def _advance(self, handle: cl.Buffer, k0: int, k1: int) -> cl.Buffer:
        out = self._new_buffer()
        self.backend.launch(self._layout, handle, out, self._birth_buf, self._record_buf, k0, k1)
        return out

    def _fetch(self, handle: cl.Buffer) -> np.ndarray:
        return self.backend._download(self._layout, handle, self._origin)

    def _release(self, handle: cl.Buffer) -> None:
        if len(self._free) < 2:
            self._free.append(handle)

    def _deform_extra(self, points: np.ndarray, birth: np.ndarray) -> np.ndarray:
        be = self.backend
        layout = be._layout(len(points))
        pos = be._buffer("extra_pos", layout.nbytes)
        births = be._buffer("extra_birth", layout.stride * 4)
        be._upload_points(layout, points, self._origin, pos)
        be._upload_birth(layout, birth, births)
        be.launch(layout, pos, pos, births, self._record_buf, 0, len(self._tools))
        return be._download(layout, pos, self._origin)
