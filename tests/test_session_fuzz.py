"""Fuzzing session documents: hostile values anywhere give a clean one-line error or a session.

Documents start from the schema (every step type and shape kind with plausible values) and
are then mutated: values replaced by huge, tiny or non-finite numbers (``NaN``, ``Infinity``,
``1e400`` and 5000-digit integers as raw JSON tokens), wrong types, nested containers, unicode
and lone surrogates; keys dropped or added; the whole text wrapped in deep nesting. Each
document goes through :func:`loads_session` and :func:`check_scene` (what ``marble validate``
runs) and through the ``validate`` command itself. The only outcomes allowed are a valid
session or a :class:`SessionError` whose message is one line naming the file; the command
exits 0 or 2 with at most one line on stderr. The example count is bounded so that the test
takes seconds.
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.cli import main
from marble_core.scene import check_scene
from marble_core.session import SessionError, loads_session

RAW = "\u0000raw:"  # a string marker replaced by a raw JSON token after encoding
RAW_TOKENS = ["NaN", "Infinity", "-Infinity", "1e400", "-1e400", "1" + "0" * 5000, "1e-400"]

EDGE_NUMBERS = [0, -0.0, 1, -1, 0.5, 1e308, -1e308, 1.7976931348623157e308, 5e-324, 1e-300,
                1e-4, 9.999e-5, 1e4, 10000.001, 100.0, 100.001, 1e6, 2**63, -(2**63), 10**30]

# mostly values a session could hold, so that many documents load and reach check_scene
plausible = st.sampled_from([0.5, 0.25, 1.0, 0.8, 0.1, 2.0, 0.3]) | st.floats(0.01, 1.5)
numbers = st.one_of(
    plausible,
    plausible,
    plausible,
    plausible,
    st.sampled_from(EDGE_NUMBERS),
    st.floats(allow_nan=False, allow_infinity=False),
    st.integers(min_value=-(10**40), max_value=10**40),
    st.sampled_from([RAW + t for t in RAW_TOKENS]),
)
texts = st.one_of(
    st.text(max_size=12),
    st.sampled_from(["", "\ud800", "\u2028", "#d94f70", "#zzzzzz", "mesh", "sphere",
                     "exponential", "hyperbolic", "rake", "rings", "../x.obj", "tetra.obj"]),
)
scalars = st.one_of(st.none(), st.booleans(), numbers, texts)
hostile = st.recursive(
    scalars,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(texts, inner, max_size=3),
    max_leaves=8,
)
vec = st.one_of(
    st.lists(plausible, min_size=3, max_size=3),
    st.lists(plausible, min_size=3, max_size=3),
    st.lists(numbers, min_size=0, max_size=4),
    st.sampled_from([[0, 0, 1], [0.3, 0.5, 0.8], [0, 0, 0], [1e308, 1e308, 0]]),
)
color = st.sampled_from(["#d94f70", "#3a7bd5", "#ffffff"])


def _shape() -> st.SearchStrategy[dict[str, Any]]:
    return st.one_of(
        st.fixed_dictionaries({"kind": st.just("sphere"), "center": vec, "radius": numbers}),
        st.fixed_dictionaries({"kind": st.just("torus"), "center": vec, "axis": vec,
                               "major_radius": numbers, "minor_radius": numbers}),
        st.fixed_dictionaries({"kind": st.just("box"), "center": vec, "size": vec}),
        st.fixed_dictionaries({"kind": st.just("cylinder"), "center": vec, "axis": vec,
                               "radius": numbers, "height": numbers}),
        st.fixed_dictionaries({"kind": st.just("mesh"),
                               "path": st.sampled_from(["tetra.obj", "missing.obj", "junk.ply"])}),
    )


def _step() -> st.SearchStrategy[dict[str, Any]]:
    line = {"point": vec, "direction": vec, "alpha": numbers, "lambda": numbers}
    decay = {"decay": st.sampled_from(["exponential", "hyperbolic"])}
    return st.one_of(
        st.fixed_dictionaries({"type": st.just("object"), "shape": _shape()},
                              optional={"color": color, "name": texts}),
        st.fixed_dictionaries({"type": st.just("sphere"), "center": vec, "radius": numbers}),
        st.fixed_dictionaries({"type": st.just("line"), **line}, optional=decay),
        st.fixed_dictionaries({"type": st.just("comb"), **line, "spacing": numbers},
                              optional={"layout": st.sampled_from(["concentric", "rake"]),
                                        "spine": vec, **decay}),
        st.fixed_dictionaries({"type": st.sampled_from(["shell", "vortex"]),
                               "shape": st.sampled_from(["spherical", "cylindrical"]),
                               "radius": numbers, **line}),
        st.fixed_dictionaries({"type": st.just("wave"),
                               "pattern": st.sampled_from(["eggcrate", "rings"]),
                               "point": vec, "direction": vec,
                               "amplitude": st.lists(numbers, max_size=3),
                               "frequency": st.lists(numbers, max_size=3)},
                              optional={"phase": st.lists(numbers, max_size=3), "axis": vec}),
        st.fixed_dictionaries({"type": st.just("weld"), "point": vec, "direction": vec,
                               "twist": numbers}),
    )


documents = st.fixed_dictionaries(
    {"format": st.just("marble-session"), "version": st.just(1),
     "steps": st.lists(_step(), max_size=4)},
    optional={
        "remesh": st.fixed_dictionaries({}, optional={
            "max_edge": numbers, "min_edge": numbers, "max_angle": numbers,
            "max_vertices": numbers, "enabled": st.booleans()}),
        "view": st.fixed_dictionaries({"position": vec, "focal_point": vec, "up": vec},
                                      optional={"view_angle": numbers}),
        "metadata": st.dictionaries(texts, texts, max_size=2),
    },
)


def _containers(value: Any, out: list[Any]) -> list[Any]:
    if isinstance(value, dict | list):
        out.append(value)
        for child in value.values() if isinstance(value, dict) else value:
            _containers(child, out)
    return out


@st.composite
def hostile_documents(draw: st.DrawFn) -> str:
    """A schema-shaped document with a few hostile mutations, as JSON text."""
    document = copy.deepcopy(draw(documents))  # sampled lists are shared: mutate a copy
    for _ in range(draw(st.sampled_from([0, 0, 1, 2, 3]))):
        target = draw(st.sampled_from(_containers(document, [])))
        if isinstance(target, dict):
            action = draw(st.sampled_from(["replace", "drop", "add"]))
            keys = list(target)
            if action == "add" or not keys:
                target[draw(texts)] = draw(hostile)
            elif action == "drop":
                del target[draw(st.sampled_from(keys))]
            else:
                target[draw(st.sampled_from(keys))] = draw(hostile)
        elif target:
            target[draw(st.integers(0, len(target) - 1))] = draw(hostile)
    text = json.dumps(document)
    for token in RAW_TOKENS:
        text = text.replace(json.dumps(RAW + token), token)
    depth = draw(st.sampled_from([0, 0, 0, 0, 50, 100_000]))
    if depth:  # nested far deeper than any session: refused, never a RecursionError
        text = text.replace('"steps": [', '"steps": [' + "[" * depth, 1) + "]" * depth
    return text


@pytest.fixture(scope="module")
def folder() -> Iterator[Path]:
    with tempfile.TemporaryDirectory() as name:
        path = Path(name)
        (path / "tetra.obj").write_text(
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
        (path / "junk.ply").write_bytes(bytes(range(256)) * 4)
        yield path


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                  HealthCheck.function_scoped_fixture])
@given(text=hostile_documents())
def test_hostile_documents_give_a_session_or_one_clean_error(text: str, folder: Path) -> None:
    try:
        session = loads_session(text, source="fuzz.marble.json", base_dir=folder)
        check_scene(session)
    except SessionError as err:
        message = str(err)
        assert message.startswith("fuzz.marble.json: ") and len(message.splitlines()) == 1

    path = folder / "fuzz.marble.json"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    out, err_text = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err_text):
        code = main(["validate", str(path)])  # anything else than a clean exit raises here
    assert code in (0, 2)
    if code == 2:
        assert len(err_text.getvalue().splitlines()) == 1
        assert "fuzz.marble.json" in err_text.getvalue()
    else:
        assert err_text.getvalue() == "" and "valid" in out.getvalue()
