"""OpenCL device discovery and selection (never interactive).

A *selector* is a pyopencl ``PYOPENCL_CTX``-style string:

- ``"P"`` — platform index ``P``, its first device (``"0"``);
- ``"P:D"`` — device ``D`` of platform ``P`` (``"0:1"``);
- either part may instead be a case-insensitive substring of the platform or device name
  (``"portable:cpu"``, ``"nvidia"``); a selector without ``:`` that is not a number matches
  the platform name or the device name (``"pthread"``, ``"H100"``).

The selector comes from the ``device`` argument, else the ``MARBLE_OPENCL`` environment
variable, else the first GPU, else the first device of any type.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import pyopencl as cl

__all__ = [
    "ENV_VAR",
    "DeviceInfo",
    "OpenCLError",
    "OpenCLUnavailable",
    "list_devices",
    "select_device",
]

#: Environment variable holding the default device selector.
ENV_VAR = "MARBLE_OPENCL"


class OpenCLError(RuntimeError):
    """An OpenCL problem reported to the user as one line (bad selector, build failure...)."""


class OpenCLUnavailable(OpenCLError):
    """No OpenCL platform or device can be used on this machine."""


@dataclass(frozen=True)
class DeviceInfo:
    """One OpenCL device, as listed by :func:`list_devices`.

    Attributes
    ----------
    selector : str
        ``"P:D"`` selector of this device.
    platform : str
        Platform name.
    name : str
        Device name.
    type : str
        ``"CPU"``, ``"GPU"``, ``"ACCELERATOR"`` or ``"OTHER"``.
    compute_units : int
        Number of compute units.
    global_mem_bytes : int
        Global memory size.
    """

    selector: str
    platform: str
    name: str
    type: str
    compute_units: int
    global_mem_bytes: int

    def __str__(self) -> str:
        gib = self.global_mem_bytes / 2**30
        return (f"{self.selector}  {self.name} ({self.type}, {self.compute_units} compute units, "
                f"{gib:.1f} GiB) [{self.platform}]")


def _platforms() -> list[cl.Platform]:
    try:
        return list(cl.get_platforms())
    except cl.Error:  # e.g. PLATFORM_NOT_FOUND_KHR: no ICD installed
        return []


def _devices(platform: cl.Platform) -> list[cl.Device]:
    try:
        return list(platform.get_devices())
    except cl.Error:  # DEVICE_NOT_FOUND
        return []


def _type_name(device: cl.Device) -> str:
    t = device.type
    if t & cl.device_type.GPU:
        return "GPU"
    if t & cl.device_type.CPU:
        return "CPU"
    if t & cl.device_type.ACCELERATOR:
        return "ACCELERATOR"
    return "OTHER"


def _all() -> list[tuple[str, cl.Platform, cl.Device]]:
    out = []
    for p_index, platform in enumerate(_platforms()):
        for d_index, device in enumerate(_devices(platform)):
            out.append((f"{p_index}:{d_index}", platform, device))
    return out


def list_devices() -> list[DeviceInfo]:
    """Every OpenCL device of every platform (empty when OpenCL is unavailable)."""
    return [
        DeviceInfo(
            selector=sel,
            platform=platform.name.strip(),
            name=device.name.strip(),
            type=_type_name(device),
            compute_units=int(device.max_compute_units),
            global_mem_bytes=int(device.global_mem_size),
        )
        for sel, platform, device in _all()
    ]


def _match(part: str, index: int, name: str) -> bool:
    part = part.strip()
    if part.isdigit():
        return int(part) == index
    return part.lower() in name.lower()


def select_device(selector: str | None = None) -> cl.Device:
    """The device chosen by ``selector``, ``$MARBLE_OPENCL`` or the default preference.

    Parameters
    ----------
    selector : str, optional
        See the module docstring. ``None`` or ``""`` falls back to ``$MARBLE_OPENCL``.

    Returns
    -------
    pyopencl.Device

    Raises
    ------
    OpenCLUnavailable
        There is no OpenCL device at all.
    OpenCLError
        The selector matches no device (the message lists the available ones).
    """
    source = "device"
    if not selector:
        selector = os.environ.get(ENV_VAR, "").strip() or None
        source = ENV_VAR
    entries = _all()
    if not entries:
        raise OpenCLUnavailable(
            "no OpenCL platform/device found (install pocl-binary-distribution)"
        )
    if selector is None:
        gpus = [e for e in entries if e[2].type & cl.device_type.GPU]
        return (gpus or entries)[0][2]
    parts = selector.split(":")
    if len(parts) > 2 or not all(p.strip() for p in parts):
        raise OpenCLError(f"bad OpenCL selector {source}={selector!r}: use 'P', 'P:D' or a name")
    for sel, platform, device in entries:
        p_index, d_index = (int(x) for x in sel.split(":"))
        pname, dname = platform.name.strip(), device.name.strip()
        if len(parts) == 2:
            ok = _match(parts[0], p_index, pname) and _match(parts[1], d_index, dname)
        elif parts[0].strip().isdigit():
            ok = int(parts[0]) == p_index
        else:
            ok = parts[0].strip().lower() in f"{pname}\n{dname}".lower()
        if ok:
            return device
    available = "; ".join(f"{sel} {d.name.strip()} [{p.name.strip()}]" for sel, p, d in entries)
    raise OpenCLError(
        f"no OpenCL device matches {source}={selector!r} (available: {available})"
    )
