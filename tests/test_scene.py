"""Scenes: step order, object birth, drops, disabled steps, tessellation defaults."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from marble_core.meshutil import signed_volume
from marble_core.scene import Scene
from marble_core.session import loads_session
from marble_core.tools import SphereInsertion, Weld


def session(steps, **extra):
    doc = {"format": "marble-session", "version": 1, "steps": steps, **extra}
    return loads_session(json.dumps(doc))


SPHERE = {"type": "object", "shape": {"kind": "sphere", "center": [0, 0, 0], "radius": 1.0}}
BOX = {"type": "object", "shape": {"kind": "box", "center": [3, 0, 0], "size": [1, 1, 1]}}
WELD = {"type": "weld", "point": [0.3, 0, 0], "direction": [0, 1, 0], "twist": 1.0}
LINE = {"type": "line", "point": [0, 0, 0], "direction": [1, 0, 0], "alpha": 0.5, "lambda": 0.3}


def test_each_object_is_deformed_only_by_later_steps():
    scene = Scene.from_session(session([SPHERE, WELD, BOX, LINE], remesh={"max_edge": 0.2}))
    assert [o.birth for o in scene.objects] == [0, 1]
    assert [o.step_index for o in scene.objects] == [0, 2]
    mesh = scene.evaluate()
    weld, line = scene.tools
    sphere = mesh.object_id == 0
    box = mesh.object_id == 1
    np.testing.assert_allclose(mesh.points[sphere], line.forward(weld.forward(mesh.rest[sphere])))
    np.testing.assert_allclose(mesh.points[box], line.forward(mesh.rest[box]))
    # Independent check: the weld really moved the sphere, and the box did not see it.
    assert not np.allclose(mesh.points[box], line.forward(weld.forward(mesh.rest[box])))


def test_sphere_step_pushes_earlier_objects_and_creates_a_drop():
    drop = {"type": "sphere", "center": [1.4, 0, 0], "radius": 0.5, "color": "#2f6690"}
    scene = Scene.from_session(session([SPHERE, drop], remesh={"max_edge": 0.1}))
    assert len(scene.objects) == 2 and isinstance(scene.tools[0], SphereInsertion)
    first, second = scene.objects
    assert (first.birth, second.birth) == (0, 1)
    assert second.shape.kind == "sphere" and second.color == "#2f6690"
    mesh = scene.evaluate()
    drop_pts = mesh.points[mesh.object_id == 1]
    # The drop itself is not pushed: it sits exactly on its sphere.
    np.testing.assert_allclose(np.linalg.norm(drop_pts - [1.4, 0, 0], axis=1), 0.5, atol=1e-12)
    # Every vertex of the earlier sphere was pushed out of the drop.
    pushed = mesh.points[mesh.object_id == 0]
    assert np.linalg.norm(pushed - [1.4, 0, 0], axis=1).min() > 0.5
    # The insertion preserves the volume of the earlier object up to discretisation.
    v0 = signed_volume(first.rest_vertices, first.faces)
    v1 = signed_volume(*mesh.object_slice(0))
    assert abs(v1 - v0) / v0 < 0.02


def test_disabled_steps_are_skipped():
    off_weld = {**WELD, "enabled": False}
    off_box = {**BOX, "enabled": False}
    scene = Scene.from_session(session([SPHERE, off_weld, off_box, LINE]))
    assert len(scene.objects) == 1 and len(scene.tools) == 1
    assert scene.tool_steps == [3]
    mesh = scene.evaluate()
    np.testing.assert_allclose(mesh.points, scene.tools[0].forward(mesh.rest))


def test_rest_positions_object_ids_and_colours():
    pattern = {"kind": "stripes", "axis": [1, 0, 0], "period": 0.5,
               "colors": ["#ff0000", "#0000ff"]}
    steps = [{**SPHERE, "pattern": pattern}, WELD, {**BOX, "color": "#00ff00"}]
    mesh = Scene.from_session(session(steps, remesh={"max_edge": 0.2})).evaluate()
    assert mesh.rest.shape == mesh.points.shape
    assert mesh.object_id.dtype == np.int32 and set(np.unique(mesh.object_id)) == {0, 1}
    assert np.all(np.diff(mesh.object_id) >= 0)  # creation order
    stripes = np.floor(mesh.rest[mesh.object_id == 0, 0] / 0.5) % 2
    expected = np.where(stripes[:, None] == 0, [255, 0, 0], [0, 0, 255])
    np.testing.assert_array_equal(mesh.colors[mesh.object_id == 0], expected)
    np.testing.assert_array_equal(mesh.colors[mesh.object_id == 1], [[0, 255, 0]] * int(
        (mesh.object_id == 1).sum()))
    # Faces never join two objects.
    assert np.all(mesh.object_id[mesh.faces] == mesh.face_object_id[:, None])


def test_default_max_edge_is_two_percent_of_the_rest_diagonal():
    scene = Scene.from_session(session([SPHERE, BOX]))
    diag = np.linalg.norm(np.array([3.5, 1, 1]) - np.array([-1, -1, -1]))
    assert scene.max_edge == pytest.approx(0.02 * diag)
    assert scene.min_edge == pytest.approx(scene.max_edge / 4)
    for obj in scene.objects:
        v, f = obj.rest_vertices, obj.faces
        lengths = np.linalg.norm(v[f] - v[np.roll(f, 1, axis=1)], axis=2)
        assert lengths.max() <= scene.max_edge * (1 + 1e-9)


@pytest.mark.parametrize(
    "shape",
    [
        {"kind": "sphere", "center": [0, 0, 0], "radius": 1.0},
        {"kind": "torus", "center": [0, 0, 0], "axis": [1, 1, 0], "major_radius": 1.0,
         "minor_radius": 0.3},
        {"kind": "box", "center": [0, 0, 0], "size": [1, 2, 0.5]},
        {"kind": "cylinder", "center": [0, 0, 0], "axis": [0, 0, 1], "radius": 0.5,
         "height": 2.0},
    ],
)
def test_primitives_are_closed_with_near_exact_volume(shape):
    scene = Scene.from_session(session([{"type": "object", "shape": shape}],
                                       remesh={"max_edge": 0.05}))
    obj = scene.objects[0]
    assert obj.closed
    assert obj.rest_volume == pytest.approx(obj.exact_rest_volume(), rel=5e-3)


def test_mesh_objects_resolve_relative_to_the_session(tmp_path: Path):
    from marble_core.mesh_io import write_mesh
    from marble_core.primitives import icosphere

    v, f = icosphere((0, 0, 0), 1.0, 0.3)
    write_mesh(tmp_path / "ball.obj", v, f)
    doc = {"format": "marble-session", "version": 1,
           "steps": [{"type": "object", "shape": {"kind": "mesh", "path": "ball.obj"}}]}
    path = tmp_path / "s.marble.json"
    path.write_text(json.dumps(doc))
    from marble_core.session import load_session

    scene = Scene.from_session(load_session(path))
    assert scene.objects[0].name == "ball"
    np.testing.assert_allclose(scene.objects[0].rest_vertices, v, atol=1e-6)


def test_upto_shows_the_model_after_a_step():
    s = session([SPHERE, WELD, LINE])
    assert len(Scene.from_session(s, upto=2).tools) == 1
    assert isinstance(Scene.from_session(s, upto=2).tools[0], Weld)


def test_demo_sessions_build_and_evaluate():
    demos = sorted((Path(__file__).parents[1] / "assets" / "sessions").glob("*.marble.json"))
    assert len(demos) >= 8
    from marble_core.session import load_session

    for path in demos:
        mesh = Scene.from_session(load_session(path), max_edge=0.1).evaluate()
        assert len(mesh.faces) > 0 and np.isfinite(mesh.points).all(), path.name
