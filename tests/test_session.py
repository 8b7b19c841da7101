"""Tests of marble_core.session: the session-v1.md format, its error rules, fuzzing, durability."""

from __future__ import annotations

import json
import os
import random
import re
import signal
import struct
import sys
import time
import typing
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any, Literal

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from marble_core import session as session_module
from marble_core.session import (
    MAX_SESSION_BYTES,
    SESSION_VERSION,
    CombStep,
    LineStep,
    MeshShape,
    ObjectStep,
    Pattern,
    Remesh,
    Session,
    SessionError,
    SphereShape,
    SphereStep,
    TorusShape,
    View,
    VortexStep,
    WaveStep,
    WeldStep,
    dumps_session,
    load_session,
    loads_session,
    save_session,
)
from marble_core.session import loader as loader_module
from marble_core.session import saving as saving_module
from marble_core.session.loader import describe_error
from marble_core.tools import Comb, SphereInsertion, Vortex

DATA = Path(__file__).parent / "data" / "sessions"
EXAMPLE = DATA / "rose.marble.json"
ROOT = Path(__file__).resolve().parents[1]
NAME = "rose.marble.json"


def example() -> dict[str, Any]:
    """The spec's example session as a fresh dict."""
    return json.loads(EXAMPLE.read_text(encoding="utf-8"))


def refusal(text: str | bytes, tmp_path: Path) -> SessionError:
    """Write ``text`` to ``rose.marble.json`` and return the SessionError loading it raises."""
    path = tmp_path / NAME
    path.write_bytes(text.encode("utf-8") if isinstance(text, str) else text)
    with pytest.raises(SessionError) as info:
        load_session(path)
    err = info.value
    message = str(err)
    assert message.startswith(f"{NAME}: ")
    assert len(message.splitlines()) == 1
    assert err.source == NAME
    return err


def assert_error(err: SessionError, path: str, fragment: str) -> None:
    """``err`` reports ``fragment`` at exactly ``path`` (in ``.errors`` and in its message)."""
    matches = [msg for p, msg in err.errors if p == path]
    assert matches, f"no error at {path!r}: {err.errors}"
    assert any(fragment in msg for msg in matches), (path, fragment, matches)
    assert f"{path}: " in str(err)


# ---------------------------------------------------------------------------------------------
# the example, round trips


def test_example_loads() -> None:
    s = load_session(EXAMPLE)
    assert s.format == "marble-session" and s.version == SESSION_VERSION
    assert s.metadata == {"title": "Rose", "created": "2026-12-13T10:00:00Z"}
    assert s.remesh == Remesh(max_edge=0.04, min_edge=0.01)
    assert s.view == View(position=(4, 3, 5), focal_point=(0, 0, 0), up=(0, 1, 0))
    assert s.base_dir == EXAMPLE.absolute().parent and s.source_name == NAME
    obj, comb, vortex = s.steps
    assert isinstance(obj, ObjectStep) and obj.name == "base" and obj.color == "#d94f70"
    assert obj.shape == SphereShape(center=(0, 0, 0), radius=1.0) and obj.pattern is None
    assert isinstance(comb, CombStep) and comb.lam == 0.1 and comb.layout == "concentric"
    assert comb.decay == "exponential" and comb.spine is None and comb.enabled
    tool = comb.tool()
    assert isinstance(tool, Comb) and tool.spacing == 0.5 and tool.lam == 0.1
    assert isinstance(vortex, VortexStep) and vortex.label == "swirl"
    assert isinstance(vortex.tool(), Vortex) and vortex.tool().radius == 0.8


def test_round_trip_is_exact_and_saving_is_deterministic(tmp_path: Path) -> None:
    original = load_session(EXAMPLE)
    first, second = tmp_path / "a.marble.json", tmp_path / "b.marble.json"
    save_session(original, first)
    again = load_session(first)
    assert again == original
    save_session(again, second)
    assert first.read_bytes() == second.read_bytes()
    text = first.read_text(encoding="utf-8")
    assert text.endswith("}\n") and '"lambda": 0.1' in text and '"lam"' not in text
    assert dumps_session(loads_session(text)) == text


@pytest.mark.parametrize(
    "value", [0.1, 1e-17, 123456.789, 1 / 3, 5e-324, 1.7976931348623157e308, -0.0, 2.0**-1074]
)
def test_floats_round_trip_bit_exactly(value: float) -> None:
    # A direction is normalised by the tool, so it takes any finite value; a point and alpha
    # are bounded (MAX_COORDINATE, MAX_STRENGTH) and get the value scaled into their range.
    inside = value if abs(value) <= 1e4 else value * 1e-305
    step = LineStep(point=(inside, 0, 0), direction=(value, 0, 1), alpha=inside, lam=0.5)
    s = Session.new([step])
    back = loads_session(dumps_session(s)).steps[0]
    assert isinstance(back, LineStep)
    assert struct.pack("<d", back.alpha) == struct.pack("<d", inside)
    assert struct.pack("<d", back.point[0]) == struct.pack("<d", inside)
    assert struct.pack("<d", back.direction[0]) == struct.pack("<d", value)


def test_dumps_orders_keys_and_omits_unset_optionals() -> None:
    s = Session.new([SphereStep(center=(0, 0, 0), radius=1.0)], metadata={"z": "1", "a": "2"})
    doc = json.loads(dumps_session(s))
    assert list(doc) == ["format", "version", "metadata", "remesh", "steps"]  # no "view"
    assert list(doc["metadata"]) == ["z", "a"]  # kept as is, not sorted
    assert "max_edge" not in doc["remesh"] and "min_edge" not in doc["remesh"]
    assert doc["steps"] == [{"type": "sphere", "center": [0.0, 0.0, 0.0], "radius": 1.0,
                             "enabled": True}]  # fmt: skip
    assert list(doc["steps"][0])[0] == "type"


def test_python_construction_and_with_steps() -> None:
    weld = WeldStep(point=(0, 0, 0), direction=(0, 0, 2), twist=0.5, label="w")
    s = Session.new([{"type": "sphere", "center": [1, 2, 3], "radius": 0.5}, weld])
    assert isinstance(s.steps[0], SphereStep)
    assert isinstance(s.steps[0].tool(), SphereInsertion) and s.steps[0].tool().radius == 0.5
    assert s.steps[1].tool().direction == (0.0, 0.0, 1.0)  # normalised by the tool
    shorter = s.with_steps(s.steps[:1])
    assert len(shorter.steps) == 1 and len(s.steps) == 2 and shorter != s
    assert s.with_steps(list(s.steps)) == s
    with pytest.raises(ValueError, match="direction"):
        LineStep(point=(0, 0, 0), direction=(0, 0, 0), alpha=1.0, lam=0.5)
    with pytest.raises(ValueError, match="lambda"):
        Session.new([{"type": "line", "point": [0, 0, 0], "direction": [0, 0, 1], "alpha": 1,
                      "lambda": 2}])  # fmt: skip


def test_model_copy_with_update_revalidates_and_rebuilds_the_tool() -> None:
    step = LineStep(point=(0, 0, 0), direction=(0, 0, 1), alpha=1.0, lam=0.5)
    changed = step.model_copy(update={"alpha": 2.0, "lam": 0.25})
    assert changed.tool().alpha == 2.0 and changed.tool().lam == 0.25
    assert step.tool().alpha == 1.0
    with pytest.raises(ValueError, match="lambda"):
        step.model_copy(update={"lam": 3.0})
    loaded = load_session(EXAMPLE)
    assert loaded.model_copy(update={"steps": []}).base_dir == loaded.base_dir


def test_equality_ignores_where_a_session_came_from(tmp_path: Path) -> None:
    path = tmp_path / "copy.marble.json"
    save_session(load_session(EXAMPLE), path)
    assert load_session(path).base_dir == tmp_path
    assert load_session(path) == load_session(EXAMPLE)


def test_metadata_may_hold_any_keys() -> None:
    doc = example()
    doc["metadata"] = {"anything": "goes", "weird key!": "ok", "": ""}
    s = loads_session(json.dumps(doc))
    assert s.metadata == doc["metadata"]
    assert loads_session(dumps_session(s)).metadata == doc["metadata"]


def test_optional_tool_keys_take_their_defaults() -> None:
    doc = example()
    doc["steps"] = [
        {"type": "wave", "pattern": "rings", "point": [0, 0, 0], "direction": [0, 0, 1],
         "amplitude": [0.1], "frequency": [3]},
        {"type": "comb", "point": [0, 0, 0], "direction": [0, 1, 0], "spacing": 0.5,
         "alpha": 0.6, "lambda": 0.1, "layout": "rake", "spine": [1, 0, 0]},
    ]  # fmt: skip
    wave, comb = loads_session(json.dumps(doc)).steps
    assert isinstance(wave, WaveStep) and wave.axis is None and wave.phase is None
    assert wave.tool().phase == (0.0,)
    assert isinstance(comb, CombStep) and comb.decay == "exponential" and comb.spine == (1, 0, 0)


def test_mesh_paths_resolve_against_the_session_folder(tmp_path: Path) -> None:
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "vase.obj").write_text("v 0 0 0\n")
    doc = example()
    doc["steps"] = [{"type": "object", "shape": {"kind": "mesh", "path": "meshes/vase.obj"}}]
    path = tmp_path / NAME
    path.write_text(json.dumps(doc))
    shape = load_session(path).steps[0].shape
    assert isinstance(shape, MeshShape)
    assert shape.resolve(tmp_path) == tmp_path / "meshes" / "vase.obj"
    assert MeshShape(path="/abs/x.stl").resolve(tmp_path, allow_outside=True) == Path(
        "/abs/x.stl")
    # Without a folder (a string, no base_dir) the file is not looked for.
    loads_session(json.dumps(doc))
    with pytest.raises(SessionError, match=r"steps\[0\]\.shape\.path: mesh file not found"):
        loads_session(json.dumps(doc), source=NAME, base_dir=tmp_path / "elsewhere")


def test_torus_and_pattern_models() -> None:
    TorusShape(center=(0, 0, 0), axis=(0, 0, 1), major_radius=1, minor_radius=0.25)
    with pytest.raises(ValueError, match="major_radius"):
        TorusShape(center=(0, 0, 0), axis=(0, 0, 1), major_radius=1, minor_radius=1)
    p = Pattern(kind="stripes", period=0.5, colors=["#000000", "#FFFFFF"])
    assert p.axis == (0, 0, 1) and p.center == (0, 0, 0)


# ---------------------------------------------------------------------------------------------
# every error rule of session-v1.md: file name + exact JSON path + what was expected

HEADER = '{"format": "marble-session", "version": 1, "steps": '


def edit(change: Callable[[dict[str, Any]], Any]) -> str:
    doc = example()
    change(doc)
    return json.dumps(doc)


def step(index: int, **changes: Any) -> str:
    return edit(lambda d: d["steps"][index].update(changes))


def add_step(new: dict[str, Any]) -> str:
    return edit(lambda d: d["steps"].append(new))


def wave(**changes: Any) -> dict[str, Any]:
    w = {"type": "wave", "pattern": "eggcrate", "point": [0, 0, 0], "direction": [0, 0, 1],
         "amplitude": [0.1, 0.2], "frequency": [1, 2]}  # fmt: skip
    w.update(changes)
    return w


def line(**changes: Any) -> dict[str, Any]:
    w = {"type": "line", "point": [0, 0, 0], "direction": [0, 0, 1], "alpha": 1, "lambda": 0.5}
    w.update(changes)
    return w


def pop(*keys: str | int) -> str:
    def change(d: Any) -> None:
        for k in keys[:-1]:
            d = d[k]
        del d[keys[-1]]

    return edit(change)


CASES: list[tuple[str, str | bytes, str, str]] = [
    # (id, file content, json path, expected message fragment)
    ("not-json", '{"format": "marble-session",\n  "version": 1,\n  "steps": [,]}', "<root>",
     "invalid JSON at line 3 column 13"),
    ("empty-file", "", "<root>", "invalid JSON at line 1 column 1"),
    ("trailing-garbage", edit(lambda d: None) + "x", "<root>", "invalid JSON"),
    ("top-level-list", "[1, 2]", "<root>", "must hold a JSON object"),
    ("nan", HEADER + '[{"type": "sphere", "center": [0, NaN, 0], "radius": 1}]}',
     "steps[0].center[1]", "must be a finite number, got NaN"),
    ("infinity", HEADER + '[{"type": "sphere", "center": [0, 0, 0], "radius": Infinity}]}',
     "steps[0].radius", "must be a finite number, got Infinity"),
    ("minus-infinity", edit(lambda d: None).replace('"max_edge": 0.04', '"max_edge": -Infinity'),
     "remesh.max_edge", "must be a finite number, got -Infinity"),
    ("overflowing-float", step(1, alpha=0).replace('"alpha": 0', '"alpha": 1e400'),
     "steps[1].alpha", "must be a finite number, got 1e400"),
    ("unknown-top-key", edit(lambda d: d.update(stpes=[])), "stpes", "unknown key"),
    ("unknown-step-key", step(1, colour="#ffffff"), "steps[1].colour", "unknown key"),
    ("unknown-shape-key", edit(lambda d: d["steps"][0]["shape"].update(radus=1)),
     "steps[0].shape.radus", "did you mean 'radius'"),
    ("unknown-remesh-key", edit(lambda d: d["remesh"].update(max_edges=1)),
     "remesh.max_edges", "unknown key"),
    ("unknown-view-key", edit(lambda d: d["view"].update(fov=30)), "view.fov", "unknown key"),
    ("unknown-pattern-key",
     step(0, pattern={"kind": "rings", "period": 1, "colors": ["#000000"], "colours": []}),
     "steps[0].pattern.colours", "unknown key"),
    ("python-name-not-json-key", add_step({**line(), "lam": 0.5}), "steps[3].lam", "unknown key"),
    ("missing-steps", pop("steps"), "steps", "missing required key"),
    ("missing-step-key", pop("steps", 1, "spacing"), "steps[1].spacing", "missing required key"),
    ("missing-lambda", pop("steps", 2, "lambda"), "steps[2].lambda", "missing required key"),
    ("missing-shell-shape", pop("steps", 2, "shape"), "steps[2].shape", "missing required key"),
    ("missing-shape-key", pop("steps", 0, "shape", "radius"), "steps[0].shape.radius",
     "missing required key"),
    ("missing-view-up", pop("view", "up"), "view.up", "missing required key"),
    ("missing-type", pop("steps", 1, "type"), "steps[1].type", "missing required key"),
    ("steps-not-list", edit(lambda d: d.update(steps={})), "steps", "must be a list"),
    ("step-not-object", edit(lambda d: d["steps"].append(3)), "steps[3]", "must be an object"),
    ("vector-as-string", edit(lambda d: d["view"].update(position="4 3 5")), "view.position",
     "must be a list of exactly 3 numbers"),
    ("vector-too-short", step(1, point=[0, 0]), "steps[1].point", "exactly 3 numbers"),
    ("vector-element", edit(lambda d: d["view"].update(position=[4, "3", 5])),
     "view.position[1]", "must be a number, got '3'"),
    ("enabled-not-bool", step(2, enabled="yes"), "steps[2].enabled", "must be true or false"),
    ("enabled-as-int", step(2, enabled=1), "steps[2].enabled", "must be true or false, got 1"),
    ("label-not-string", step(2, label=5), "steps[2].label", "must be a string, got 5"),
    ("metadata-not-string", edit(lambda d: d["metadata"].update(rev=3)), "metadata.rev",
     "must be a string, got 3"),
    ("metadata-not-object", edit(lambda d: d.update(metadata=[])), "metadata",
     "must be an object"),
    ("string-number", step(1, alpha="0.6"), "steps[1].alpha", "must be a number, got '0.6'"),
    ("bool-number", edit(lambda d: d["steps"][0]["shape"].update(radius=True)),
     "steps[0].shape.radius", "must be a number, got true"),
    ("bool-max-vertices", edit(lambda d: d["remesh"].update(max_vertices=True)),
     "remesh.max_vertices", "must be an integer, got true"),
    ("float-max-vertices", edit(lambda d: d["remesh"].update(max_vertices=2e6)),
     "remesh.max_vertices", "must be an integer, got 2000000.0"),
    ("zero-direction", step(1, direction=[0, 0, 0]), "steps[1].direction",
     "must be a nonzero vector"),
    ("zero-up", edit(lambda d: d["view"].update(up=[0, 0, 0])), "view.up", "nonzero"),
    ("zero-torus-axis", step(0, shape={"kind": "torus", "center": [0, 0, 0], "axis": [0, 0, 0],
                                        "major_radius": 1, "minor_radius": 0.2}),
     "steps[0].shape.axis", "nonzero"),
    ("torus-minor-too-big", step(0, shape={"kind": "torus", "center": [0, 0, 0],
                                            "axis": [0, 0, 1], "major_radius": 1,
                                            "minor_radius": 1}),
     "steps[0].shape.minor_radius", "less than major_radius"),
    ("box-size", step(0, shape={"kind": "box", "center": [0, 0, 0], "size": [1, 0, 1]}),
     "steps[0].shape.size[1]", "must be > 0"),
    ("negative-radius", edit(lambda d: d["steps"][0]["shape"].update(radius=-1)),
     "steps[0].shape.radius", "must be > 0, got -1"),
    ("lambda-exponential-high", step(1, **{"lambda": 1.5}), "steps[1].lambda",
     "must be in (0, 1) for exponential decay, got 1.5"),
    ("lambda-exponential-zero", step(1, **{"lambda": 0}), "steps[1].lambda",
     "must be in (0, 1) for exponential decay"),
    ("lambda-hyperbolic", add_step(line(decay="hyperbolic", **{"lambda": -2})),
     "steps[3].lambda", "must be > 0 for hyperbolic decay"),
    ("unknown-decay", add_step(line(decay="linear")), "steps[3].decay",
     "'exponential' or 'hyperbolic'"),
    ("vortex-hyperbolic", step(2, decay="hyperbolic"), "steps[2].decay",
     "vortex supports only exponential decay"),
    ("unknown-step-type", step(1, type="smear"), "steps[1].type",
     "must be one of 'object', 'sphere', 'line', 'comb', 'shell', 'vortex', 'wave', 'weld', "
     "got 'smear'"),
    ("step-type-not-string", step(1, type=["comb"]), "steps[1].type", "must be one of"),
    ("unknown-shape-kind", edit(lambda d: d["steps"][0]["shape"].update(kind="cone")),
     "steps[0].shape.kind", "got 'cone'"),
    ("bad-colour-name", step(0, color="red"), "steps[0].color", "#rrggbb"),
    ("bad-colour-short", step(0, color="#12345"), "steps[0].color", "#rrggbb"),
    ("bad-pattern-colour", step(0, pattern={"kind": "rings", "period": 1, "colors": ["#zzzzzz"]}),
     "steps[0].pattern.colors[0]", "#rrggbb"),
    ("empty-pattern-colours", step(0, pattern={"kind": "rings", "period": 1, "colors": []}),
     "steps[0].pattern.colors", "must not be empty"),
    ("unknown-pattern-kind", step(0, pattern={"kind": "dots", "period": 1, "colors": ["#000000"]}),
     "steps[0].pattern.kind", "got 'dots'"),
    ("wave-eggcrate-amplitude", add_step(wave(amplitude=[0.1])), "steps[3].amplitude",
     "must have 2 entries for pattern 'eggcrate', got 1"),
    ("wave-rings-amplitude", add_step(wave(pattern="rings", frequency=[1])),
     "steps[3].amplitude", "must have 1 entry for pattern 'rings', got 2"),
    ("wave-phase-length", add_step(wave(phase=[0, 0, 0])), "steps[3].phase", "2 entries"),
    ("wave-amplitude-element", add_step(wave(amplitude=[0.1, "x"])), "steps[3].amplitude[1]",
     "must be a number, got 'x'"),
    ("min-edge-too-big", edit(lambda d: d["remesh"].update(min_edge=0.02)), "remesh.min_edge",
     "must be less than max_edge / 2"),
    ("min-angle-too-big", edit(lambda d: d["remesh"].update(min_angle=20)), "remesh.min_angle",
     "less than max_angle"),
    ("max-angle-range", edit(lambda d: d["remesh"].update(max_angle=180)), "remesh.max_angle",
     "must be < 180"),
    ("view-angle-range", edit(lambda d: d["view"].update(view_angle=0)), "view.view_angle",
     "must be > 0"),
    ("view-at-focal-point", edit(lambda d: d["view"].update(position=[0, 0, 0])),
     "view.focal_point", "must differ from position"),
    ("missing-mesh", add_step({"type": "object", "shape": {"kind": "mesh", "path": "no.obj"}}),
     "steps[3].shape.path", "mesh file not found"),
    ("empty-mesh-path", add_step({"type": "object", "shape": {"kind": "mesh", "path": ""}}),
     "steps[3].shape.path", "must not be empty"),
    ("newer-version", edit(lambda d: d.update(version=3, future_key=1)), "version",
     "this file is version 3, but this Marble reads session files up to version 1; "
     "update Marble to open it"),
    ("version-string", edit(lambda d: d.update(version="1")), "version",
     "must be an integer, got '1'"),
    ("version-bool", edit(lambda d: d.update(version=True)), "version", "must be an integer"),
    ("version-float", edit(lambda d: d.update(version=1.0)), "version", "must be an integer"),
    ("version-zero", edit(lambda d: d.update(version=0)), "version", "no older session format"),
    ("missing-version", pop("version"), "version", "missing required key"),
    ("format-wrong", edit(lambda d: d.update(format="marble")), "format",
     "must be 'marble-session', got 'marble'"),
    ("format-missing", pop("format"), "format", "missing required key"),
    ("duplicate-top-key", HEADER + '[], "steps": []}', "steps", "duplicate key"),
    ("duplicate-nested-key",
     HEADER + '[{"type": "sphere", "center": [0, 0, 0], "radius": 1, "radius": 2}]}',
     "steps[0].radius", "duplicate key"),
    ("deep-nesting", "[" * 100_000 + "]" * 100_000, "<root>", "nested too deeply"),
    ("deep-nesting-inside",
     '{"format": "marble-session", "version": 1, "metadata": {"a": ' + "[" * 50_000, "<root>",
     "nested too deeply"),
    ("not-utf8", b'{"format": "marble-session",\n "version": 1, "metadata": {"t": "\xff"}}',
     "<root>", "not UTF-8 text: invalid byte 0xff at line 2 column 35"),
    ("utf16", '{"format": "marble-session"}'.encode("utf-16"), "<root>", "not UTF-8"),
]  # fmt: skip


@pytest.mark.parametrize(("text", "path", "fragment"), [c[1:] for c in CASES],
                         ids=[c[0] for c in CASES])  # fmt: skip
def test_error_rule(text: str | bytes, path: str, fragment: str, tmp_path: Path) -> None:
    err = refusal(text, tmp_path)
    assert_error(err, path, fragment)


def test_unknown_step_type_is_one_error(tmp_path: Path) -> None:
    err = refusal(step(1, type="smear"), tmp_path)
    assert len(err.errors) == 1


def test_newer_version_is_refused_before_the_rest(tmp_path: Path) -> None:
    err = refusal(edit(lambda d: d.update(version=2, steps="future", remesh=1)), tmp_path)
    assert [p for p, _ in err.errors] == ["version"]


def test_several_errors_in_one_line(tmp_path: Path) -> None:
    def change(d: dict[str, Any]) -> None:
        d["steps"][1]["lambda"] = 1.5
        d["steps"][2]["direction"] = [0, 0, 0]
        d["steps"][0]["color"] = "pink"
        d["remesh"]["min_edge"] = 0.5
        d["tpyo"] = 1

    err = refusal(edit(change), tmp_path)
    paths = [p for p, _ in err.errors]
    assert set(paths) == {"steps[1].lambda", "steps[2].direction", "steps[0].color",
                          "remesh.min_edge", "tpyo"}  # fmt: skip
    message = str(err)
    assert message.count("; ") == 4 and "\n" not in message
    assert "steps[1].lambda: must be in (0, 1) for exponential decay, got 1.5; " in message


def test_a_flood_of_errors_is_capped() -> None:
    doc = '{"format": "marble-session", "version": 1, "steps": [' + ", ".join(["0"] * 5000) + "]}"
    with pytest.raises(SessionError) as info:
        loads_session(doc, source=NAME)
    errors = info.value.errors
    assert errors[0] == ("steps[0]", "must be an object, got 0")
    assert 1000 <= len(errors) <= 1001 and "more problems" in errors[-1][1]
    assert len(str(info.value)) < 5000 and "... and" in str(info.value)


def test_error_message_is_one_line_even_for_odd_names() -> None:
    with pytest.raises(SessionError) as info:
        loads_session('{"format": 1', source="a\nb\u2028c.json")
    assert len(str(info.value).splitlines()) == 1
    assert str(info.value).startswith("a\\x0ab\\u2028c.json: <root>: invalid JSON")


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(SessionError, match=r"^nowhere\.marble\.json: <root>: file not found"):
        load_session(tmp_path / "nowhere.marble.json")


def test_directory(tmp_path: Path) -> None:
    (tmp_path / "d.marble.json").mkdir()
    with pytest.raises(SessionError, match=r"^d\.marble\.json: <root>: is a directory"):
        load_session(tmp_path / "d.marble.json")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs named pipes")
def test_fifo_is_refused_without_blocking(tmp_path: Path) -> None:
    os.mkfifo(tmp_path / "pipe.json")
    with pytest.raises(SessionError, match="not a regular file"):
        load_session(tmp_path / "pipe.json")


def test_permission_denied(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Root reads files whatever their mode, so simulate the OS refusing to open the file.
    path = tmp_path / NAME
    path.write_text(EXAMPLE.read_text())
    real_open = open

    def refusing_open(file, *args, **kwargs):
        if Path(file) == path:
            raise PermissionError(13, "Permission denied", str(file))
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr("builtins.open", refusing_open)
    with pytest.raises(SessionError, match="permission denied"):
        load_session(path)


def test_oversized_file_is_refused_without_reading(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "big.marble.json"
    with open(path, "wb") as f:
        f.truncate(MAX_SESSION_BYTES + 1)  # sparse: instant

    def no_open(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("the file was opened")

    monkeypatch.setattr(loader_module, "open", no_open, raising=False)
    t0 = time.perf_counter()
    with pytest.raises(SessionError, match=r"^big\.marble\.json: <root>: file is too large"):
        load_session(path)
    assert time.perf_counter() - t0 < 0.5


def test_size_limit_is_inclusive(tmp_path: Path) -> None:
    text = EXAMPLE.read_bytes()
    path = tmp_path / NAME
    path.write_bytes(text + b" " * (MAX_SESSION_BYTES - len(text)))
    assert load_session(path) == load_session(EXAMPLE)  # exactly the limit: fine
    with pytest.raises(SessionError, match="too large"):
        loads_session(text + b" " * (MAX_SESSION_BYTES - len(text) + 1))


def test_utf8_byte_order_mark_is_accepted() -> None:
    assert loads_session(b"\xef\xbb\xbf" + EXAMPLE.read_bytes()) == load_session(EXAMPLE)


def test_lone_surrogates_are_refused() -> None:
    doc = EXAMPLE.read_text().replace('"Rose"', '"\\ud800"')
    with pytest.raises(SessionError, match=r"metadata\.title: must be valid Unicode"):
        loads_session(doc)


def test_migrations_run_for_older_versions(monkeypatch: pytest.MonkeyPatch) -> None:
    def v0_to_v1(doc: dict[str, Any]) -> dict[str, Any]:
        doc = dict(doc)
        doc["steps"] = doc.pop("history")
        return doc

    monkeypatch.setitem(session_module.MIGRATIONS, 0, v0_to_v1)
    old = {"format": "marble-session", "version": 0, "history": example()["steps"]}
    migrated = loads_session(json.dumps(old))
    assert migrated.version == 1 and migrated.steps == load_session(EXAMPLE).steps
    with pytest.raises(SessionError, match="must be between 0 and 1, got -1"):
        loads_session(json.dumps({**old, "version": -1}))


# ---------------------------------------------------------------------------------------------
# JSON paths follow the models' annotations, however they nest (nothing lists the nesting)

#: A document holding every model of the schema: each step type, each shape kind, a pattern on
#: an object and on a sphere step, remesh settings and a view.
EVERY_MODEL: dict[str, Any] = {
    "format": "marble-session", "version": 1, "metadata": {"title": "all"},
    "remesh": {"max_edge": 0.2, "min_edge": 0.05},
    "view": {"position": [0, 0, 5], "focal_point": [0, 0, 0], "up": [0, 1, 0]},
    "steps": [
        {"type": "object", "shape": {"kind": "sphere", "center": [0, 0, 0], "radius": 1},
         "pattern": {"kind": "rings", "period": 0.5, "colors": ["#000000", "#ffffff"]}},
        {"type": "object", "shape": {"kind": "torus", "center": [0, 0, 0], "axis": [0, 0, 1],
                                     "major_radius": 1, "minor_radius": 0.25}},
        {"type": "object", "shape": {"kind": "box", "center": [0, 0, 0], "size": [1, 2, 3]}},
        {"type": "object", "shape": {"kind": "cylinder", "center": [0, 0, 0],
                                     "axis": [0, 0, 1], "radius": 1, "height": 2}},
        {"type": "object", "shape": {"kind": "mesh", "path": "bunny.obj"}},
        {"type": "sphere", "center": [0, 0, 0], "radius": 0.5,
         "pattern": {"kind": "stripes", "period": 0.1, "colors": ["#102030"]}},
        line(),
        {"type": "comb", "point": [0, 0, 0], "direction": [0, 0, 1], "alpha": 0.5,
         "lambda": 0.5, "spacing": 0.3},
        {"type": "shell", "shape": "spherical", "point": [0, 0, 0], "direction": [0, 0, 1],
         "radius": 1, "alpha": 0.5, "lambda": 0.5},
        {"type": "vortex", "shape": "cylindrical", "point": [0, 0, 0], "direction": [0, 0, 1],
         "radius": 1, "alpha": 0.5, "lambda": 0.5},
        wave(),
        {"type": "weld", "point": [0, 0, 0], "direction": [0, 0, 1], "twist": 1},
    ],
}  # fmt: skip


def _models_named_in(annotation: Any) -> set[type[BaseModel]]:
    """The model classes anywhere in ``annotation`` (through unions, lists, dicts, Annotated)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return {annotation}
    return set().union(*(_models_named_in(arg) for arg in typing.get_args(annotation)))


def _schema_models() -> set[type[BaseModel]]:
    """Every model class reachable from :class:`Session` through the fields' annotations."""
    seen: set[type[BaseModel]] = set()
    todo: list[type[BaseModel]] = [Session]
    while todo:
        model = todo.pop()
        if model not in seen:
            seen.add(model)
            for field in model.model_fields.values():
                todo.extend(_models_named_in(field.annotation))
    return seen


def _nested_models(
    value: Any, where: tuple[str | int, ...] = ()
) -> Iterator[tuple[tuple[str | int, ...], BaseModel]]:
    """``(json keys, model)`` for every model inside a validated ``value`` (from its values)."""
    if isinstance(value, BaseModel):
        yield where, value
        for name, field in type(value).model_fields.items():
            yield from _nested_models(getattr(value, name), (*where, field.alias or name))
    elif isinstance(value, list | tuple):
        for i, item in enumerate(value):
            yield from _nested_models(item, (*where, i))
    elif isinstance(value, dict):
        for key, item in value.items():
            yield from _nested_models(item, (*where, key))


def _json_path(where: tuple[str | int, ...]) -> str:
    return "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in where).lstrip(".")


def _every_model_with(
    where: tuple[str | int, ...], *, add: str | None = None, remove: str | None = None
) -> str:
    """:data:`EVERY_MODEL` as JSON, with key ``add`` added to (or ``remove`` removed from) the
    object at ``where``."""
    doc = json.loads(json.dumps(EVERY_MODEL))
    node = doc
    for key in where:
        node = node[key]
    if add is not None:
        node[add] = 1
    if remove is not None:
        del node[remove]
    return json.dumps(doc)


def test_every_nested_model_reports_errors_at_its_json_path() -> None:
    """An unknown key and a missing key inside every model of the schema, wherever it nests:
    each is reported at its exact JSON path, with the suggestion from the right model."""
    found = list(_nested_models(loads_session(json.dumps(EVERY_MODEL))))
    assert {type(model) for _, model in found} == _schema_models(), "a model is not covered"
    for where, model in found:
        fields = {field.alias or name: field for name, field in type(model).model_fields.items()}
        name = max(fields, key=len)
        typo = name + "x"
        with pytest.raises(SessionError) as info:
            loads_session(_every_model_with(where, add=typo))
        assert info.value.errors == [
            (_json_path((*where, typo)), f"unknown key (a typo? did you mean {name!r}?)")
        ]
        for key, field in fields.items():
            if field.is_required() and key not in ("format", "version"):  # (the header's)
                with pytest.raises(SessionError) as info:
                    loads_session(_every_model_with(where, remove=key))
                assert (_json_path((*where, key)), "missing required key") in info.value.errors


class _Leaf(BaseModel):
    model_config = ConfigDict(extra="forbid")
    size: float
    lam: float = Field(0.5, alias="lambda")


class _Branch(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["branch"]
    leaves: list[_Leaf]
    named: dict[str, _Leaf] = {}


class _Twig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["twig"]
    leaf: _Leaf | None = None
    pair: tuple[_Leaf, _Leaf] | None = None
    either: _Leaf | _Branch | None = None  # a plain union: pydantic names the member it tried
    other: _Leaf | None = Field(None, alias="class")


class _Tree(BaseModel):
    model_config = ConfigDict(extra="forbid")
    parts: list[Annotated[_Branch | _Twig, Field(discriminator="kind")]]


def test_a_new_nested_model_needs_no_change_for_its_error_paths() -> None:
    """Models the loader has never seen, nested in every way pydantic allows: the JSON paths
    (and the suggestions) come from the annotations alone."""
    doc = {"parts": [
        {"kind": "branch", "leaves": [{"size": 1}, {"size": "big"}], "named": {"a": {"sise": 1}}},
        {"kind": "twig", "leaf": {"size": 1, "lamda": 2}, "pair": [{"size": 1}, {}],
         "class": {"sise": 1, "size": 2}},
        {"kind": "bush"},
        {"kind": "twig", "either": {"size": 1, "colour": 2}},
    ]}  # fmt: skip
    with pytest.raises(ValidationError) as info:
        _Tree.model_validate(doc, by_alias=True, by_name=False)
    errors = dict(describe_error(e, _Tree) for e in info.value.errors(include_url=False))
    assert set(errors) == {
        "parts[0].leaves[1].size", "parts[0].named.a.sise", "parts[0].named.a.size",
        "parts[1].leaf.lamda", "parts[1].pair[1].size", "parts[1].class.sise", "parts[2].kind",
        "parts[3].either.colour", "parts[3].either.kind", "parts[3].either.leaves",
        "parts[3].either.size",
    }  # fmt: skip
    assert errors["parts[0].named.a.sise"] == "unknown key (a typo? did you mean 'size'?)"
    assert errors["parts[1].leaf.lamda"] == "unknown key (a typo? did you mean 'lambda'?)"
    assert errors["parts[1].pair[1].size"] == "missing required key"
    assert errors["parts[1].class.sise"] == "unknown key (a typo? did you mean 'size'?)"
    assert errors["parts[2].kind"] == "must be one of 'branch', 'twig', got 'bush'"
    assert errors["parts[3].either.colour"] == "unknown key (a typo?)"


# ---------------------------------------------------------------------------------------------
# fuzzing: loads_session returns a Session or raises SessionError, never anything else

VOCAB = ["format", "version", "steps", "metadata", "remesh", "view", "type", "kind", "shape",
         "center", "radius", "point", "direction", "alpha", "lambda", "decay", "spacing",
         "pattern", "amplitude", "frequency", "phase", "axis", "colors", "color", "period",
         "enabled", "label", "min_edge", "max_edge", "position", "up", "focal_point", "path",
         "sphere", "object", "comb", "wave", "mesh", "torus", "rings", "eggcrate", "hyperbolic",
         "marble-session"]  # fmt: skip

scalars = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**30), max_value=10**30)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=10)
    | st.sampled_from(VOCAB)
)
keys = st.sampled_from(VOCAB) | st.text(max_size=6)
json_values = st.recursive(
    scalars,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(keys, inner, max_size=5),
    max_leaves=25,
)


def check_contract(text: str | bytes, source: str = "fuzz.marble.json") -> None:
    try:
        result = loads_session(text, source=source)
    except SessionError as err:
        message = str(err)
        assert message.startswith(source + ": ")
        assert len(message.splitlines()) == 1
        assert err.errors and all(isinstance(p, str) and isinstance(m, str) for p, m in err.errors)
    else:
        assert isinstance(result, Session)
        assert loads_session(dumps_session(result)) == result


FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(value=json_values, placement=st.sampled_from(["root", "body", "step", "steps"]))
def test_fuzz_arbitrary_json(value: Any, placement: str) -> None:
    header = {"format": "marble-session", "version": 1}
    if placement == "root":
        doc: Any = value
    elif placement == "body":
        doc = {**header, "steps": [], **value} if isinstance(value, dict) else value
    elif placement == "step":
        doc = {**header, "steps": [value]}
    else:
        doc = {**header, "steps": value}
    check_contract(json.dumps(doc, allow_nan=True))


@FUZZ
@given(data=st.data())
def test_fuzz_mutated_bytes(data: st.DataObject) -> None:
    raw = bytearray(EXAMPLE.read_bytes())
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["flip", "delete", "truncate", "insert"]))
        if not raw:
            break
        i = data.draw(st.integers(0, len(raw) - 1))
        if op == "flip":
            raw[i] ^= 1 << data.draw(st.integers(0, 7))
        elif op == "delete":
            del raw[i : i + data.draw(st.integers(1, 8))]
        elif op == "truncate":
            del raw[i:]
        else:
            raw[i:i] = data.draw(st.binary(min_size=1, max_size=4))
    check_contract(bytes(raw))


@FUZZ
@given(data=st.data())
def test_fuzz_edited_documents(data: st.DataObject) -> None:
    doc: Any = example()
    for _ in range(data.draw(st.integers(1, 3))):
        node = doc  # walk down to a random container
        while True:
            children = list(node.items()) if isinstance(node, dict) else list(enumerate(node))
            children = [(k, v) for k, v in children if isinstance(v, dict | list) and v]
            if not children or data.draw(st.booleans()):
                break
            node = data.draw(st.sampled_from(children))[1]
        op = data.draw(st.sampled_from(["drop", "add", "replace"]))
        if isinstance(node, dict):
            if op == "drop" and node:
                del node[data.draw(st.sampled_from(sorted(node)))]
            elif op == "add":
                node[data.draw(keys)] = data.draw(json_values)
            elif node:
                node[data.draw(st.sampled_from(sorted(node)))] = data.draw(json_values)
        elif isinstance(node, list):
            if op == "drop" and node:
                del node[data.draw(st.integers(0, len(node) - 1))]
            elif op == "add":
                node.append(data.draw(json_values))
            elif node:
                node[data.draw(st.integers(0, len(node) - 1))] = data.draw(json_values)
    check_contract(json.dumps(doc, allow_nan=True))


# ---------------------------------------------------------------------------------------------
# saving: backups, failures, SIGKILL durability


def temp_files(folder: Path, name: str) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(f".{name}."))


def test_backup_holds_the_previous_content(tmp_path: Path) -> None:
    path = tmp_path / NAME
    bak = tmp_path / f"{NAME}.bak"
    first = load_session(EXAMPLE)
    second = first.with_steps(first.steps[:1])
    third = first.with_steps([])
    save_session(first, path)
    assert not bak.exists()
    save_session(second, path)
    assert load_session(bak) == first and load_session(path) == second
    bak_bytes = bak.read_bytes()
    save_session(second, path)  # identical content: nothing changes, the backup is kept
    assert bak.read_bytes() == bak_bytes
    save_session(third, path)
    assert load_session(bak) == second and load_session(path) == third
    assert temp_files(tmp_path, NAME) == []


@pytest.mark.skipif(not hasattr(os, "link"), reason="needs hard links")
def test_backup_that_is_the_target_file_leaves_no_temp(tmp_path: Path) -> None:
    # A save killed between its backup and its final rename leaves NAME.bak and NAME as two
    # names of one file; rename() between two such names does nothing and must not leak.
    path = tmp_path / NAME
    save_session(load_session(EXAMPLE), path)
    os.link(path, tmp_path / f"{NAME}.bak")
    save_session(Session.new(), path)
    assert load_session(tmp_path / f"{NAME}.bak") == load_session(EXAMPLE)
    assert load_session(path) == Session.new()
    assert temp_files(tmp_path, NAME) == []


@pytest.mark.skipif(not hasattr(os, "symlink"), reason="needs symlinks")
def test_saving_through_a_symlink_replaces_the_file_it_points_to(tmp_path: Path) -> None:
    real = tmp_path / "real.marble.json"
    save_session(Session.new(), real)
    link = tmp_path / "link.marble.json"
    link.symlink_to(real)
    save_session(load_session(EXAMPLE), link)
    assert link.is_symlink() and load_session(real) == load_session(EXAMPLE)


@pytest.mark.skipif(os.name != "posix", reason="POSIX file modes")
def test_save_keeps_the_file_mode(tmp_path: Path) -> None:
    path = tmp_path / NAME
    save_session(Session.new(), path)
    path.chmod(0o640)
    save_session(load_session(EXAMPLE), path)
    assert path.stat().st_mode & 0o777 == 0o640


def test_failed_save_leaves_the_old_file_and_no_temp(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / NAME
    save_session(load_session(EXAMPLE), path)
    before = path.read_bytes()

    real_replace = os.replace

    def failing_replace(src: Any, dst: Any) -> None:
        if Path(dst) == path:
            raise OSError(28, "No space left on device")
        real_replace(src, dst)

    monkeypatch.setattr(saving_module.os, "replace", failing_replace)
    with pytest.raises(OSError, match=r"cannot save .*rose\.marble\.json.*No space left"):
        save_session(Session.new(), path)
    assert path.read_bytes() == before
    assert temp_files(tmp_path, NAME) == []


def test_save_into_missing_folder_raises_oserror(tmp_path: Path) -> None:
    with pytest.raises(OSError, match="cannot save"):
        save_session(Session.new(), tmp_path / "missing" / NAME)


def _big_session(seed: int) -> Session:
    rng = random.Random(seed)
    steps = [
        LineStep(point=(rng.random(), rng.random(), rng.random()), direction=(0, 0, 1),
                 alpha=rng.random(), lam=0.5, label=f"line {i}")
        for i in range(100)
    ]  # fmt: skip
    return Session.new(steps, metadata={"seed": str(seed)})


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_sigkill_during_saves_never_breaks_the_file(tmp_path: Path) -> None:
    """Kill a saving process at random moments: the target and its backup always load.

    The temporary files of the one save in flight when the process dies (its data file and,
    briefly, its backup link) may be left behind; the next save removes them, so they never
    accumulate.
    """
    contents = (_big_session(1), _big_session(2))
    texts = {id(c): dumps_session(c) for c in contents}
    path = tmp_path / NAME
    bak = tmp_path / f"{NAME}.bak"
    rng = random.Random(1234)
    t0 = time.perf_counter()
    for _ in range(20):
        read_end, write_end = os.pipe()
        pid = os.fork()
        if pid == 0:  # child: save forever, alternating the two contents
            code = 1
            try:
                os.close(read_end)
                # Serialise once, so that the saves spend their time in the file operations.
                saving_module.dumps_session = lambda s: texts[id(s)]  # type: ignore
                save_session(contents[0], path)
                os.write(write_end, b"r")
                i = 1
                while True:
                    save_session(contents[i % 2], path)
                    i += 1
            except BaseException:
                code = 2
            finally:
                os._exit(code)
        os.close(write_end)
        assert os.read(read_end, 1) == b"r", "child failed before its first save"
        os.close(read_end)
        time.sleep(rng.uniform(0.0, 0.03))
        os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
        assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL
        assert load_session(path) in contents
        if bak.exists():
            assert load_session(bak) in contents
        assert len(temp_files(tmp_path, NAME)) <= 2
    save_session(contents[0], path)
    save_session(contents[1], path)
    assert temp_files(tmp_path, NAME) == []
    assert time.perf_counter() - t0 < 10


def test_module_stays_pure() -> None:
    forbidden = {"PySide6", "pyvistaqt", "pyopencl", "vtk", "app", "opencl"}
    files = sorted(Path(session_module.__file__).parent.glob("*.py"))
    assert len(files) >= 5  # the package and its modules
    for file in files:
        source = file.read_text()
        imported = set(re.findall(r"^\s*(?:from|import)\s+([A-Za-z_]\w*)", source, re.M))
        assert not imported & forbidden, file.name
        assert "pickle" not in imported and "eval(" not in source, file.name
    assert sys.modules["marble_core.session"] is session_module
