"""Fixtures shared by every test module."""

from __future__ import annotations

import gc

import pytest


@pytest.fixture(scope="session", autouse=True)
def _remesher_compiled() -> None:
    """Compile (or load from numba's cache) the remesher's kernels once, before any test: in a
    clean clone that takes about 25 s, which a GUI test's signal timeout must not absorb."""
    from marble_core.remesh import warm_up

    warm_up()


def pytest_sessionfinish() -> None:
    """Free the garbage that may hold an X render window while the X server still runs.

    pytest-xvfb stops Xvfb in an ``atexit`` handler, before the interpreter's last collection;
    a render window freed after that closes its display on a dead connection, and Xlib ends
    the process with status 1 (tests/gui/test_teardown.py shows it)."""
    gc.collect()
