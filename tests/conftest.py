"""Fixtures shared by every test module."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session", autouse=True)
def _remesher_compiled() -> None:
    """Compile (or load from numba's cache) the remesher's kernels once, before any test: in a
    clean clone that takes about 25 s, which a GUI test's signal timeout must not absorb."""
    from marble_core.remesh import warm_up

    warm_up()
