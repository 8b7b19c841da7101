"""Issue 4 acceptance checks that do not finish yet: every demo session and the bunny case.

Run by hand (``python -m pytest benchmarks/remesh_acceptance.py``); they are kept out of the
test suite until the remesher converges on them in reasonable time (see the issue's note).
"""

# ruff: noqa: F403, F405
from tests.test_remesh import *  # the helpers of the suite


@pytest.mark.parametrize("path", SESSIONS, ids=[os.path.basename(p) for p in SESSIONS])
def test_demo_sessions(path):
    from marble_core.scene import Scene
    from marble_core.session import load_session

    session = load_session(path)
    scene = Scene.from_session(session, max_edge=0.08)
    res = remesh_scene(scene, max_passes=8)
    f = res.faces
    # Topology per object, f-consistency, spheres on their spheres.
    assert mu.is_closed(f) and mu.is_manifold_oriented(f)
    rest0 = scene.rest_mesh()
    assert mu.euler_characteristic(len(res.rest), f) == mu.euler_characteristic(
        len(rest0.rest), rest0.faces)
    births = np.array([o.birth for o in scene.objects])
    np.testing.assert_allclose(
        res.deformed, NumpyBackend().deform(scene.tools, res.rest, births[res.owner]), atol=1e-9)
    for o in scene.objects:
        sel = res.owner == o.id
        if o.shape.kind == "sphere":
            r = np.linalg.norm(res.rest[sel] - np.asarray(o.shape.center), axis=1)
            np.testing.assert_allclose(r, o.shape.radius, atol=1e-9)
    for oid, (vol, exact) in _expected_volumes(scene.objects, res.deformed, f,
                                               res.owner).items():
        assert abs(vol / exact - 1) < 5e-3, (oid, vol, exact)
    q = _min_angles_deg(res.deformed, f)
    assert q.min() > 0
    assert np.mean(q >= 15) >= 0.95
    assert res.converged and res.long_edges == 0
    assert _edges_len(res.deformed, f).max() <= scene.max_edge * (1 + 1e-12)
    assert len(self_intersections(res.deformed, f)) == 0


def test_nested_drops_volume_bookkeeping():
    # Two concentric spheres: the outer surface encloses both exact volumes.
    from types import SimpleNamespace

    vo, fo = icosphere((0, 0, 0), 1.0, 0.2)
    vi, fi = icosphere((0, 0, 0), 0.5, 0.2)
    v = np.concatenate([vo, vi])
    f = np.concatenate([fo, fi + len(vo)])
    owner = np.repeat([0, 1], [len(vo), len(vi)])
    objs = [SimpleNamespace(id=k, exact_rest_volume=lambda r=r: 4 / 3 * math.pi * r**3,
                            rest_volume=None) for k, r in ((0, 1.0), (1, 0.5))]
    vols = _expected_volumes(objs, v, f, owner)
    assert vols[0][1] == pytest.approx(4 / 3 * math.pi * 1.125)
    assert vols[1][1] == pytest.approx(4 / 3 * math.pi * 0.125)


def test_bunny_with_cylindrical_vortex():
    from marble_core.mesh_io import read_mesh
    from marble_core.tools import Vortex

    m = read_mesh(BUNNY)
    v, f = m.vertices, m.faces
    diag = float(np.linalg.norm(v.max(0) - v.min(0)))
    # The benchmark's case: a cylindrical vortex through the body (its axis is singular).
    tools = [Vortex(point=tuple(v.mean(0)), direction=(0, 1, 0), radius=0.3 * diag, alpha=1.0,
                    lam=0.3, shape="cylindrical")]
    be = NumpyBackend()
    settings = RemeshSettings(max_edge=0.02 * diag)
    res = remesh(v, be.deform(tools, v), f, np.zeros(len(v), np.int32),
                 lambda p, o: be.deform(tools, p), settings)
    assert res.converged and res.long_edges == 0
    assert mu.is_closed(res.faces) and mu.is_manifold_oriented(res.faces)
    assert mu.euler_characteristic(len(res.rest), res.faces) == 2
    np.testing.assert_allclose(res.deformed, be.deform(tools, res.rest), atol=1e-9)
    assert _edges_len(res.deformed, res.faces).max() <= settings.max_edge * (1 + 1e-12)
    q = _min_angles_deg(res.deformed, res.faces)
    assert q.min() > 0 and np.mean(q >= 15) >= 0.95
    assert len(self_intersections(res.deformed, res.faces)) == 0
