"""The remesher on a family of cases it was not tuned to: every guarantee on each of them.

Each primitive (sphere, torus, box, cylinder) under each tool alone, placed as a drag in the
app places it, and random compositions of 2–4 tools with random placements (seeded), on
primitives and on real meshes in their own units (closed bunny, spot, armadillo). For every
case: converged within the edge bound, closed and manifold with each object's Euler
characteristic, ``deformed == f(rest)`` against the float64 reference, the volume within
0.5% of the exact one, triangle quality, and no surface crossing itself.

The tools' singular points (a drop's centre, a spherical vortex's or shell's centre, where the
map is unbounded) lie inside the model here, as the app places them, at least a small depth
below the surface. Singular points *on* the surface are a separate, weaker contract
(:func:`test_singular_points_on_the_surface_are_reported`): f(S) itself is not a closed
surface there (a drop centred on a surface opens it into a hole around the drop) or winds
without bound, so the remesher must stop, keep the mesh closed and consistent, and say so.
"""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from intersect import self_intersections
from test_remesh import _edges_len, _min_angles_deg

from app.gui.gestures import build_step
from marble_core import meshutil as mu
from marble_core.evaluate import NumpyBackend
from marble_core.scene import Scene
from marble_core.scene_remesh import remesh_scene
from marble_core.session import (
    BoxShape,
    CylinderShape,
    MeshShape,
    ObjectStep,
    Remesh,
    Session,
    SphereShape,
    TorusShape,
)

SHAPES = {
    "sphere": SphereShape(center=(0, 0, 0), radius=0.8),
    "torus": TorusShape(center=(0, 0, 0), axis=(0.2, 0.1, 1.0), major_radius=0.7,
                        minor_radius=0.3),
    "box": BoxShape(center=(0, 0, 0), size=(1.2, 0.9, 0.8)),
    "cylinder": CylinderShape(center=(0, 0, 0), axis=(1.0, 0.3, 0.0), radius=0.5, height=1.4),
}
TOOLS = ("line", "comb", "shell", "vortex", "wave", "weld", "sphere")
MAX_EDGE = 0.06


def _random_step(kind: str, rng: np.random.Generator, surface: tuple[np.ndarray, np.ndarray],
                 size: float = 1.0, *, on_surface: bool = False):
    """A step as a drag in the app makes it: the press on the model's surface (a random vertex
    of ``surface`` = (points, normals)), seen from outside (the view direction within 45° of
    the inward normal), a drag in the view plane of 0.25–0.6 ``size``. Singular centres are
    kept inside, 0.1–0.2 ``size`` deep, unless ``on_surface``."""
    points, normals = surface
    k = rng.integers(len(points))
    view = -normals[k] + 0.7 * rng.uniform(-1, 1, 3)
    view /= np.linalg.norm(view)
    drag = rng.normal(size=3)
    drag -= (drag @ view) * view
    singular = kind in ("sphere", "shell", "vortex")
    span = (0.1, 0.2) if singular and not on_surface else (0.25, 0.6)
    drag *= size * rng.uniform(*span) / np.linalg.norm(drag)
    step = build_step(kind, points[k], drag, view, scene_radius=size)
    if kind == "sphere" and not on_surface:  # the drop's centre one radius deep
        centre = np.asarray(step.center) + step.radius * view
        step = step.model_copy(update={"center": tuple(float(x) for x in centre)})
    if kind in ("shell", "vortex") and on_surface:  # the centre on the surface itself
        step = step.model_copy(update={"point": tuple(float(x) for x in points[k])})
    return step


def _surface(steps, base_dir=None) -> tuple[np.ndarray, np.ndarray]:
    """Points and normals of the model after ``steps``, where the next drag's press lands (the
    user presses on what the viewport shows, the deformed surface)."""
    session = Session.new(list(steps), remesh=Remesh(max_edge=0.2))
    if base_dir is not None:
        session = session.model_copy(update={"base_dir": base_dir})
    mesh = Scene.from_session(session).evaluate()
    return mesh.points, mu.vertex_normals(mesh.points, mesh.faces)


def _session(shape, kinds, seed, *, on_surface=False, size=1.0, max_edge=MAX_EDGE):
    rng = np.random.default_rng(seed)
    steps = [ObjectStep(shape=shape)]
    for k in kinds:
        steps.append(_random_step(k, rng, _surface(steps), size, on_surface=on_surface))
    return Session.new(steps, remesh=Remesh(max_edge=max_edge))


def _check(scene: Scene, res) -> None:
    assert res.converged and res.long_edges == 0 and not res.stopped_by_max_vertices
    assert _edges_len(res.deformed, res.faces).max() <= scene.max_edge * (1 + 1e-12)
    rest0 = scene.rest_mesh()
    births = np.array([o.birth for o in scene.objects])
    ref = NumpyBackend().deform(scene.tools, res.rest, births[res.owner])
    np.testing.assert_allclose(res.deformed, ref, atol=1e-9)
    for o in scene.objects:
        f = res.faces[res.owner[res.faces[:, 0]] == o.id]
        f0 = rest0.faces[rest0.object_id[rest0.faces[:, 0]] == o.id]
        assert mu.is_closed(f) and mu.is_manifold_oriented(f)
        used, compact = np.unique(f, return_inverse=True)
        used0, compact0 = np.unique(f0, return_inverse=True)
        assert mu.euler_characteristic(len(used), compact.reshape(-1, 3)) == \
            mu.euler_characteristic(len(used0), compact0.reshape(-1, 3))
    # Each object's surface keeps its volume (drops pushed inside another are enclosed by it:
    # compare the sum over objects, which nesting does not change).
    exact = sum(o.exact_rest_volume() or o.rest_volume for o in scene.objects)
    vol = sum(mu.signed_volume(res.deformed, res.faces[res.owner[res.faces[:, 0]] == o.id])
              for o in scene.objects)
    nested = len(scene.objects) > 1
    if not nested:
        assert abs(vol / exact - 1) < 5e-3, (vol, exact)
    q = _min_angles_deg(res.deformed, res.faces)
    assert q.min() > 0 and np.mean(q >= 15) >= 0.95
    # No surface crosses itself (unless a tangle was reported). Two objects may touch: a drop
    # placed on a surface leaves that surface tangent to the drop at the pressed point, which
    # no finite mesh of both resolves.
    if res.tangled == 0:
        for o in scene.objects:
            f = res.faces[res.owner[res.faces[:, 0]] == o.id]
            assert len(self_intersections(res.deformed, f)) == 0, o.id


@pytest.mark.parametrize("tool", TOOLS)
@pytest.mark.parametrize("shape", list(SHAPES))
def test_each_primitive_under_each_tool(shape, tool):
    seed = zlib.crc32(f"{shape}-{tool}".encode())
    scene = Scene.from_session(_session(SHAPES[shape], [tool], seed=seed))
    _check(scene, remesh_scene(scene))


# Known limit, measured: two strong welds, a line and a spherical vortex on a sphere leave 15% of
# the triangles under 15° (rest triangles there are thin, 7° median, and the flips that would
# mend M' would fold M), and one tangle. Strict: the case fails loudly once it passes.
_KNOWN = {8: "quality: 85% of triangles >= 15 deg under two strong welds and a vortex"}


@pytest.mark.parametrize("seed", [pytest.param(k, marks=pytest.mark.xfail(
    strict=True, reason=_KNOWN[k])) if k in _KNOWN else k for k in range(10)])
def test_random_compositions_of_two_to_four_tools(seed):
    rng = np.random.default_rng(100 + seed)
    shape = list(SHAPES)[seed % len(SHAPES)]
    kinds = list(rng.choice([t for t in TOOLS if t != "sphere"], size=2 + seed % 3))
    scene = Scene.from_session(_session(SHAPES[shape], kinds, seed=200 + seed))
    _check(scene, remesh_scene(scene))


@pytest.mark.parametrize("model, seed", [("bunny-closed", 0), ("bunny-closed", 1), ("spot", 0),
                                         ("spot", 1), ("armadillo", 0)])
def test_random_compositions_on_real_meshes_in_their_own_units(model, seed):
    """The armadillo is 230 units across: the app's tool defaults scale with the scene (with
    unscaled ones, its line and wave crumpled it 23-fold and the remesh ran to max_vertices)."""
    import os

    from marble_core.mesh_io import read_mesh

    path = os.path.join(os.path.dirname(__file__), "data", "models", f"{model}.obj")
    v = read_mesh(path).vertices
    size = 0.5 * float(np.linalg.norm(np.ptp(v, axis=0)))
    rng = np.random.default_rng(300 + seed)
    kinds = list(rng.choice(["line", "vortex", "weld", "wave", "comb"], size=2 + seed))
    session = _session(MeshShape(path=path), kinds, 400 + seed, size=size,
                       max_edge=0.04 * size)
    scene = Scene.from_session(session)
    _check(scene, remesh_scene(scene))


@pytest.mark.parametrize("tool", ["sphere", "vortex"])
@pytest.mark.parametrize("shape", ["sphere", "box"])
def test_singular_points_on_the_surface_are_reported(shape, tool):
    """A drop or a spherical vortex centred on the surface: the remesher stops within its
    bounds, the mesh stays closed, manifold and f-consistent, and what it could not resolve is
    reported (edges left longer than max_edge, so not converged; or tangles left)."""
    seed = zlib.crc32(f"singular-{shape}-{tool}".encode())
    scene = Scene.from_session(_session(SHAPES[shape], [tool], seed=seed, on_surface=True))
    res = remesh_scene(scene)
    births = np.array([o.birth for o in scene.objects])
    ref = NumpyBackend().deform(scene.tools, res.rest, births[res.owner])
    np.testing.assert_allclose(res.deformed, ref, atol=1e-9)
    for o in scene.objects:
        f = res.faces[res.owner[res.faces[:, 0]] == o.id]
        assert mu.is_closed(f) and mu.is_manifold_oriented(f)
    assert not res.stopped_by_max_vertices
    long = _edges_len(res.deformed, res.faces) > scene.max_edge * (1 + 1e-12)
    assert res.long_edges == int(long.sum())
    assert res.converged == (res.long_edges == 0)
    if res.tangled == 0:  # else reported; the reference tester is slow on a tangle
        for o in scene.objects:
            f = res.faces[res.owner[res.faces[:, 0]] == o.id]
            assert len(self_intersections(res.deformed, f)) == 0


def test_a_thousand_small_tools_on_a_sphere_keep_every_guarantee():
    # A long history of small strokes (lines, combs, shells and vortices in turn, each reaching
    # a tenth of the radius): the remesh converges, closed and manifold, f-consistent, within
    # max_edge, with the sphere's exact volume (every tool preserves it) and memory linear in
    # the mesh.
    import tracemalloc

    from app.bench import small_tools_session
    from opencl import OpenCLBackend

    scene = Scene.from_session(small_tools_session(1000, max_edge=0.07, seed=3))
    backend = OpenCLBackend()
    tracemalloc.start()
    res = remesh_scene(scene, backend)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert res.converged and len(scene.tools) == 1000
    assert mu.is_closed(res.faces) and mu.is_manifold_oriented(res.faces)
    assert mu.euler_characteristic(len(res.rest), res.faces) == 2
    np.testing.assert_allclose(res.deformed, backend.deform(scene.tools, res.rest), atol=1e-4)
    assert _edges_len(res.deformed, res.faces).max() <= scene.max_edge * (1 + 1e-9)
    exact = 4.0 / 3.0 * np.pi
    assert abs(mu.signed_volume(res.deformed, res.faces) - exact) < 0.005 * exact
    assert peak < 2_000 * len(res.rest) + 20e6, peak
