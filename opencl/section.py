"""The backward walk of exact cross sections on an OpenCL device.

:class:`OpenCLSectionWalker` implements :class:`marble_core.section.SectionWalker`: it maps
points (the pixels of a section plane) backwards through a tool history in one kernel launch
per chunk, and returns their positions at every object's birth time; ownership (inside tests,
winding numbers) stays on the host (:func:`marble_core.section.resolve_owner`).

The kernel (``kernels/section.cl``) is appended to the forward kernel's source and reuses its
tool functions, its math and its parameter records: :func:`inverse_records` is
:func:`opencl.records.pack_tools` with every non-sphere strength (``COEF``, wave amplitudes)
negated, which turns each
forward map into its closed-form inverse (tools.md); sphere records are unchanged and undone
by the kernel's ``t_sphere_inv``. Programs are built once per (device, variant) and cached
for the process, on the context and queue the deformation backend shares for that device.

Float32 on the device: positions are relative to the centre of the query points' bounding
box; they agree with the float64 reference to ~1e-6 of the scene size on moderate histories
(the tests bound every tool and variant), except next to a drop's surface, where the inverse
``cbrt(d³ - r³)`` has an unbounded derivative.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from importlib import resources
from typing import Any

import numpy as np
import pyopencl as cl

from marble_core.section import check_stops
from marble_core.tools import Tool

from .backend import (
    LOCAL_SIZE,
    SPAN,
    VARIANT_OPTIONS,
    Variant,
    _centre,
    _state,
    build_program,
    kernel_source,
    resolve_device_variant,
)
from .records import FIELDS, RECORD_SIZE, TYPE_CODES, pack_tools

__all__ = ["OpenCLSectionWalker", "inverse_records", "section_source"]

#: Largest output buffer of one launch (positions at every stop), bytes.
MAX_OUT_BYTES = 256 * 2**20
#: Record fields whose sign flips a tool into its inverse (``COEF``: every tool but the sphere
#: and the wave; the amplitudes: the wave, whose slots other tools use for their frame).
INVERSE_FIELDS = ("COEF", "AMP0", "AMP1")

_KERNELS: dict[tuple[int, str], cl.Kernel] = {}


def section_source() -> str:
    """Kernel source: record layout, ``kernels/marble.cl`` and ``kernels/section.cl``."""
    text = resources.files(__package__).joinpath("kernels", "section.cl").read_text("utf-8")
    return kernel_source() + "\n" + text


def inverse_records(
    tools: Sequence[Tool], *, origin: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0)
) -> np.ndarray:
    """Records of ``tools`` for the backward walk: :func:`pack_tools` with strengths negated.

    Parameters
    ----------
    tools : sequence of Tool
        The history, in order (the kernel walks it last first).
    origin : array_like of 3 floats
        Origin the points are expressed relative to.

    Returns
    -------
    numpy.ndarray
        float32 ``(K, RECORD_SIZE)``.
    """
    records = pack_tools(tools, origin=origin)
    kind = records[:, FIELDS["TYPE"]]
    wave = kind == TYPE_CODES["wave"]
    records[(kind != TYPE_CODES["sphere"]) & ~wave, FIELDS["COEF"]] *= -1.0
    for name in ("AMP0", "AMP1"):
        records[wave, FIELDS[name]] *= -1.0
    return records


class OpenCLSectionWalker:
    """Backward walk of section points on an OpenCL device (float32).

    Parameters
    ----------
    device : str or pyopencl.Device, optional
        A selector (see :mod:`opencl.device`); default ``$MARBLE_OPENCL``, else the first GPU,
        else the first device.
    variant : {"auto", "vector", "scalar"}
        Kernel variant; ``"auto"`` takes ``"vector"`` on CPU devices, ``"scalar"`` elsewhere.

    Attributes
    ----------
    name : str
        ``"opencl"``.
    device_name, variant : str
        The device and the kernel variant in use.
    build_seconds : float
        Program build (or cache lookup) time at construction.

    Raises
    ------
    OpenCLError
        Bad selector, no device, or a kernel build failure (one line).
    """

    name = "opencl"

    def __init__(self, device: str | cl.Device | None = None, *, variant: Variant = "auto") -> None:
        t0 = time.perf_counter()
        dev, chosen = resolve_device_variant(device, variant)
        self.variant: str = chosen
        self.span = SPAN[chosen]
        self.device = dev
        self.device_name: str = dev.name.strip()
        state = _state(dev)
        self.context = state.context
        self.queue = state.queue
        key = (int(dev.int_ptr), chosen)
        if key not in _KERNELS:
            program = build_program(self.context, section_source(), VARIANT_OPTIONS[chosen])
            _KERNELS[key] = cl.Kernel(program, "section_walk")
        self._kernel = _KERNELS[key]
        self.build_seconds: float = time.perf_counter() - t0

    @classmethod
    def from_backend(cls, backend: Any) -> OpenCLSectionWalker:
        """The walker on the device and variant of an :class:`opencl.OpenCLBackend`."""
        return cls(backend.device, variant=backend.variant)

    def __repr__(self) -> str:
        return f"OpenCLSectionWalker(device={self.device_name!r}, variant={self.variant!r})"

    def walk_back(
        self, tools: Sequence[Tool], points: np.ndarray, stops: Sequence[int]
    ) -> np.ndarray:
        """Positions ``(len(stops), N, 3)`` (float64) after undoing ``tools[stop:]``.

        See :func:`marble_core.section.walk_back_numpy` (the float64 reference).
        """
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {p.shape}")
        s = check_stops(stops, len(tools))
        out = np.empty((len(s), len(p), 3))
        if not len(s) or not len(p):
            return out
        origin = _centre(p)
        records = inverse_records(tools, origin=origin)
        if not len(records):
            records = np.zeros((1, RECORD_SIZE), dtype=np.float32)
        mf = cl.mem_flags
        rec_buf = cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=records)
        stop_buf = cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR,
                             hostbuf=s.astype(np.int32))
        group = self.span * LOCAL_SIZE
        chunk = max(group, (MAX_OUT_BYTES // (12 * len(s))) // group * group)
        for a in range(0, len(p), chunk):
            b = min(a + chunk, len(p))
            self._launch(p[a:b], origin, rec_buf, stop_buf, len(tools), len(s), out[:, a:b])
        return out

    def _launch(
        self,
        p: np.ndarray,
        origin: np.ndarray,
        rec_buf: cl.Buffer,
        stop_buf: cl.Buffer,
        n_tools: int,
        n_stops: int,
        out: np.ndarray,
    ) -> None:
        n = len(p)
        group = self.span * LOCAL_SIZE
        stride = -(-n // group) * group
        host = np.zeros((3, stride), dtype=np.float32)
        host[:, :n] = (p - origin).T
        mf = cl.mem_flags
        pos = cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=host)
        res = cl.Buffer(self.context, mf.WRITE_ONLY, n_stops * 3 * stride * 4)
        self._kernel.set_args(
            pos, res, rec_buf, stop_buf, np.int32(n_tools), np.int32(n_stops), np.int32(n),
            np.int32(stride),
        )
        cl.enqueue_nd_range_kernel(self.queue, self._kernel, (stride // self.span,),
                                   (LOCAL_SIZE,))
        back = np.empty((n_stops, 3, stride), dtype=np.float32)
        cl.enqueue_copy(self.queue, back, res, is_blocking=True)
        out[...] = back[:, :, :n].transpose(0, 2, 1)
        out += origin

