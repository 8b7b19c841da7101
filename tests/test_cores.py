"""Singular cores (marble_core.cores): tangles where a vortex axis pierces a surface are
retriangulated, and nothing else is touched.

References are independent: the test suite's own grid-based intersection test
(``tests/intersect.py``), the float64 numpy tools, the exact sphere volume.
"""

from __future__ import annotations

import doctest

import numpy as np
import pytest
from intersect import self_intersections
from test_remesh import _edges_len, _min_angles_deg

from marble_core import cores
from marble_core import meshutil as mu
from marble_core.evaluate import NumpyBackend
from marble_core.primitives import icosphere, project_sphere
from marble_core.remesh import RemeshCancelled, RemeshSettings, remesh
from marble_core.tools import Shell, Vortex


def _sheet(n=13, shuffle=None, seed=0):
    """A grid on a paraboloid (an open disk), with the points of ``shuffle`` permuted."""
    g = np.linspace(-1.0, 1.0, n)
    x, y = np.tile(g, n), np.repeat(g, n)
    pts = np.c_[x, y, 0.3 * (x**2 + y**2)]
    v = (np.arange(n - 1)[None, :] + n * np.arange(n - 1)[:, None]).ravel()
    faces = np.concatenate([np.c_[v, v + 1, v + n + 1], np.c_[v, v + n + 1, v + n]])
    if shuffle is not None:
        idx = np.flatnonzero(shuffle(x, y))
        pts[idx] = pts[np.random.default_rng(seed).permutation(idx)]
    return pts, faces


def _mask(pairs, n):
    m = np.zeros(n, dtype=bool)
    m[np.asarray(pairs, dtype=np.int64).ravel()] = True
    return m


@pytest.mark.parametrize("seed", range(3))
def test_components_agree_with_scipy(seed):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rng = np.random.default_rng(seed)
    n = 400
    edges = rng.integers(0, n, size=(300, 2))
    label = cores._components(edges, n)
    count, ref = connected_components(coo_matrix((np.ones(300), edges.T), shape=(n, n)),
                                      directed=False)
    assert len(np.unique(label)) == count
    # The same partition (labels map one to one), each labelled by its smallest vertex.
    assert len(np.unique(np.c_[label, ref], axis=0)) == count
    smallest = np.full(n, n)
    np.minimum.at(smallest, label, np.arange(n))
    np.testing.assert_array_equal(smallest[label], label)


def _simple_reference(poly):
    """Every pair of non-adjacent sides tested by brute force, with exact rationals."""
    from fractions import Fraction

    m = len(poly)
    q = [(Fraction(x), Fraction(y)) for x, y in poly]

    def orient(p, a, b):
        return (a[0] - p[0]) * (b[1] - p[1]) - (a[1] - p[1]) * (b[0] - p[0])

    for i in range(m):
        for j in range(i + 2, m):
            if i == 0 and j == m - 1:
                continue
            a, b, c, d = q[i], q[(i + 1) % m], q[j], q[(j + 1) % m]
            if (orient(a, b, c) * orient(a, b, d) <= 0
                    and orient(c, d, a) * orient(c, d, b) <= 0):
                return False
    return True


@pytest.mark.parametrize("seed", range(40))
def test_simple_polygon_agrees_with_a_brute_force_reference(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(3, 12))
    angle = np.sort(rng.uniform(0, 2 * np.pi, m))
    radius = rng.uniform(0.2, 1.0, m)
    poly = np.c_[radius * np.cos(angle), radius * np.sin(angle)]  # star-shaped: simple
    if seed % 2:
        poly = poly[rng.permutation(m)]  # mostly self-crossing
    if seed % 5 == 0:
        poly[int(rng.integers(m))] = poly[(int(rng.integers(m)))]  # a repeated corner
    assert cores._simple_polygon(poly) == _simple_reference(poly)


@pytest.mark.parametrize("seed", range(6))
def test_point_in_polygon_and_near_sides_agree_with_dense_references(seed):
    """The banded crossing number and the k-d tree's near test give what the dense
    all-points-times-all-sides versions give, on winding star polygons with points on the
    vertices' heights and on the circles themselves."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 300))
    t = np.sort(rng.uniform(0, 2 * np.pi, n))
    r = rng.uniform(0.3, 1.0, n)
    poly = np.column_stack([r * np.cos(t), r * np.sin(t)])
    pts = rng.uniform(-1.1, 1.1, (int(rng.integers(0, 2000)), 2))
    if len(pts):
        pts[: min(len(pts), n), 1] = poly[: min(len(pts), n), 1]  # ties with vertex heights
    a, b = poly, np.roll(poly, -1, axis=0)
    x, y = pts[:, None, 0], pts[:, None, 1]
    straddle = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = a[None, :, 0] + (y - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (
            b[None, :, 1] - a[None, :, 1])
    want = (np.count_nonzero(straddle & (x < xc), axis=1) % 2) == 1
    np.testing.assert_array_equal(cores._in_polygon(pts, poly), want)
    mid, rad = 0.5 * (a + b), 0.5 * np.linalg.norm(b - a, axis=1)
    if len(pts):  # a point exactly on a circle is not inside it
        pts[-1] = mid[0] + np.array([rad[0], 0.0])
    dense = (np.linalg.norm(pts[:, None] - mid[None], axis=2) < rad[None]).any(axis=1)
    np.testing.assert_array_equal(cores._near_any(pts, mid, rad), dense)


def test_simple_polygon_on_known_shapes():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    bowtie = np.array([[0, 0], [1, 1], [1, 0], [0, 1]], dtype=float)
    touching = np.array([[0, 0], [2, 0], [2, 2], [1, 0], [0, 2]], dtype=float)  # a corner on a side
    assert cores._simple_polygon(square)
    assert not cores._simple_polygon(bowtie)
    assert not cores._simple_polygon(touching)
    assert not cores._simple_polygon(square[:2])


@pytest.mark.parametrize("rings", [0, 1, 3])
def test_local_rings_reach_every_face_the_whole_mesh_rings_read(rings):
    rest, faces = icosphere((0, 0, 0), 1.0, 0.15)
    n = len(rest)
    rng = np.random.default_rng(rings)
    seed_v = rng.choice(n, 3, replace=False)
    mask = np.zeros(n, dtype=bool)
    mask[seed_v] = True
    grown = cores._grow(mask, faces, rings)
    expected = np.flatnonzero(grown[faces].any(axis=1))
    near = cores._VertexFaces(faces, n).near(seed_v, rings)
    np.testing.assert_array_equal(near, expected)
    face_of, start = cores.K.vertex_faces(faces, n)
    for v in seed_v:
        np.testing.assert_array_equal(face_of[start[v]:start[v + 1]],
                                      np.flatnonzero((faces == v).any(axis=1)))


def test_module_examples():
    result = doctest.testmod(cores)
    assert result.attempted > 0 and result.failed == 0


@pytest.mark.parametrize("seed", range(4))
def test_intersecting_faces_agrees_with_the_reference(seed):
    pts, faces = _sheet(shuffle=lambda x, y: np.hypot(x, y) < 0.5 + 0.1 * seed, seed=seed)
    got = cores.intersecting_faces(pts, faces)
    assert got.any()
    np.testing.assert_array_equal(got, _mask(self_intersections(pts, faces), len(faces)))


def test_a_few_huge_faces_among_many_small_ones_cost_bounded_memory(monkeypatch):
    # Long slivers across a fine sheet would each cover thousands of cells of a grid sized for
    # the mean face: the grid coarsens instead, and candidate pairs are tested in batches.
    import tracemalloc

    pts, faces = _sheet(n=50, shuffle=lambda x, y: np.hypot(x, y) < 0.2, seed=5)
    rng = np.random.default_rng(0)
    big = rng.uniform(-1, 1, (40, 3, 3)) * [1, 1, 0.3]
    pts = np.concatenate([pts, big.reshape(-1, 3)])
    faces = np.concatenate([faces, len(pts) - 120 + np.arange(120).reshape(40, 3)])
    monkeypatch.setattr(cores, "_PAIR_BATCH", 50_000)  # many batches on this small case
    tracemalloc.start()
    got = cores.intersecting_faces(pts, faces)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 150e6
    np.testing.assert_array_equal(got, _mask(self_intersections(pts, faces), len(faces)))


def _pile(n: int, center, radius: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` random triangles of about ``radius`` in a ball of ``radius``: a tangled core's
    pile, where nearly every face crosses many others."""
    rng = np.random.default_rng(seed)
    corners = np.asarray(center) + rng.uniform(-radius, radius, (n, 3, 3))
    return corners.reshape(-1, 3), np.arange(3 * n).reshape(n, 3)


@pytest.mark.parametrize("seed", range(3))
def test_a_pile_of_crossing_faces_agrees_with_the_reference(seed):
    # Random triangles straddle each other's planes at every angle, near and far: the cheap
    # off-plane reject must never drop a pair that the exact edge tests find crossing.
    sheet, sheet_faces = _sheet(n=15, shuffle=lambda x, y: np.hypot(x, y) < 0.4, seed=seed)
    pile, pile_faces = _pile(300, (0.0, 0.0, 2.0), 0.05, seed)
    slivers, sliver_faces = _pile(60, (0.0, 0.0, -2.0), 0.3, seed + 10)
    slivers = slivers.reshape(-1, 3, 3)
    slivers[:, 2] = slivers[:, 0] + 1e-7 * (slivers[:, 1] - slivers[:, 0])  # near-degenerate
    pts = np.concatenate([sheet, pile, slivers.reshape(-1, 3)])
    faces = np.concatenate([sheet_faces, len(sheet) + pile_faces,
                            len(sheet) + len(pile) + sliver_faces])
    got = cores.intersecting_faces(pts, faces)
    ref = _mask(self_intersections(pts, faces), len(faces))
    assert ref[len(sheet_faces):len(sheet_faces) + 300].mean() > 0.5, "a real pile"
    np.testing.assert_array_equal(got, ref)


def test_grouped_intersections_mark_each_crossing_group_and_only_crossing_faces():
    sheet, sheet_faces = _sheet(n=15, shuffle=lambda x, y: np.hypot(x, y) < 0.4)
    calm, calm_faces = _sheet(n=15)
    calm = calm + (0.0, 0.0, -3.0)  # crosses nothing
    pile, pile_faces = _pile(400, (0.0, 0.0, 3.0), 0.05, 1)
    parts = [(sheet, sheet_faces), (calm, calm_faces), (pile, pile_faces)]
    offsets = np.cumsum([0] + [len(p) for p, _ in parts])
    pts = np.concatenate([p for p, _ in parts])
    faces = np.concatenate([f + o for (_, f), o in zip(parts, offsets, strict=False)])
    group = np.concatenate([np.full(len(f), g) for g, (_, f) in enumerate(parts)])
    group[:5] = -1  # a few faces without a group are tested against everything
    ref = _mask(self_intersections(pts, faces), len(faces))
    got = cores.intersecting_faces(pts, faces, groups=group)
    assert not (got & ~ref).any(), "every marked face really crosses"
    for g in range(3):
        assert got[group == g].any() == ref[group == g].any()
    assert ref[group == 2].sum() > 100 and got[group == 2].sum() < ref[group == 2].sum(), \
        "a crossing pile is known at its first crossings, not tested pair by pair"


def test_a_tangle_beside_a_pile_is_untangled_and_the_pile_left():
    # A shuffled sheet (a tangle with an orderly ring) and, apart, a pile of loose crossing
    # triangles (no disk to retriangulate): the first is repaired, the second left alone.
    sheet, sheet_faces = _sheet(n=25, shuffle=lambda x, y: np.hypot(x, y) < 0.45)
    pile, pile_faces = _pile(500, (0.0, 0.0, 3.0), 0.05, 2)
    pts = np.concatenate([sheet, pile])
    faces = np.concatenate([sheet_faces, len(sheet) + pile_faces])
    seeds = np.r_[cores.folded_faces(sheet, sheet_faces), np.ones(len(pile_faces), dtype=bool)]
    out = cores.untangle(pts, faces, max_edge=0.5, seeds=seeds)
    in_sheet = (out.faces < len(sheet)).all(axis=1)
    assert out.cores == 1
    assert len(self_intersections(pts, out.faces[in_sheet])) == 0
    assert {tuple(f) for f in out.faces[~in_sheet]} == {tuple(f) for f in len(sheet) + pile_faces}


def test_a_shuffled_middle_is_ordered_again():
    pts, faces = _sheet(n=25, shuffle=lambda x, y: np.hypot(x, y) < 0.45)
    out = cores.untangle(pts, faces, max_edge=0.5)
    assert (out.cores, out.failed) == (1, 0)
    assert len(self_intersections(pts, out.faces)) == 0
    # The same disk with the same boundary: one loop, Euler characteristic 1, upward faces.
    loops_in, loops_out = mu.boundary_loops(faces), mu.boundary_loops(out.faces)
    assert len(loops_out) == 1 and set(loops_out[0]) == set(loops_in[0])
    assert mu.euler_characteristic(len(pts), out.faces) == 1
    assert mu.is_manifold_oriented(out.faces)
    assert (mu.face_normals(pts, out.faces)[:, 2] > 0).all()
    assert _edges_len(pts, out.faces).max() <= 0.5
    assert _min_angles_deg(pts, out.faces).min() > 0
    # Faces away from the tangle are kept as they were.
    far = np.hypot(pts[:, 0], pts[:, 1]) > 0.9
    kept = {tuple(f) for f in faces[far[faces].all(axis=1)]}
    assert kept <= {tuple(f) for f in out.faces}


def test_clusters_repaired_ahead_on_two_threads_are_the_clusters_repaired_in_turn(monkeypatch):
    """Every cluster is first repaired against the faces as they are (half of them on a
    helper thread); from the first whose surroundings an earlier core changed on, the rest
    are repaired in turn. The result must be that of repairing every cluster in turn, face
    for face: here three tangles, two near each other (the second is repaired again)."""
    from marble_core import threads

    centres = [(-0.6, -0.5), (-0.6, 0.1), (0.5, 0.5), (0.5, -0.3)]
    pts, faces = _sheet(n=41, shuffle=lambda x, y: np.min(
        [np.hypot(x - a, y - b) for a, b in centres], axis=0) < 0.15)
    calls = []
    repair = cores._repair
    monkeypatch.setattr(cores, "_repair", lambda *a: calls.append(1) or repair(*a))
    monkeypatch.setattr(cores, "AHEAD", False)
    in_turn = cores.untangle(pts, faces, max_edge=0.2)
    clusters = len(calls)
    assert (in_turn.cores, in_turn.failed) == (3, 0) and clusters == 3
    assert len(self_intersections(pts, in_turn.faces)) == 0
    monkeypatch.setattr(cores, "AHEAD", True)
    for threaded in (True, False):
        monkeypatch.setattr(threads, "THREADS", threaded)
        calls.clear()
        ahead = cores.untangle(pts, faces, max_edge=0.2)
        assert len(calls) > clusters  # some were repaired again, in turn
        np.testing.assert_array_equal(ahead.faces, in_turn.faces)
        assert (ahead.cores, ahead.failed, ahead.faces_replaced) == (
            in_turn.cores, in_turn.failed, in_turn.faces_replaced)


def test_untangle_polls_its_check_and_stops_when_it_raises():
    pts, faces = _sheet(n=25, shuffle=lambda x, y: np.hypot(x, y) < 0.45)
    calls = []
    cores.untangle(pts, faces, max_edge=0.5, check=lambda: calls.append(1))
    assert len(calls) >= 4  # per cluster, per region tried and within the intersection tests

    def stop():
        raise RemeshCancelled("stop")

    with pytest.raises(RemeshCancelled):
        cores.untangle(pts, faces, max_edge=0.5, check=stop)


def test_meshes_that_do_not_cross_are_left_alone():
    # Every face a seed, but nothing crosses: a fold is not a tangle.
    pts, faces = _sheet()
    pts[:, 2] = 3.0 * np.abs(pts[:, 0])  # a sharp crease
    out = cores.untangle(pts, faces, max_edge=0.5, seeds=np.ones(len(faces), dtype=bool))
    assert (out.cores, out.failed) == (0, 0)
    np.testing.assert_array_equal(out.faces, faces)


def test_a_tangle_with_no_orderly_ring_around_it_is_left_as_it_was():
    pts, faces = _sheet(shuffle=lambda x, y: np.ones_like(x, dtype=bool))
    out = cores.untangle(pts, faces, max_edge=0.5, seeds=np.ones(len(faces), dtype=bool))
    assert (out.cores, out.failed) == (0, 1)
    np.testing.assert_array_equal(out.faces, faces)


@pytest.fixture(scope="module")
def vortex_sphere():
    """A unit sphere with a cylindrical vortex through it (tilted axis, off centre)."""
    tools = [Vortex(point=(0.1, 0.0, 0.0), direction=(0.4, 0.0, 1.0), radius=0.5, alpha=0.3,
                    lam=0.5, shape="cylindrical")]
    be = NumpyBackend()
    rest, faces = icosphere((0, 0, 0), 1.0, 0.1)

    def evaluate(p, o):
        return be.deform(tools, p)

    def project(p, o):
        return project_sphere(p, (0, 0, 0), 1.0)

    settings = RemeshSettings(max_edge=0.1)
    args = (rest, evaluate(rest, None), faces, np.zeros(len(rest), np.int32), evaluate, settings)
    plain = remesh(*args, project=project, untangle=False)
    res = remesh(*args, project=project)
    return tools, settings, plain, res


def test_vortex_through_a_sphere_crosses_itself_without_untangling(vortex_sphere):
    _, _, plain, _ = vortex_sphere
    assert plain.cores == 0 and len(self_intersections(plain.deformed, plain.faces)) > 0


def test_vortex_through_a_sphere_is_untangled(vortex_sphere):
    tools, settings, plain, res = vortex_sphere
    assert res.cores == 2 and res.converged
    assert len(self_intersections(res.deformed, res.faces)) == 0
    assert mu.is_closed(res.faces) and mu.is_manifold_oriented(res.faces)
    assert mu.euler_characteristic(len(res.rest), res.faces) == 2
    assert _edges_len(res.deformed, res.faces).max() <= settings.max_edge * (1 + 1e-12)
    np.testing.assert_allclose(res.deformed, NumpyBackend().deform(tools, res.rest), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(res.rest, axis=1), 1.0, atol=1e-9)
    assert abs(mu.signed_volume(res.deformed, res.faces) / (4 / 3 * np.pi) - 1) < 5e-3
    q = _min_angles_deg(res.deformed, res.faces)
    assert q.min() > 0 and np.mean(q >= 15) >= 0.95


def test_untangling_changes_only_the_cores(vortex_sphere):
    tools, settings, plain, res = vortex_sphere
    # Both runs are the same until the cores are replaced: away from the axis (where the
    # swirl is bounded) they have the same faces, compared by their rest corners.
    axis = np.asarray(tools[0].direction, dtype=float)
    axis /= np.linalg.norm(axis)

    def far_faces(r):
        q = r.deformed - np.asarray(tools[0].point)
        dist = np.linalg.norm(q - np.outer(q @ axis, axis), axis=1)
        f = r.faces[(dist[r.faces] > 3 * settings.max_edge).all(axis=1)]
        return {tuple(np.round(r.rest[f].reshape(-1, 9)[i], 12)) for i in range(len(f))}

    far = far_faces(res)
    assert len(far) > 0.8 * len(res.faces)
    assert far == far_faces(plain)
    assert len(res.faces) < len(plain.faces)  # the tangles' crowded points are thinned


def _sphere_case(tool):
    be = NumpyBackend()
    rest, faces = icosphere((0, 0, 0), 1.0, 0.1)

    def evaluate(p, o):
        return be.deform([tool], p)

    def project(p, o):
        return project_sphere(p, (0, 0, 0), 1.0)

    return remesh(rest, evaluate(rest, None), faces, np.zeros(len(rest), np.int32), evaluate,
                  RemeshSettings(max_edge=0.1), project=project)


@pytest.mark.parametrize("tool", [
    # Strong enough that its axis tangles the surface (at alpha 0.3, below, the remesh's edits
    # leave no crossing: no core to untangle).
    Shell(point=(0.1, 0.0, 0.0), direction=(0.4, 0.0, 1.0), radius=0.5, alpha=0.4, lam=0.5,
          shape="cylindrical"),
    # A spherical vortex centred on the surface, its axis across it (along the normal, tilted).
    Vortex(point=(0.0, 0.0, 1.0), direction=(0.0, 0.0, 1.0), radius=0.4, alpha=0.3, lam=0.5,
           shape="spherical"),
    Vortex(point=(0.0, 0.0, 1.0), direction=(1.0, 0.0, 1.0), radius=0.4, alpha=0.3, lam=0.5,
           shape="spherical"),
], ids=["cylindrical-shell", "spherical-vortex-normal", "spherical-vortex-tilted"])
def test_other_singular_tools_are_untangled(tool):
    res = _sphere_case(tool)
    assert res.cores >= 1 and res.tangled == 0 and res.converged
    assert len(self_intersections(res.deformed, res.faces)) == 0
    assert mu.is_closed(res.faces) and mu.is_manifold_oriented(res.faces)
    assert mu.euler_characteristic(len(res.rest), res.faces) == 2


def test_a_weaker_shell_through_the_surface_comes_out_clean():
    # Whether a tangle forms there depends on the edits; either way none is left.
    res = _sphere_case(Shell(point=(0.1, 0.0, 0.0), direction=(0.4, 0.0, 1.0), radius=0.5,
                             alpha=0.3, lam=0.5, shape="cylindrical"))
    assert res.tangled == 0 and res.converged
    assert len(self_intersections(res.deformed, res.faces)) == 0
    assert mu.is_closed(res.faces) and mu.is_manifold_oriented(res.faces)
    assert mu.euler_characteristic(len(res.rest), res.faces) == 2


def test_a_vortex_centred_on_the_surface_along_it_comes_out_clean():
    # Centred on the surface with its axis along it, a spherical vortex twists the surface
    # into a screw around the centre, where no disk is a graph over a plane (the earlier
    # remesher left a tangle there, reported). The compiled remesher's collapses and flips keep
    # every face of M' within 30° of its neighbours, so no tangle forms; were one left, it
    # would be reported (the untangle unit tests above cover that path).
    res = _sphere_case(Vortex(point=(0.0, 0.0, 1.0), direction=(1.0, 0.0, 0.0), radius=0.4,
                              alpha=0.3, lam=0.5, shape="spherical"))
    assert res.converged and res.tangled == 0
    assert len(self_intersections(res.deformed, res.faces)) == 0
    assert mu.is_closed(res.faces) and mu.is_manifold_oriented(res.faces)
    assert mu.euler_characteristic(len(res.rest), res.faces) == 2
    q = _min_angles_deg(res.deformed, res.faces)
    assert q.min() > 0 and np.mean(q >= 15) >= 0.95


def test_a_remeshed_core_remeshes_again_after_the_vortex_changes(vortex_sphere):
    # The app keeps the remeshed rest mesh across edits: the untangled core (scrambled in M)
    # is deformed by the edited vortex and remeshed again, and must come out as clean.
    tools, settings, _, res = vortex_sphere
    be = NumpyBackend()
    edited = [Vortex(point=tools[0].point, direction=tools[0].direction, radius=0.5, alpha=0.2,
                     lam=0.5, shape="cylindrical")]

    def evaluate(p, o):
        return be.deform(edited, p)

    def project(p, o):
        return project_sphere(p, (0, 0, 0), 1.0)

    again = remesh(res.rest, evaluate(res.rest, None), res.faces, res.owner, evaluate, settings,
                   project=project)
    assert again.converged and again.tangled == 0
    assert len(self_intersections(again.deformed, again.faces)) == 0
    assert mu.is_closed(again.faces) and mu.is_manifold_oriented(again.faces)
    assert mu.euler_characteristic(len(again.rest), again.faces) == 2
    assert _edges_len(again.deformed, again.faces).max() <= settings.max_edge * (1 + 1e-12)
    assert abs(mu.signed_volume(again.deformed, again.faces) / (4 / 3 * np.pi) - 1) < 5e-3
    q = _min_angles_deg(again.deformed, again.faces)
    assert q.min() > 0 and np.mean(q >= 15) >= 0.95


def test_pair_batches_cost_memory_per_cell_not_per_pair(monkeypatch):
    # One crowded cell of a pile holds 1.1M pairs; batches of one pair each used to ask for an
    # array of pairs.sum() // _PAIR_BATCH bounds (31.9 TiB on 2,500 swirls).
    import tracemalloc

    pts, faces = _pile(1500, (0.0, 0.0, 0.0), 0.05, seed=1)
    monkeypatch.setattr(cores, "_PAIR_BATCH", 1)
    monkeypatch.setattr(cores, "_CELLS_PER_FACE", 1)  # the grid coarsens to one cell
    tracemalloc.start()
    got = cores.intersecting_faces(pts, faces)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    np.testing.assert_array_equal(got, _mask(self_intersections(pts, faces), len(faces)))
    assert peak < 4e6, peak  # an array of 1.1M int64 bounds alone would be 9 MB


def test_too_many_pairs_is_refused_before_testing():
    pts, faces = _pile(300, (0.0, 0.0, 0.0), 0.05, seed=2)
    with pytest.raises(cores.TooManyPairs, match="candidate pairs among 300 faces"):
        cores.intersecting_faces(pts, faces, max_pairs=1000)
    assert cores.intersecting_faces(pts, faces, max_pairs=10**9).any()


@pytest.mark.parametrize("bound", ["MAX_CHECKED_FACES", "MAX_PAIRS"])
def test_a_mesh_folded_beyond_the_work_bounds_is_left_and_reported(monkeypatch, bound):
    # Two tangled sheets side by side: within the bounds both are repaired; beyond them (a mesh
    # folded over most of it is no core) the faces stay as they were and both clusters are
    # reported, in bounded time.
    a, fa = _sheet(shuffle=lambda x, y: np.hypot(x, y) < 0.5, seed=3)
    b, fb = _sheet(shuffle=lambda x, y: np.hypot(x, y) < 0.5, seed=4)
    pts = np.concatenate([a, b + (5.0, 0.0, 0.0)])
    faces = np.concatenate([fa, fb + len(a)])
    assert cores.untangle(pts, faces, max_edge=0.6).cores == 2
    folded = int(cores.folded_faces(pts, faces).sum())
    # The faces bound above the folded faces (their surroundings are more), the pairs one low.
    monkeypatch.setattr(cores, bound, folded if bound == "MAX_CHECKED_FACES" else 50)
    out = cores.untangle(pts, faces, max_edge=0.6)
    assert (out.cores, out.failed) == (0, 2)
    np.testing.assert_array_equal(out.faces, faces)
    monkeypatch.setattr(cores, "MAX_CHECKED_FACES", folded - 1)  # fewer than the folded faces
    out = cores.untangle(pts, faces, max_edge=0.6)
    assert (out.cores, out.failed) == (0, 1)
    np.testing.assert_array_equal(out.faces, faces)


def test_thousands_of_singular_swirls_remesh_in_bounded_memory():
    # 2,500 small spherical vortices centred on and near a sphere: every centre on the surface
    # swirls it without bound, so refinement runs to max_vertices and folds the mesh over
    # itself nearly everywhere. The remesh and its cores step must end with a closed, manifold,
    # f-consistent mesh in memory linear in it. (At the default 2M vertices the cores step asked
    # for terabytes: the unit tests above hold its bounds; this holds the whole path at 20k.)
    import tracemalloc

    from app.bench import small_tools_session
    from marble_core.scene import Scene
    from marble_core.scene_remesh import remesh_scene
    from opencl import OpenCLBackend

    session = small_tools_session(2500, singular=True, max_vertices=20_000)
    scene = Scene.from_session(session)
    backend = OpenCLBackend()
    tracemalloc.start()
    res = remesh_scene(scene, backend)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert res.stopped_by_max_vertices and len(res.rest) <= 20_000
    assert mu.is_closed(res.faces) and mu.is_manifold_oriented(res.faces)
    np.testing.assert_allclose(res.deformed, backend.deform(scene.tools, res.rest),
                               atol=1e-4)
    assert peak < 2_000 * len(res.rest) + 20e6, peak  # about 1.7 kB per vertex here


def _rhombus(lift: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two counter-clockwise triangles of a rhombus a, b (its short diagonal, shared), c, d
    in the plane, and its corners in space with a and b lifted apart by ``lift``."""
    xy = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 1.2], [0.0, -1.2]])
    pts = np.column_stack([xy, [lift, -lift, 0.0, 0.0]])
    return np.array([[0, 1, 2], [1, 0, 3]]), xy, pts


def test_a_long_inner_side_of_a_new_core_is_flipped_where_that_shortens_it():
    tri, xy, pts = _rhombus(0.8)  # a-b: 2.56 in space, c-d: 2.4
    out = cores._flip_long_sides(tri, xy, pts, max_edge=2.45)
    sides = {frozenset((int(f[k]), int(f[(k + 1) % 3]))) for f in out for k in range(3)}
    assert frozenset((2, 3)) in sides and frozenset((0, 1)) not in sides
    p = xy[out]
    assert (cores._orient(p[:, 0], p[:, 1], p[:, 2]) > 0).all()  # still counter-clockwise
    # Both outer sides of every face stay: the loop (a, d, b, c) is unchanged.
    assert {frozenset(s) for s in ((0, 3), (3, 1), (1, 2), (2, 0))} <= sides
    # Not where the other diagonal is longer, and not where the quad is not convex.
    np.testing.assert_array_equal(cores._flip_long_sides(tri, xy, pts, max_edge=2.0), out)
    kept, xy2, pts2 = _rhombus(0.0)  # a-b: 2 in space, c-d 2.4: a-b stays
    np.testing.assert_array_equal(cores._flip_long_sides(kept, xy2, pts2, max_edge=1.9), kept)
    xy3 = xy2.copy()
    xy3[3] = [1.5, -0.1]  # d beyond b: the quad a, d, b, c is a dart (c-d would leave it)
    bent = np.array([[0, 1, 2], [1, 0, 3]])
    pts3 = np.column_stack([xy3, [3.0, -3.0, 0.0, 0.0]])
    np.testing.assert_array_equal(cores._flip_long_sides(bent, xy3, pts3, max_edge=1.0), bent)
