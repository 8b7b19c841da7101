"""Backend selection for the command line and the GUI: ``auto``, ``opencl`` or ``numpy``.

>>> backend, notice = resolve_backend("numpy")
>>> backend.name, notice
('numpy', None)
"""

from __future__ import annotations

from typing import Any, Literal

from marble_core.evaluate import DeformBackend, NumpyBackend
from marble_core.text import one_line

__all__ = ["BACKEND_NAMES", "BackendError", "WorkerBackend", "resolve_backend"]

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


class WorkerBackend:
    """The deformation backend of a background thread (the remesher's new points): a private
    OpenCL context, queue and kernel when ``like`` is an OpenCL backend, so the interactive
    thread's launches never share a kernel object with it; numpy otherwise, and from the first
    OpenCL failure on (the remesh in progress goes on, in float64).

    The OpenCL context is opened at the first :meth:`deform`, on the thread that calls it.

    >>> WorkerBackend(NumpyBackend()).deform([], [[1.0, 2.0, 3.0]]).tolist()
    [[1.0, 2.0, 3.0]]
    """

    def __init__(self, like: DeformBackend) -> None:
        self._device = getattr(like, "device", None) if getattr(like, "name", "") == "opencl" \
            else None
        self._variant = getattr(like, "variant", "auto")
        self._opencl: DeformBackend | None = None
        self._numpy = NumpyBackend()
        self.failure: str | None = None

    @property
    def name(self) -> str:
        """``"opencl"`` while OpenCL deforms, else ``"numpy"``."""
        return "opencl" if self._device is not None else "numpy"

    def deform(self, tools: Any, points: Any, birth: Any = None) -> Any:
        """``DeformBackend.deform`` on OpenCL, or numpy after a failure."""
        if self._device is not None:
            try:
                if self._opencl is None:
                    from opencl import OpenCLBackend

                    self._opencl = OpenCLBackend(self._device, variant=self._variant,
                                                 private=True)
                return self._opencl.deform(tools, points, birth)
            except Exception as exc:  # noqa: BLE001 - any driver error: go on in numpy
                self.failure = one_line(exc)
                self._device = self._opencl = None
        return self._numpy.deform(tools, points, birth)

