"""Issue 4 acceptance on every demo session: the remeshed scene keeps every guarantee.

Each demo is remeshed at its own ``max_edge`` where that takes a few seconds (``OWN``), else at
a coarser one (the same scene); every guarantee is then checked against independent
references: topology per object, ``deformed == f(rest)`` with the float64 reference, sphere
rest vertices on their spheres, the edge bound, the exact volume, triangle quality and a real
self-intersection test.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from intersect import self_intersections
from test_remesh import SESSIONS, _edges_len, _expected_volumes, _min_angles_deg

from marble_core import meshutil as mu
from marble_core.evaluate import NumpyBackend
from marble_core.scene import Scene
from marble_core.scene_remesh import remesh_scene
from marble_core.session import load_session

# Demos checked at their own max_edge; the others (finer, slower) at COARSE, or as listed
# (the weld's thin bars need 0.04 for the volume bound).
OWN = {"fig2-drops", "fig3-lines", "fig8-rose"}
COARSE = 0.05
RESOLUTION = {"fig5-weld": 0.04}


@pytest.fixture(scope="module", params=SESSIONS, ids=[os.path.basename(p) for p in SESSIONS])
def remeshed(request):
    session = load_session(request.param)
    name = os.path.basename(request.param).split(".")[0]
    kw = {} if name in OWN else {"max_edge": RESOLUTION.get(name, COARSE)}
    scene = Scene.from_session(session, **kw)
    return scene, remesh_scene(scene, max_passes=12)


def test_converges_within_the_edge_bound(remeshed):
    scene, res = remeshed
    assert res.converged and res.long_edges == 0 and not res.stopped_by_max_vertices
    assert _edges_len(res.deformed, res.faces).max() <= scene.max_edge * (1 + 1e-12)
    assert res.splits > 0


def _euler(faces):
    used, compact = np.unique(faces, return_inverse=True)
    return mu.euler_characteristic(len(used), compact.reshape(-1, 3))


def test_topology_per_object(remeshed):
    scene, res = remeshed
    rest0 = scene.rest_mesh()
    for o in scene.objects:
        f = res.faces[res.owner[res.faces[:, 0]] == o.id]
        f0 = rest0.faces[rest0.object_id[rest0.faces[:, 0]] == o.id]
        assert np.all(res.owner[f] == o.id)  # no face joins two objects
        assert mu.is_closed(f) and mu.is_manifold_oriented(f)
        assert _euler(f) == _euler(f0)


def test_deformed_is_f_of_rest_and_spheres_stay_exact(remeshed):
    scene, res = remeshed
    births = np.array([o.birth for o in scene.objects])
    ref = NumpyBackend().deform(scene.tools, res.rest, births[res.owner])
    np.testing.assert_allclose(res.deformed, ref, atol=1e-9)
    for o in scene.objects:
        if o.shape.kind == "sphere":
            sel = res.owner == o.id
            r = np.linalg.norm(res.rest[sel] - np.asarray(o.shape.center), axis=1)
            np.testing.assert_allclose(r, o.shape.radius, atol=1e-9)


def test_volume_within_half_a_percent(remeshed):
    scene, res = remeshed
    vols = _expected_volumes(scene.objects, res.deformed, res.faces, res.owner)
    for oid, (vol, exact) in vols.items():
        assert abs(vol / exact - 1) < 5e-3, (oid, vol, exact)


def test_triangle_quality(remeshed):
    _, res = remeshed
    q = _min_angles_deg(res.deformed, res.faces)
    assert q.min() > 0
    assert np.mean(q >= 15) >= 0.95


def test_no_self_intersections(remeshed):
    _, res = remeshed
    assert len(self_intersections(res.deformed, res.faces)) == 0
