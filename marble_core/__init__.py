"""Marble core: volume-preserving marbling tools, scenes, sessions and mesh I/O.

Array in, array out: numpy, with the remesher's sequential kernels compiled by numba and VTK
only for reading and writing VTK files and off-screen rendering. The import contracts
(``pyproject.toml``, checked by ``tests/test_architecture.py``) keep it free of Qt, pyvistaqt,
pyopencl, ffmpeg and of the ``app`` and ``opencl`` packages.
"""

__version__ = "0.1.0"
