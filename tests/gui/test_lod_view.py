"""One look still and moving, and the level-of-detail proxy of large meshes while moving.

Images are rendered by the viewport itself (an off-screen plotter on the test's X server) and
compared pixel by pixel.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import pyvista as pv
from guihelpers import Drag

from app.gui.engine import SceneEngine
from app.gui.viewport import MeshView
from marble_core.evaluate import NumpyBackend
from marble_core.session import Remesh, load_session

SESSIONS = Path(__file__).resolve().parents[2] / "assets" / "sessions"
DEMOS = sorted(p.name.split(".")[0] for p in SESSIONS.glob("*.marble.json"))
SIZE = (400, 300)


def _engine(name: str, max_edge: float | None = None) -> tuple[SceneEngine, object]:
    session = load_session(SESSIONS / f"{name}.marble.json")
    if max_edge is not None:
        session = session.model_copy(update={"remesh": Remesh(max_edge=max_edge)})
    engine = SceneEngine(NumpyBackend())
    engine.set_session(session)
    return engine, session


@pytest.fixture
def make_view():
    """``make_view(engine, session)``: a MeshView on an off-screen plotter, closed afterwards."""
    plotters = []

    def make(engine: SceneEngine, session: object) -> MeshView:
        plotter = pv.Plotter(off_screen=True, window_size=list(SIZE))
        plotters.append(plotter)
        view = MeshView(plotter)
        view.set_mesh(engine.points, engine.faces, engine.colors, engine.normals,
                      closed=engine.closed_faces,
                      embedded=engine.cullable_faces())
        view.apply_view(session.view)
        plotter.show(auto_close=False, interactive=False)
        return view

    yield make
    for plotter in plotters:
        plotter.close()


def _image(view: MeshView) -> np.ndarray:
    view.render()
    return np.asarray(view.plotter.screenshot(None, return_img=True), dtype=np.int16)


def _look(view: MeshView) -> tuple:
    ren = view.plotter.renderer
    lights = tuple((light.light_type, tuple(light.position), light.intensity)
                   for light in ren.lights)
    return (tuple(ren.GetBackground()), bool(ren.GetGradientBackground()), lights,
            view.plotter.render_window.GetMultiSamples())


def test_moving_frames_look_as_still_ones(make_view) -> None:
    engine, session = _engine("fig8-rose")
    view = make_view(engine, session)
    still, look = _image(view), _look(view)
    view.set_interactive(True)
    assert not view.lod_shown, "a mesh this size is drawn in full"
    moving = _image(view)
    assert _look(view) == look, "background, lights and multisampling stay"
    view.set_interactive(False)
    # The same pixels, but where a fold of the deformed tessellation shows its back.
    differ = np.abs(moving - still).max(axis=2) > 2
    assert differ.mean() < 5e-4, f"{differ.sum()} pixels differ"
    np.testing.assert_array_equal(_image(view), still)


def _remeshed(name: str) -> tuple[SceneEngine, object]:
    from app.gui.remesh_state import remesh_job

    engine, session = _engine(name)
    snap = engine.remesh_input()
    res = remesh_job(snap)(lambda f, m: None, lambda: False)
    assert engine.apply_remesh(res.rest, res.faces, res.owner, snap["key"],
                               snap["remeshed_for"])
    return engine, session


#: The demos that remesh in a few seconds.
QUICK = ["fig2-drops", "fig3-lines", "fig8-rose", "fig9-comb-wave"]


@pytest.mark.parametrize("name", QUICK)
def test_skipping_faces_turned_away_changes_no_pixel_of_a_remeshed_demo(make_view,
                                                                        name: str) -> None:
    engine, session = _remeshed(name)
    assert engine.cullable_faces().all(), "closed primitives, remeshed: embedded"
    view = make_view(engine, session)
    culled = _image(view)
    assert view.actor.GetProperty().GetBackfaceCulling()
    view.may_cull = lambda: False  # type: ignore[method-assign]
    full = _image(view)
    assert not view.actor.GetProperty().GetBackfaceCulling()
    # At most a few silhouette pixels where two faces meet at the same depth.
    differ = np.abs(culled - full).max(axis=2) > 2
    assert differ.sum() <= 6, f"{differ.sum()} pixels differ"


@pytest.mark.parametrize("name", DEMOS)
def test_a_deformed_tessellation_keeps_its_faces(make_view, name: str) -> None:
    """Before its remesh a deformed tessellation may fold: every face is drawn."""
    engine, session = _engine(name)
    deformed = [bool(k[2]) for k in engine.effective_keys()]
    cullable = engine.cullable_faces()
    for oid, o in enumerate(engine.scene.objects):
        mine = engine.face_owner == oid
        assert cullable[mine].all() == (o.closed and not deformed[oid]), (name, oid)
    view = make_view(engine, session)
    _image(view)
    assert view.actor.GetProperty().GetBackfaceCulling() == bool(cullable.all())
    view.set_interactive(True)  # moving frames skip them on any closed surface
    _image(view)
    assert view.actor.GetProperty().GetBackfaceCulling() == bool(engine.closed_faces.all())


def test_faces_are_kept_when_the_mesh_is_cut_open_or_the_camera_inside(make_view) -> None:
    engine, session = _remeshed("fig2-drops")
    view = make_view(engine, session)
    assert view.may_cull()
    view.set_clip_plane((0, 0, 0), (0, 0, 1))
    assert not view.may_cull()
    view.set_clip_plane(None)
    b = view.bounds()
    view.plotter.camera.position = tuple((b[0] + b[1]) / 2)
    view.plotter.camera.focal_point = tuple(b[1])
    _image(view)
    assert not view.actor.GetProperty().GetBackfaceCulling()


def test_a_large_mesh_moves_as_its_proxy_and_stops_in_full(make_view) -> None:
    engine, session = _engine("fig8-rose", 0.02)
    view = make_view(engine, session)
    assert len(engine.faces) > view.lod_faces
    still = _image(view)
    view.set_interactive(True)
    assert view.lod_shown and not view.actor.GetVisibility()
    proxy = view._proxy
    assert proxy is not None and proxy.n_faces < len(engine.faces) / 3
    moving = _image(view)
    # No visible jump: the proxy draws the same shape in the same colours. (A vertex-clustering
    # proxy of the same size tears the petals: 1.6 and 1.7% here; this one 0.85 and 0.5%.)
    mean = np.abs(moving - still).mean()
    differ = (np.abs(moving - still).max(axis=2) > 48).mean()
    assert mean < 1.2 and differ < 0.012, (mean, differ)
    view.set_interactive(False)
    assert not view.lod_shown and view.actor.GetVisibility()
    np.testing.assert_array_equal(_image(view), still)


def test_the_proxy_follows_the_section_cut_and_the_wireframe_turns_it_off(make_view) -> None:
    engine, session = _engine("fig8-rose", 0.02)
    view = make_view(engine, session)
    view.set_clip_plane((0, 0, 0), (0, 0, 1))
    view.set_interactive(True)
    assert view.lod_shown
    planes = view._proxy_actor.GetMapper().GetClippingPlanes()
    assert planes.GetNumberOfItems() == 1 and planes.GetItemAsObject(0) is view.clip_plane
    view.set_interactive(False)
    view.set_wireframe(True)
    view.set_interactive(True)
    assert not view.lod_shown and view.lod_index() is None, "the wireframe shows the mesh"


def test_a_drag_on_a_large_mesh_previews_its_proxy_and_commits_in_full(make_window, qtbot):
    window = make_window(load_session(SESSIONS / "fig8-rose.marble.json"))
    window.view.lod_faces = 5000
    window._show_engine_mesh()
    assert window.proxies.wait(window.view._mesh_revision) is not None
    window.set_tool("vortex")
    drag = Drag(window)
    drag.drag(60, 20, steps=4, release=False)
    view, engine = window.view, window.engine
    assert view.lod_shown
    proxy = view._proxy
    shown = np.asarray(view._proxy_poly.points[:len(proxy.index)], dtype=np.float64)
    full = engine.preview_tool(window.controller.step.tool())
    np.testing.assert_allclose(shown, full[proxy.index], atol=1e-5)
    engine.evaluate_committed()
    # The mouse pauses: the whole mesh, with the whole preview.
    qtbot.waitUntil(lambda: not view.lod_shown, timeout=5000)
    np.testing.assert_allclose(np.asarray(view.poly.points[:engine.n_vertices]), full,
                               atol=1e-5)
    x, y = drag.center()
    drag.move(x + 62, y + 21)
    assert view.lod_shown, "moving again: the proxy again"
    drag.release(x + 62, y + 21)
    assert not view.lod_shown
    np.testing.assert_allclose(np.asarray(view.poly.points[:engine.n_vertices]),
                               engine.points, atol=1e-5)


def test_an_orbit_moves_the_proxy_and_a_wheel_notch_does_not(make_window, qtbot):
    window = make_window(load_session(SESSIONS / "fig8-rose.marble.json"))
    window.view.lod_faces = 5000
    window._show_engine_mesh()
    assert window.proxies.wait(window.view._mesh_revision) is not None
    drag = Drag(window)
    x, y = drag.center()
    drag.event("MiddleButtonPressEvent", x, y)
    drag.move(x + 20, y)
    assert window.view.lod_shown, "an orbit draws the proxy"
    drag.event("MiddleButtonReleaseEvent", x + 20, y)
    assert not window.view.lod_shown
    drag.event("MiddleButtonPressEvent", x, y)
    drag.move(x + 25, y + 5)
    assert window.view.lod_shown
    qtbot.waitUntil(lambda: not window.view.lod_shown, timeout=5000)  # paused: in full
    drag.event("MiddleButtonReleaseEvent", x + 25, y + 5)
    seen = []
    window.plotter.renderer.AddObserver("StartEvent",
                                        lambda *_: seen.append(window.view.lod_shown))
    drag.event("MouseWheelForwardEvent", x, y)
    assert seen and not any(seen), "a wheel notch renders the full mesh only"
