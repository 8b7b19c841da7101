"""Variations: determinism, validity, ranges, small strengths, the contact sheet, the CLI."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from app import vary_cmd
from app.vary_cmd import CONTACT_SHEET, LABEL_HEIGHT, sheet_layout, variant_names
from marble_core.scene import Scene
from marble_core.session import (
    Session,
    SessionError,
    dumps_session,
    load_session,
    loads_session,
)
from marble_core.variations import APPENDED_LABEL, make_variations, scene_extent

ROOT = Path(__file__).resolve().parents[1]
SESSIONS = ROOT / "assets" / "sessions"
ROSE = SESSIONS / "fig8-rose.marble.json"
THUMB = ["--thumb-size", "64x48", "--max-edge", "0.15", "--backend", "numpy"]

#: Every tool type and option, so the range checks see them all.
ALL_TOOLS = {
    "format": "marble-session", "version": 1, "remesh": {"max_edge": 0.2},
    "steps": [
        {"type": "object", "shape": {"kind": "sphere", "center": [0, 0, 0], "radius": 1.0}},
        {"type": "object", "shape": {"kind": "torus", "center": [0, 0, 0], "axis": [0, 0, 1],
                                     "major_radius": 1.6, "minor_radius": 0.2}},
        {"type": "sphere", "center": [0.5, 0.2, 0.1], "radius": 0.3},
        {"type": "line", "point": [0, 0, 0], "direction": [0, 0, 1], "alpha": 0.5,
         "lambda": 0.2},
        {"type": "line", "point": [0, 0, 0], "direction": [1, 1, 0], "alpha": -0.3,
         "lambda": 0.4, "decay": "hyperbolic"},
        {"type": "comb", "point": [0, 0, 0], "direction": [1, 0, 0], "alpha": 0.4,
         "lambda": 0.999, "spacing": 0.5},
        {"type": "comb", "layout": "rake", "point": [0, 0.3, 0], "direction": [1, 0, 0],
         "spine": [0, 1, 0], "alpha": 0.6, "lambda": 1e-5, "spacing": 0.7},
        {"type": "shell", "shape": "spherical", "point": [0, 0, 0], "direction": [0, 1, 0],
         "radius": 0.8, "alpha": 1.0, "lambda": 0.3},
        {"type": "vortex", "shape": "cylindrical", "point": [0, 0, 0], "direction": [1, 0, 0],
         "radius": 0.6, "alpha": 1.5, "lambda": 0.5},
        {"type": "wave", "pattern": "eggcrate", "point": [0, 0, 0], "direction": [0, 0, 1],
         "axis": [1, 0, 0], "amplitude": [0.05, -0.03], "frequency": [6, 4],
         "phase": [0, 1]},
        {"type": "wave", "pattern": "rings", "point": [0, 0, 0], "direction": [0, 1, 0],
         "amplitude": [0.04], "frequency": [5]},
        {"type": "weld", "point": [0, 0, 0], "direction": [0, 0, 1], "twist": 1.2},
        {"type": "weld", "point": [0, 0, 0], "direction": [0, 1, 0], "twist": 0.4,
         "enabled": False},
    ],
}
SCALE_STEP = 0.05 * 2.5  # position jitter bound, x strength x diagonal
MAX_TURN = math.radians(15.0)


@pytest.fixture(scope="module")
def all_tools() -> Session:
    return loads_session(json.dumps(ALL_TOOLS))


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _cli(argv: list[str]) -> int:
    return vary_cmd.main(argv)


# ---------------------------------------------------------------------------------------------
# the pure function


def test_same_seed_gives_equal_variants_and_different_seeds_differ(all_tools: Session) -> None:
    a = make_variations(all_tools, 4, seed=11, strength=0.7)
    b = make_variations(all_tools, 4, seed=11, strength=0.7)
    c = make_variations(all_tools, 4, seed=12, strength=0.7)
    assert [dumps_session(v) for v in a] == [dumps_session(v) for v in b]
    assert all(dumps_session(x) != dumps_session(y) for x, y in zip(a, c, strict=True))
    assert len({dumps_session(v) for v in a}) == 4  # the variants differ from each other
    # variant i does not depend on how many are asked for
    assert dumps_session(make_variations(all_tools, 2, seed=11, strength=0.7)[1]) == \
        dumps_session(a[1])


def test_variants_replay_and_keep_the_history(all_tools: Session) -> None:
    for path in sorted(SESSIONS.glob("*.marble.json")) + [None]:
        session = all_tools if path is None else load_session(path)
        for variant in make_variations(session, 2, seed=5, strength=1.0):
            again = loads_session(dumps_session(variant))
            assert again == variant
            assert len(again.steps) == len(session.steps) + 1
            assert again.steps[-1].label == APPENDED_LABEL
            assert [s.type for s in again.steps[:-1]] == [s.type for s in session.steps]
            assert [s.enabled for s in again.steps[:-1]] == [s.enabled for s in session.steps]
            assert again.metadata["variation_seed"] == "5"
            mesh = Scene.from_session(again, max_edge=0.2).evaluate()
            assert len(mesh.points) and np.all(np.isfinite(mesh.points))


def test_only_the_last_tool_steps_change(all_tools: Session) -> None:
    variant = make_variations(all_tools, 1, seed=3, strength=1.0, append_tool=False, last=2)[0]
    assert len(variant.steps) == len(all_tools.steps)
    enabled_tools = [i for i, s in enumerate(all_tools.steps)
                     if s.enabled and s.type != "object"]
    changed = [i for i, (a, b) in enumerate(zip(all_tools.steps, variant.steps, strict=True))
               if a != b]
    assert changed == enabled_tools[-2:]


def _params(step: object) -> dict:
    return step.model_dump(by_alias=True, exclude_none=True)  # type: ignore[attr-defined]


def _angle(a: object, b: object) -> float:
    u, v = np.asarray(a, float), np.asarray(b, float)
    c = u @ v / (np.linalg.norm(u) * np.linalg.norm(v))
    return math.acos(min(1.0, max(-1.0, c)))


def _check_ranges(original: Session, variant: Session, strength: float, diag: float,
                  center: np.ndarray) -> None:
    tol = 1e-5
    factor_amount = math.exp(0.3 * 2.5 * strength) * (1 + tol)
    factor_length = math.exp(0.2 * 2.5 * strength) * (1 + tol)
    for before, after in zip(original.steps, variant.steps, strict=False):
        p, q = _params(before), _params(after)
        assert p.keys() == q.keys()
        if "lambda" in q:
            if q.get("decay", "exponential") == "exponential":
                assert 0 < q["lambda"] < 1
            else:
                assert q["lambda"] > 0
        for key in ("spacing",):
            if key in q:
                assert q[key] > 0
                assert 1 / factor_length <= q[key] / p[key] <= factor_length
        if "radius" in q:
            assert q["radius"] > 0 if before.type == "sphere" else q["radius"] >= 0
            assert 1 / factor_length <= q["radius"] / p["radius"] <= factor_length
        for key in ("alpha", "twist"):
            if key in q:
                assert np.sign(q[key]) == np.sign(p[key])
                assert 1 / factor_amount <= q[key] / p[key] <= factor_amount
        for a, b in zip(p.get("amplitude", []), q.get("amplitude", []), strict=True):
            assert np.sign(a) == np.sign(b) and 1 / factor_amount <= b / a <= factor_amount
        for key in ("point", "center"):
            if key in q:
                assert np.all(np.abs(np.subtract(q[key], p[key]))
                              <= SCALE_STEP * strength * diag + tol)
        if "direction" in q:
            assert np.linalg.norm(q["direction"]) == pytest.approx(1.0, abs=1e-5)
            assert _angle(p["direction"], q["direction"]) <= MAX_TURN * strength + 1e-5
        for key in ("spine", "axis"):
            if key in q:  # turned with the direction: the angle between them is kept
                assert _angle(q[key], q["direction"]) == pytest.approx(
                    _angle(p[key], p["direction"]), abs=1e-4)
    extra = _params(variant.steps[-1])
    assert variant.steps[-1].label == APPENDED_LABEL
    assert np.all(np.abs(np.subtract(extra["point"], center)) <= 0.25 * diag + 1e-5)
    if "lambda" in extra:
        assert 0 < extra["lambda"] < 1


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32), strength=st.floats(1e-4, 1.0))
def test_perturbed_values_stay_in_their_valid_ranges(
    all_tools: Session, seed: int, strength: float
) -> None:
    center, diag = scene_extent(all_tools)
    for variant in make_variations(all_tools, 2, seed, strength, last=100):
        _check_ranges(all_tools, variant, strength, diag, center)


def test_tiny_strength_gives_variants_close_to_the_input() -> None:
    session = load_session(ROSE)
    _, diag = scene_extent(session)
    base = Scene.from_session(session, max_edge=0.15).evaluate().points
    for variant in make_variations(session, 3, seed=9, strength=1e-6):
        for before, after in zip(session.steps, variant.steps, strict=False):
            p, q = _params(before), _params(after)
            for key, value in p.items():
                if isinstance(value, float):
                    assert q[key] == pytest.approx(value, rel=1e-5, abs=1e-6)
                elif isinstance(value, list) and value and isinstance(value[0], float):
                    np.testing.assert_allclose(q[key], value, rtol=1e-5, atol=1e-6)
        points = Scene.from_session(variant, max_edge=0.15).evaluate().points
        assert np.abs(points - base).max() < 1e-4 * diag


def test_bad_arguments_are_refused(all_tools: Session) -> None:
    for kwargs in ({"n": -1}, {"seed": -3}, {"strength": 0.0}, {"strength": 1.5},
                   {"strength": math.nan}):
        args = {"n": 2, "seed": 0, "strength": 0.5, **kwargs}
        with pytest.raises(ValueError):
            make_variations(all_tools, args["n"], args["seed"], args["strength"])
    assert make_variations(all_tools, 0, 0, 0.5) == []


# ---------------------------------------------------------------------------------------------
# the command


def test_vary_is_byte_identical_for_the_same_seed(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    assert _cli([str(ROSE), "-n", "5", "--seed", "4", "-o", str(a), *THUMB]) == 0
    assert capsys.readouterr().err == ""  # not a terminal: no progress bar
    assert _cli([str(ROSE), "-n", "5", "--seed", "4", "-o", str(b), *THUMB]) == 0
    assert _cli([str(ROSE), "-n", "5", "--seed", "5", "-o", str(c), *THUMB]) == 0
    names = variant_names(ROSE, 5)
    assert names[0] == "fig8-rose-var01.marble.json" and names[-1] == "fig8-rose-var05.marble.json"
    files_a, files_b, files_c = _files(a), _files(b), _files(c)
    assert sorted(files_a) == sorted([*names, CONTACT_SHEET])
    assert files_a == files_b
    assert all(files_a[n] != files_c[n] for n in names)
    for name in names:
        assert not re.search(rb"\d{4}-\d\d-\d\dT\d\d:", files_a[name])  # no timestamps
        variant = load_session(a / name)
        assert np.all(np.isfinite(Scene.from_session(variant, max_edge=0.2).evaluate().points))
    with Image.open(a / CONTACT_SHEET) as sheet:
        cols, rows, size = sheet_layout(5, (64, 48))
        assert (cols, rows) == (3, 2)
        assert sheet.size == size == (3 * 64, 2 * (48 + LABEL_HEIGHT))
        pixels = np.asarray(sheet.convert("RGB"))
    first = pixels[:48, :64].astype(float)
    empty = pixels[48 + LABEL_HEIGHT:, 2 * 64:].astype(float)  # the 6th cell has no variant
    assert first.std() > 5 and empty.std() == 0


def test_sheet_layout() -> None:
    assert sheet_layout(1, (10, 10))[:2] == (1, 1)
    assert sheet_layout(4, (10, 10))[:2] == (2, 2)
    assert sheet_layout(7, (10, 10))[:2] == (3, 3)
    assert sheet_layout(10, (10, 10))[:2] == (4, 3)
    assert variant_names(Path("x/rose.json"), 120)[0] == "rose-var001.marble.json"


def test_relative_mesh_paths_still_resolve(tmp_path: Path) -> None:
    src = tmp_path / "src"
    (src / "meshes").mkdir(parents=True)
    (src / "meshes" / "tet.obj").write_text(
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    doc = {"format": "marble-session", "version": 1, "steps": [
        {"type": "object", "shape": {"kind": "mesh", "path": "meshes/tet.obj"}},
        {"type": "weld", "point": [0, 0, 0], "direction": [0, 0, 1], "twist": 0.5}]}
    session = src / "tet.marble.json"
    session.write_text(json.dumps(doc))
    out = tmp_path / "out"
    assert _cli([str(session), "-n", "2", "-o", str(out), *THUMB]) == 0
    # The variant points back at the source's mesh, out of its own folder: loading it again
    # needs the flag, as for any such session.
    with pytest.raises(SessionError, match="leaves the session's folder"):
        load_session(out / "tet-var01.marble.json")
    variant = load_session(out / "tet-var01.marble.json", allow_outside=True)
    assert variant.steps[0].shape.path == "../src/meshes/tet.obj"
    assert len(Scene.from_session(variant).objects[0].rest_vertices) == 4


@pytest.mark.parametrize(
    "extra",
    [["-n", "0"], ["-n", "x"], ["-n", "2", "--strength", "0"], ["-n", "2", "--strength", "1.5"],
     ["-n", "2", "--strength", "nan"], ["-n", "2", "--seed", "-1"], ["-n", "2", "--last", "-1"],
     ["-n", "2", "--thumb-size", "8x8"], ["-n", "2", "--max-edge", "1e-5"], []],
)
def test_bad_options_exit_2(tmp_path: Path, extra: list[str],
                            capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert _cli([str(ROSE), "-o", str(out), "--backend", "numpy", *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("marble: ") and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


def test_bad_inputs_and_outputs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _cli([str(tmp_path / "missing.marble.json"), "-n", "2", "-o", str(tmp_path / "o")]) \
        == 2
    bad = tmp_path / "bad.marble.json"
    bad.write_text('{"format": "marble-session", "version": 1, "steps": [{"type": "line"}]}')
    assert _cli([str(bad), "-n", "2", "-o", str(tmp_path / "o")]) == 2
    assert "steps[0]" in capsys.readouterr().err
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert _cli([str(ROSE), "-n", "2", "-o", str(afile), *THUMB]) == 2
    assert _cli([str(ROSE), "-n", "2", "-o", str(tmp_path / "no" / "such"), *THUMB]) == 1
    assert not (tmp_path / "o").exists()


def test_cli_wiring(tmp_path: Path) -> None:
    from app import cli

    assert "vary" in cli.COMMANDS
    assert cli.main(["vary", str(ROSE), "-n", "0", "-o", str(tmp_path / "o")]) == 2
