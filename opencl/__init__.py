"""OpenCL backend of Marble: the whole tool history in one generic kernel launch.

Public API
----------
- :class:`OpenCLBackend` — ``deform(tools, points, birth)`` like
  :class:`marble_core.evaluate.NumpyBackend`; ``evaluator(rest, birth)`` for incremental
  evaluation with device-resident checkpoints (:class:`OpenCLEvaluator`).
- :func:`list_devices`, :func:`select_device` — device discovery; selectors like
  ``PYOPENCL_CTX`` (``"0"``, ``"0:1"``, a name substring), default ``$MARBLE_OPENCL``.
- :class:`OpenCLError` (one-line user errors), :class:`OpenCLUnavailable`.
- :func:`pack_tools` — the float32 record buffer (layout in :mod:`opencl.records`).
"""

from __future__ import annotations

from .backend import OpenCLBackend, OpenCLEvaluator, build_program, kernel_source
from .device import ENV_VAR, DeviceInfo, OpenCLError, OpenCLUnavailable, list_devices, select_device
from .records import RECORD_SIZE, TYPE_CODES, pack_tools

__all__ = [
    "ENV_VAR",
    "RECORD_SIZE",
    "TYPE_CODES",
    "DeviceInfo",
    "OpenCLBackend",
    "OpenCLError",
    "OpenCLEvaluator",
    "OpenCLUnavailable",
    "build_program",
    "kernel_source",
    "list_devices",
    "pack_tools",
    "select_device",
]
