"""The examples in the docstrings of ``marble_core`` and ``opencl`` run and give what they say."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import marble_core
import opencl

MODULES = sorted(
    name for package in (marble_core, opencl)
    for _, name, _ in pkgutil.walk_packages(package.__path__, package.__name__ + ".")
) + ["app.gui.gestures"]  # the gesture mapping is Qt-free


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name: str) -> None:
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed"


def test_the_examples_exist() -> None:
    attempted = sum(
        doctest.testmod(importlib.import_module(n), report=False).attempted for n in MODULES)
    assert attempted >= 10, "the core documents itself with examples"
