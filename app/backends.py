"""Backend selection for the command line and the GUI: ``auto``, ``opencl`` or ``numpy``.

>>> backend, notice = resolve_backend("numpy")
>>> backend.name, notice
('numpy', None)
"""

from __future__ import annotations

from typing import Literal

from marble_core.evaluate import DeformBackend, NumpyBackend
from marble_core.text import one_line

__all__ = ["BACKEND_NAMES", "BackendError", "resolve_backend"]

BackendName = Literal["auto", "opencl", "numpy"]
#: Accepted values of ``--backend``.
BACKEND_NAMES: tuple[str, ...] = ("auto", "opencl", "numpy")


class BackendError(RuntimeError):
    """The requested backend cannot be used (the message is one line for the user)."""




def _opencl(device: str | None) -> DeformBackend:
    """Create the OpenCL backend; every failure becomes :class:`BackendError`."""
    try:
        from opencl import OpenCLBackend, OpenCLError
    except ImportError as exc:  # pyopencl or the ICD loader missing
        raise BackendError(f"OpenCL backend unavailable: {one_line(exc)}") from None
    try:
        return OpenCLBackend(device)
    except OpenCLError as exc:
        raise BackendError(one_line(exc)) from None
    except Exception as exc:  # pyopencl raises its own error types from the driver
        raise BackendError(f"OpenCL backend failed: {one_line(exc)}") from None


def resolve_backend(
    name: str = "auto", device: str | None = None
) -> tuple[DeformBackend, str | None]:
    """Return ``(backend, notice)`` for ``--backend name`` and ``--device device``.

    Parameters
    ----------
    name : {"auto", "opencl", "numpy"}
        ``auto`` takes OpenCL when a device works, otherwise numpy with a one-line notice;
        ``opencl`` fails when OpenCL cannot be used; ``numpy`` is the float64 reference.
    device : str, optional
        OpenCL device selector (``"0"``, ``"0:1"``, a name substring); default
        ``$MARBLE_OPENCL``. Ignored by ``numpy``.

    Returns
    -------
    tuple
        The backend and a notice to print (``None`` unless ``auto`` fell back).

    Raises
    ------
    BackendError
        ``opencl`` was requested and cannot be used, or ``name`` is unknown.
    """
    if name == "numpy":
        return NumpyBackend(), None
    if name == "opencl":
        return _opencl(device), None
    if name == "auto":
        try:
            return _opencl(device), None
        except BackendError as exc:
            return NumpyBackend(), f"OpenCL unavailable ({exc}); using the numpy backend"
    raise BackendError(f"unknown backend {name!r}: use one of {', '.join(BACKEND_NAMES)}")
