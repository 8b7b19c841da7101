"""Logic without Qt or a window: gesture mapping, document and undo, engine, worker revisions."""


from __future__ import annotations

import contextlib
import math

import numpy as np
import pytest
from testhelpers import small_session

from app.gui.document import Document, append_step, move_step, remove_step, set_enabled
from app.gui.engine import FastNormals, SceneEngine
from app.gui.gestures import (
    CENTRE_CLEARANCE,
    DEFAULTS,
    REFERENCE_RADIUS,
    TOOLS,
    build_step,
    gizmos_of,
    hover_radius,
    surface_clearance,
)
from marble_core.evaluate import NumpyBackend
from marble_core.meshutil import vertex_normals
from marble_core.session import (
    CombStep,
    LineStep,
    ObjectStep,
    ShellStep,
    SphereStep,
    VortexStep,
    WaveStep,
    WeldStep,
)

P = (0.1, 0.2, 0.9)
D = (0.3, 0.4, 0.0)  # length 0.5, in the view plane
V = (0.0, 0.0, -1.0)


@pytest.mark.parametrize(
    ("kind", "cls"),
    [("sphere", SphereStep), ("line", LineStep), ("comb", CombStep), ("shell", ShellStep),
     ("vortex", VortexStep), ("wave", WaveStep), ("weld", WeldStep), ("object", ObjectStep)],
)
def test_every_tool_maps_a_drag_to_its_step(kind, cls):
    step = build_step(kind, P, D, V, scene_radius=1.0)
    assert type(step) is cls
    if kind == "sphere":
        assert step.center == P and step.radius == pytest.approx(0.5)
    elif kind in ("line", "comb"):
        assert step.point == P
        assert np.allclose(step.direction, (0.6, 0.8, 0.0))
        assert step.alpha == pytest.approx(0.5)
        if kind == "comb":
            assert step.layout == "rake"
            spine = np.asarray(step.spine)
            assert abs(spine @ (0.6, 0.8, 0)) < 1e-6 and abs(spine @ V) < 1e-6
    elif kind in ("shell", "vortex"):
        assert np.allclose(step.direction, V) and step.radius == pytest.approx(0.5)
        # spherical (the default): the centre one radius behind the picked point
        assert np.allclose(step.point, np.asarray(P) + 0.5 * np.asarray(V) / np.linalg.norm(V))
    elif kind == "wave":
        # pushes along the drag (in the view plane) with the pattern across it on screen
        assert np.allclose(step.direction, (0.6, 0.8, 0.0))
        axis = np.asarray(step.axis)
        assert abs(axis @ (0.6, 0.8, 0)) < 1e-6 and abs(axis @ V) < 1e-6
        assert step.amplitude == [pytest.approx(0.125)] * 2
    elif kind == "weld":
        assert np.allclose(step.direction, (0.6, 0.8, 0.0))
        assert step.twist == pytest.approx(math.pi * 0.5, rel=1e-5)
    elif kind == "object":
        assert step.shape.kind == "sphere" and step.shape.radius == pytest.approx(0.5)
    assert gizmos_of(step, 1.0), "every step has a gizmo"


SCALED_CASES = [(kind, decay, scale) for scale in (50.0, 0.25)
                for kind in ("line", "comb", "shell", "vortex", "wave", "weld")
                for decay in (("exponential", "hyperbolic") if kind in ("line", "comb", "shell")
                              else ("exponential",))]


@pytest.mark.parametrize("kind, decay, scale", SCALED_CASES)
def test_a_drag_on_a_scaled_model_makes_the_scaled_tool(kind, decay, scale):
    """The same drag on the model scaled by ``s`` (an imported mesh in other units) deforms the
    scaled points as the unscaled tool deforms the points, scaled: f_s(s x) = s f(x)."""
    settings = {k: dict(v) for k, v in DEFAULTS.items()}
    settings[kind]["decay"] = decay
    if decay == "hyperbolic":
        settings[kind]["lambda"] = 0.3
    radius = 1.3
    x = np.random.default_rng(7).uniform(-1.2, 1.2, (400, 3))
    base = build_step(kind, P, D, V, scene_radius=radius, settings=settings).tool()
    scaled = build_step(kind, np.multiply(P, scale), np.multiply(D, scale), V,
                        scene_radius=radius * scale, settings=settings).tool()
    expected = scale * base.forward(x)
    got = scaled.forward(scale * x)
    # Saved values keep 6 significant digits.
    assert np.abs(got - expected).max() <= 1e-4 * scale * np.abs(expected).max()
    assert hover_radius(kind, settings, radius * scale) == pytest.approx(
        scale * hover_radius(kind, settings, radius), rel=1e-5)


def _slab_distance(q: np.ndarray, thickness: float) -> np.ndarray:
    """Exact distance to the planes z = 0 and z = -thickness (a thin part, seen from +z)."""
    return np.minimum(np.abs(q[:, 2]), np.abs(q[:, 2] + thickness))


@pytest.mark.parametrize("kind", ["vortex", "shell"])
@pytest.mark.parametrize("thickness", [0.12, 0.3, 0.4, 0.8])
def test_a_spherical_swirl_is_not_centred_next_to_a_thin_part_s_far_side(kind, thickness):
    """Pressed on a slab from above with a drag of 0.3: the centre stays on the view ray
    through the press, one radius behind it where that is clear of the surface, else at the
    clearest depth (against the exact distance, sampled finely)."""
    press, view = np.array([0.2, -0.1, 0.0]), np.array([0.0, 0.0, -1.0])
    drag = np.array([0.3, 0.0, 0.0])
    # The app's clearance: the nearest vertex of a fine grid on both faces of the slab.
    g = np.linspace(-2, 2, 161)
    xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    pts = np.concatenate([np.c_[xy, np.zeros(len(xy))], np.c_[xy, np.full(len(xy), -thickness)]])
    tri = np.arange(len(pts) - len(pts) % 3).reshape(-1, 3)  # faces only say which are used
    step = build_step(kind, press, drag, view, clearance=surface_clearance(pts, tri))
    centre = np.asarray(step.point)
    r = step.radius
    assert np.allclose(centre[:2], press[:2], atol=1e-6), "the centre is where the user pressed"
    depth = press[2] - centre[2]
    assert 0.25 * r - 1e-6 <= depth <= 2 * r + 1e-6
    old = _slab_distance((press + r * view)[None], thickness)[0]
    got = _slab_distance(centre[None], thickness)[0]
    if old >= CENTRE_CLEARANCE * r:
        assert depth == pytest.approx(r, abs=1e-6), "one radius behind when that is clear"
    else:
        ts = np.linspace(0.25, 2.0, 2001) * r
        best = _slab_distance(press[None] + ts[:, None] * view, thickness).max()
        assert got >= 0.9 * best and got > old


def test_defaults_are_those_of_a_scene_of_the_reference_radius():
    for kind in ("line", "comb", "shell", "vortex", "wave"):
        step = build_step(kind, P, D, V, scene_radius=REFERENCE_RADIUS)
        for key, value in DEFAULTS[kind].items():
            name = {"lambda": "lam"}.get(key, key)
            got = getattr(step, name)
            assert (got == [value] * len(got)) if isinstance(got, list) else got == value, key


def test_defaults_feed_the_step_and_tiny_drags_make_nothing():
    settings = {**DEFAULTS, "vortex": {"shape": "cylindrical", "alpha": 2.0, "lambda": 0.4},
                "wave": {"pattern": "rings", "frequency": 9.0, "phase": 0.0}}
    vortex = build_step("vortex", P, D, V, settings=settings)
    assert vortex.shape == "cylindrical" and vortex.alpha == 2.0 and vortex.lam == 0.4
    assert vortex.point == P  # the axis runs through the picked point
    wave = build_step("wave", P, D, V, settings=settings)
    assert wave.pattern == "rings" and wave.frequency == [9.0]
    assert build_step("line", P, (0, 0, 0), V) is None
    assert {t.kind for t in TOOLS} >= {"sphere", "line", "comb", "shell", "vortex", "wave",
                                       "weld", "object", "navigate"}
    assert len({t.key for t in TOOLS}) == len(TOOLS), "one distinct key per tool"


def test_document_edits_dirty_flag_and_listeners():
    doc = Document(small_session())
    seen = []
    unsubscribe = doc.subscribe(lambda d, reason: seen.append((reason, d.revision)))
    assert not doc.dirty
    line = build_step("line", P, D, V)
    edited = append_step(doc.session, line)
    doc.set_session(edited)
    assert doc.dirty and seen == [("session", 1)]
    doc.set_session(set_enabled(doc.session, 1, False))
    assert doc.session.steps[1].enabled is False
    moved = move_step(doc.session, 1, 0)
    assert moved.steps[0].type == "line" and moved.steps[1].type == "object"
    assert len(remove_step(moved, 0).steps) == 1
    doc.set_session(small_session())
    assert not doc.dirty, "back to the saved content is clean"
    unsubscribe()
    doc.set_session(edited)
    assert len(seen) == 3


def test_engine_previews_only_the_dragged_step_and_keeps_remeshed_rest():
    session = small_session()
    session = append_step(session, build_step("line", (0, 0, 1), (0.4, 0, 0), V))
    engine = SceneEngine()
    assert engine.set_session(session)
    committed = engine.points.copy()
    vortex = build_step("vortex", (0, 0, 1), (0.5, 0, 0), V)
    preview = engine.preview_tool(vortex.tool())
    assert engine.stats.tools_evaluated == 1, "only the dragged step is evaluated"
    assert not np.allclose(preview, committed)
    assert np.array_equal(engine.preview_tool(None), committed)
    # a (fake) remeshed rest mesh: the same sphere, refined by one midpoint per face
    rest, faces = engine.rest, engine.faces
    mid = rest[faces].mean(axis=1)
    mid /= np.linalg.norm(mid, axis=1, keepdims=True)
    n = len(rest)
    new_rest = np.vstack([rest, mid])
    c = np.arange(n, n + len(faces))
    new_faces = np.vstack([np.c_[faces[:, 0], faces[:, 1], c], np.c_[faces[:, 1], faces[:, 2], c],
                           np.c_[faces[:, 2], faces[:, 0], c]])
    assert engine.apply_remesh(new_rest, new_faces, np.zeros(len(new_rest), np.int32),
                               key=engine.remesh_input()["key"])
    assert engine.n_vertices == len(new_rest) and engine.remeshed
    # editing a tool keeps the remeshed rest; the drag deforms the remeshed points
    weld = build_step("weld", (0, 0, 0), (0, 0.5, 0), V)
    assert not engine.set_session(append_step(session, weld)), "tool edits keep the rest mesh"
    assert engine.n_vertices == len(new_rest)
    moved = engine.preview_tool(vortex.tool())
    assert moved.shape == new_rest.shape
    assert engine.apply_remesh(new_rest, new_faces, np.zeros(len(new_rest), np.int32),
                               key=("stale",)) is False


def test_engine_timeline_hides_later_objects_and_grows_steps():
    session = append_step(small_session(), build_step("sphere", (1.5, 0, 0), (0.4, 0, 0), V))
    session = append_step(session, build_step("weld", (0, 0, 0), (0, 1, 0), V))
    engine = SceneEngine()
    engine.set_session(session)
    full = engine.points.copy()
    points, mask = engine.view_upto(1)
    assert mask is not None and 0 < mask.sum() < len(mask)
    first = engine.owner == 0
    assert np.allclose(points[first], engine.rest[first]), "after step 1 nothing is deformed"
    half, _ = engine.view_upto(3, grow=0.5)
    assert not np.allclose(half, full) and not np.allclose(half, points)
    again, mask = engine.view_upto(None)
    assert mask is None and np.array_equal(again, full)


def test_fast_normals_match_the_reference():
    engine = SceneEngine()
    engine.set_session(small_session(0.1))
    operator = FastNormals(engine.faces, engine.n_vertices)
    normals = operator(engine.points)
    assert np.allclose(normals, vertex_normals(engine.points, engine.faces), atol=1e-5)
    # The undo cache keeps one operator a revision: int32 gathers and the incidence matrix
    # only (three gathers, a CSC entry of 4 + 4 bytes per corner and a column start per
    # face), no int64 copies.
    faces = len(engine.faces)
    assert operator.nbytes <= 3 * 4 * faces + 3 * 8 * faces + 4 * (faces + 1)
    # The normals of the CSR matrix built from (vertex, face) pairs, sums in the same order.
    import scipy.sparse as sp

    f = engine.faces
    pairs = sp.csr_matrix((np.ones(f.size, np.float32), (f.ravel(), np.repeat(
        np.arange(len(f)), 3))), shape=(engine.n_vertices, len(f)))
    fn = operator.face_normals(engine.points)
    np.testing.assert_array_equal(np.asarray(operator._matrix @ fn), np.asarray(pairs @ fn))


def test_pattern_edit_recolours_without_retessellating():
    """A colour/pattern edit keeps the (possibly remeshed) rest mesh and only re-colours it."""
    import json

    import numpy as np

    from app.gui.engine import SceneEngine
    from marble_core.session import loads_session

    doc = {"format": "marble-session", "version": 1, "remesh": {"max_edge": 0.2}, "steps": [
        {"type": "object", "color": "#ff0000",
         "shape": {"kind": "sphere", "center": [0, 0, 0], "radius": 1.0}},
        {"type": "weld", "point": [0, 0, 0], "direction": [0, 0, 1], "twist": 1.0}]}
    engine = SceneEngine()
    engine.set_session(loads_session(json.dumps(doc)))
    faces, points = engine.faces, engine.points.copy()
    doc["steps"][0]["pattern"] = {"kind": "stripes", "axis": [0, 0, 1], "period": 0.5,
                                  "colors": ["#00ff00", "#0000ff"]}
    assert engine.set_session(loads_session(json.dumps(doc))) is True  # the view must redraw
    assert engine.faces is faces  # same connectivity object: nothing re-tessellated
    np.testing.assert_array_equal(engine.points, points)
    stripes = np.floor(engine.rest[:, 2] / 0.5) % 2
    expected = np.where(stripes[:, None] == 0, [0, 255, 0], [0, 0, 255])
    np.testing.assert_array_equal(engine.colors, expected)


def _remesh_engine(engine):
    """Run the background remesh job synchronously and apply it, as the window does."""
    from app.gui.remesh_state import remesh_job

    snap = engine.remesh_input()
    if not snap["objects"]:
        return None
    res = remesh_job(snap)(lambda f, m: None, lambda: False)
    assert engine.apply_remesh(res.rest, res.faces, res.owner, snap["key"],
                               snap["remeshed_for"])
    return snap["objects"]


def _two_object_session():
    from marble_core.session import SphereShape

    session = append_step(small_session(0.25), build_step("line", (0, 0, 1), (0.6, 0, 0), V))
    second = ObjectStep(shape=SphereShape(center=(2.5, 0, 0), radius=0.6), color="#3060c0")
    return append_step(append_step(session, second),
                       build_step("vortex", (2.5, 0, 0.6), (0.4, 0, 0), V))


def test_engine_remeshes_only_objects_whose_history_changed():
    from marble_core.scene import Scene

    session = _two_object_session()
    engine = SceneEngine()
    engine.set_session(session)
    assert engine.needs_remesh() == [0, 1]
    assert _remesh_engine(engine) == [0, 1] and engine.needs_remesh() == []
    # The line (step 1) comes before the second object: editing it leaves object 1 alone.
    line = session.steps[1].model_copy(update={"alpha": 0.5})
    edited = session.model_copy(update={"steps": [*session.steps[:1], line, *session.steps[2:]]})
    before = engine.rest[engine.owner == 1].copy()
    engine.set_session(edited)
    assert engine.needs_remesh() == [0]
    assert _remesh_engine(engine) == [0]
    np.testing.assert_array_equal(engine.rest[engine.owner == 1], before)
    # The app shows what render and export produce: f of its rest mesh, as Scene computes it.
    scene = Scene.from_session(edited)
    births = np.array([o.birth for o in scene.objects])
    ref = NumpyBackend().deform(scene.tools, engine.rest, births[engine.owner])
    np.testing.assert_allclose(engine.points, ref, atol=1e-9)


def test_adding_a_primitive_keeps_the_other_objects_remeshes():
    from marble_core.session import BoxShape

    session = _two_object_session()
    engine = SceneEngine()
    engine.set_session(session)
    _remesh_engine(engine)
    fine = [engine.rest[engine.owner == k].copy() for k in (0, 1)]
    box = ObjectStep(shape=BoxShape(center=(0, 3, 0), size=(0.5, 0.5, 0.5)))
    assert engine.set_session(append_step(session, box))
    for k in (0, 1):
        np.testing.assert_array_equal(engine.rest[engine.owner == k], fine[k])
    assert engine.needs_remesh() == [2]  # the new box only


@contextlib.contextmanager
def _counting_evaluations():
    """A list that gets an entry per evaluation (``set_tools``) of the numpy evaluators made
    inside the block."""
    calls: list[int] = []
    real = NumpyBackend.evaluator

    def counting(self, rest, birth):
        ev = real(self, rest, birth)
        inner = ev.set_tools
        ev.set_tools = lambda *a, **k: calls.append(1) or inner(*a, **k)
        return ev

    NumpyBackend.evaluator = counting
    try:
        yield calls
    finally:
        NumpyBackend.evaluator = real


def test_undo_to_a_remeshed_revision_shows_its_remesh_at_once():
    session = _two_object_session()
    engine = SceneEngine()
    engine.set_session(session)
    _remesh_engine(engine)
    first = (engine.rest.copy(), engine.faces.copy())
    weld = build_step("weld", (0, 0, 0), (0, 0.7, 0), V)
    engine.set_session(append_step(session, weld))
    assert engine.needs_remesh() == [0, 1]
    _remesh_engine(engine)
    assert len(engine.rest) != len(first[0])
    # Undo: the cached remesh, no job, and (its points kept) no evaluation either.
    with _counting_evaluations() as calls:
        assert engine.set_session(session)
        assert calls == []
        first_points = engine.points.copy()
        assert engine.set_session(append_step(session, weld))  # redo: the same
        assert calls == []
    assert engine.set_session(session)
    assert engine.needs_remesh() == []
    np.testing.assert_array_equal(engine.rest, first[0])
    np.testing.assert_array_equal(engine.faces, first[1])
    # Kept at half the size (int32 faces), shown as the engine's int64 again.
    assert engine.faces.dtype == np.int64
    assert {item[1].dtype for item in engine.cache._items.values()} == {np.dtype(np.int32)}
    # The kept points are what the scene's f makes of the rest points (float64 reference).
    from marble_core.scene import Scene

    scene = Scene.from_session(session)
    births = np.array([o.birth for o in scene.objects])
    ref = NumpyBackend().deform(scene.tools, engine.rest, births[engine.owner])
    np.testing.assert_allclose(first_points, ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(engine.points, ref, rtol=0, atol=1e-9)


def test_mesh_cache_is_bounded_and_least_recently_used_out():
    from app.gui.engine import MeshCache

    cache = MeshCache(max_bytes=3 * (100 * 24 + 50 * 24))
    entry = (np.zeros((100, 3)), np.zeros((50, 3), np.int64))
    for k in range(3):
        cache.put(k, *entry)
    assert cache.get(0) is not None  # 0 is now the most recently used
    cache.put(3, *entry)
    assert 1 not in cache and 0 in cache and 2 in cache and 3 in cache
    assert cache.bytes <= cache.max_bytes


def test_a_preview_remesh_landing_after_the_commit_is_used_for_it():
    from app.gui.remesh_state import remesh_job

    session = _two_object_session()
    engine = SceneEngine()
    engine.set_session(session)
    _remesh_engine(engine)
    step = build_step("weld", (0, 0, 0.5), (0, 0.6, 0), V)
    snap = engine.remesh_input(preview=step)  # the drag paused here
    assert snap["objects"] == [0, 1]
    res = remesh_job(snap)(lambda f, m: None, lambda: False)
    engine.set_session(append_step(session, step))  # released before the job finished
    assert engine.needs_remesh() == [0, 1]
    engine.cache_remesh(res.rest, res.faces, res.owner, snap["remeshed_for"])
    assert engine.use_cached_remeshes() and engine.needs_remesh() == []
    assert len(engine.rest) == len(res.rest)
    # What it shows is f of that rest mesh under the committed history.
    ref = NumpyBackend().deform([t for t, on in zip(engine.tools, engine.enabled, strict=True)
                                 if on], engine.rest, engine.birth)
    np.testing.assert_allclose(engine.points, ref, atol=1e-9)


def test_the_first_object_fixes_the_resolution_adding_more_keeps_it():
    from app.gui.document import with_resolution
    from marble_core.scene import Scene
    from marble_core.session import Session

    empty = Session.new()
    assert with_resolution(empty) is empty  # nothing to resolve yet
    first = with_resolution(append_step(empty, build_step("sphere", (0, 0, 0), (0.5, 0, 0), V)))
    auto = Scene.from_session(append_step(empty, first.steps[0]))
    assert first.remesh.max_edge == pytest.approx(auto.max_edge)
    # A second, bigger drop would move an unpinned resolution; the pinned one stays.
    big = build_step("sphere", (3, 0, 0), (2.0, 0, 0), V)
    both = with_resolution(append_step(first, big))
    assert both.remesh.max_edge == first.remesh.max_edge
    assert Scene.from_session(append_step(empty, first.steps[0]).with_steps(
        [first.steps[0], big])).max_edge > 1.5 * first.remesh.max_edge
    explicit = small_session(0.3)
    assert with_resolution(explicit) is explicit


def test_undo_across_an_added_object_shows_the_kept_view_without_evaluating():
    from marble_core.scene import Scene
    from marble_core.session import BoxShape

    session = _two_object_session()
    engine = SceneEngine()
    engine.set_session(session)
    _remesh_engine(engine)
    shown = engine.points.copy()
    box = ObjectStep(shape=BoxShape(center=(0, 3, 0), size=(0.5, 0.5, 0.5)))
    engine.set_session(append_step(session, box))
    _remesh_engine(engine)
    with _counting_evaluations() as calls:
        assert engine.set_session(session)  # undo the box: the view kept before it
        assert calls == [] and engine.needs_remesh() == []
    np.testing.assert_array_equal(engine.points, shown)
    scene = Scene.from_session(session)
    births = np.array([o.birth for o in scene.objects])
    ref = NumpyBackend().deform(scene.tools, engine.rest, births[engine.owner])
    np.testing.assert_allclose(engine.points, ref, rtol=0, atol=1e-9)
    # A drag after it evaluates from the restored rest points (the evaluator is rebuilt).
    line = build_step("line", (0, 0, 1), (0.3, 0, 0), V)
    moved = engine.preview_tool(line.tool())
    ref2 = NumpyBackend().deform([*scene.tools, line.tool()], engine.rest,
                                 births[engine.owner])
    np.testing.assert_allclose(moved, ref2, rtol=0, atol=1e-9)


def test_a_kept_view_restored_before_assembly_is_what_the_assembly_shows(monkeypatch):
    """Undo and redo across an added object restore the kept view without assembling the
    objects' meshes, and leave the engine as the assembly path does: with every object
    showing its remesh, and with one object's cached remesh swapped in."""
    import app.gui.engine as eng
    from marble_core.session import BoxShape

    base = _two_object_session()
    box = ObjectStep(shape=BoxShape(center=(0, 3, 0), size=(0.5, 0.5, 0.5)))
    weld = build_step("weld", (0, 0, 0), (0, 0.7, 0), V)
    with_box = append_step(base, box)
    with_weld = append_step(base, weld)
    # Shown in turn; None: remesh after showing it. Back to the box from the weld, objects 0
    # and 1 show their remeshes for the weld: their remeshes without it are swapped in.
    script = [(base, True), (with_box, True), (base, False), (with_box, False),
              (base, False), (with_weld, True), (with_box, False), (with_weld, False),
              (base, False)]
    fields = ("rest", "faces", "owner", "colors", "face_owner", "points", "normals", "birth")

    def run(first: bool) -> tuple[list[tuple[object, ...]], int]:
        monkeypatch.setattr(eng, "KEPT_VIEW_FIRST", first)
        assembled = []
        real = SceneEngine._assemble
        monkeypatch.setattr(SceneEngine, "_assemble",
                            lambda self, parts: assembled.append(1) or real(self, parts))
        engine = SceneEngine()
        states = []
        for session, remesh in script:
            changed = engine.set_session(session)
            if remesh:
                _remesh_engine(engine)
            states.append((changed, [getattr(engine, k).copy() for k in fields],
                           engine.needs_remesh(), engine.remeshed, list(engine._remeshed_for),
                           engine._rest_volume, engine.closed_faces.copy()))
        return states, len(assembled)

    fast, fast_assembled = run(True)
    slow, slow_assembled = run(False)
    for a, b in zip(fast, slow, strict=True):
        assert a[0] == b[0] and a[2:6] == b[2:6]
        for x, y in zip([*a[1], a[6]], [*b[1], b[6]], strict=True):
            np.testing.assert_array_equal(x, y)
    # The undo and redo steps across the box (five of the script's) assemble nothing.
    assert slow_assembled - fast_assembled >= 5
    assert all(s[2] == [] for s in fast)  # every state shown remeshed


def test_a_remesh_job_deforms_its_new_points_with_the_backend_it_is_given():
    """The window gives its remesh jobs the worker's backend (OpenCL where the window deforms
    on OpenCL): every new point goes through it, and the result is the numpy job's."""
    from app.gui.remesh_state import remesh_job
    from marble_core.evaluate import NumpyBackend

    class Counting(NumpyBackend):
        points = 0

        def deform(self, tools, points, birth=None):
            Counting.points += len(points)
            return super().deform(tools, points, birth)

    engine = SceneEngine()
    engine.set_session(_two_object_session())
    snap = engine.remesh_input()
    counted = remesh_job(snap, Counting())(lambda f, m: None, lambda: False)
    plain = remesh_job(snap)(lambda f, m: None, lambda: False)
    assert Counting.points >= counted.splits > 0
    np.testing.assert_array_equal(counted.rest, plain.rest)
    np.testing.assert_array_equal(counted.faces, plain.faces)
