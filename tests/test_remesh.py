"""Adaptive remeshing (marble_core.remesh): topology, f-consistency, bounds, volume, quality."""

from __future__ import annotations

import glob
import math
import os
from collections.abc import Callable

import numpy as np
import pytest
from intersect import self_intersections, triangle_pairs_intersect

from marble_core import meshutil as mu
from marble_core import remesh_kernels as K
from marble_core import threads
from marble_core.evaluate import NumpyBackend
from marble_core.primitives import icosphere, project_sphere
from marble_core.remesh import RemeshCancelled, RemeshSettings, _Remesher, remesh
from marble_core.tools import Weld

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SESSIONS = sorted(glob.glob(os.path.join(ROOT, "assets", "sessions", "*.marble.json")))
MODELS = os.path.join(ROOT, "tests", "data", "models")
BUNNY = os.path.join(MODELS, "bunny-closed.obj")
OPEN_BUNNY = os.path.join(MODELS, "stanford-bunny.obj")


def _edges_len(v, f):
    e, _ = mu.unique_edges(f)
    return np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)


def _min_angles_deg(v, f):
    p = v[f]
    ang = []
    for k in range(3):
        a, b, c = p[:, k], p[:, (k + 1) % 3], p[:, (k + 2) % 3]
        u, w = b - a, c - a
        cos = np.einsum("ij,ij->i", u, w) / (np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1))
        ang.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.min(ang, axis=0)


def _twisted_sphere(max_edge=0.2):
    rest, faces = icosphere((0, 0, 0), 1.0, max_edge)
    tools = [Weld((0, 0, 0), (0, 0, 1), 2.5)]
    be = NumpyBackend()

    def evaluate(p, o):
        return be.deform(tools, p)

    def project(p, o):
        return project_sphere(p, (0, 0, 0), 1.0)

    return rest, evaluate(rest, None), faces, evaluate, project, tools


def _winding_number(v, f, p):
    """Generalised winding number of the closed mesh ``(v, f)`` at point ``p``."""
    t = v[f] - np.asarray(p, float)
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
    det = np.einsum("ij,ij->i", a, np.cross(b, c))
    den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", b, c) * la
           + np.einsum("ij,ij->i", c, a) * lb)
    return float(np.sum(2 * np.arctan2(det, den)) / (4 * np.pi))


def _expected_volumes(objects, deformed, faces, owner):
    """Exact volume enclosed by each object's deformed surface: its own plus nested objects'.

    A drop inserted inside an earlier drop is enclosed by that drop's surface, so the earlier
    surface's volume is the sum of both exact volumes. Enclosure is decided by the winding
    number of one vertex of the inner object with respect to the outer surface.
    """
    exact = {o.id: o.exact_rest_volume() or o.rest_volume for o in objects}
    face_owner = owner[faces[:, 0]]
    out = {}
    for o in objects:
        fo = faces[face_owner == o.id]
        total = exact[o.id]
        for q in objects:
            if q.id == o.id:
                continue
            idx = np.flatnonzero(owner == q.id)
            if len(idx) and abs(_winding_number(deformed, fo, deformed[idx[0]])) > 0.5:
                total += exact[q.id]
        out[o.id] = (mu.signed_volume(deformed, fo), total)
    return out


# --------------------------------------------------------------------------- the tester


def test_intersection_tester_on_crafted_pairs():
    a = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], float)
    piercing = np.array([[[0.2, 0.2, -1], [0.3, 0.2, 1], [0.2, 0.4, 1]]], float)
    above = piercing + [0, 0, 1.5]
    assert triangle_pairs_intersect(a, piercing)[0]
    assert not triangle_pairs_intersect(a, above)[0]
    # As a mesh: the piercing pair is found, the separated pair is not.
    v = np.concatenate([a[0], piercing[0]])
    assert len(self_intersections(v, np.array([[0, 1, 2], [3, 4, 5]]))) == 1
    v = np.concatenate([a[0], above[0]])
    assert len(self_intersections(v, np.array([[0, 1, 2], [3, 4, 5]]))) == 0


def test_intersection_tester_clean_sphere_and_folded_one():
    v, f = icosphere((0, 0, 0), 1.0, 0.3)
    assert len(self_intersections(v, f)) == 0
    w = v.copy()
    top = np.argmax(v[:, 2])
    w[top] = [0, 0, -1.5]  # pull one vertex through the far side of the sphere
    assert len(self_intersections(w, f)) > 0


# --------------------------------------------------------------------------- settings


def test_settings_validation():
    s = RemeshSettings(max_edge=0.1)
    assert s.min_edge == pytest.approx(0.025)
    with pytest.raises(ValueError):
        RemeshSettings(max_edge=0.1, min_edge=0.05)
    with pytest.raises(ValueError):
        RemeshSettings(max_edge=-1)
    with pytest.raises(ValueError):
        RemeshSettings(max_edge=0.1, min_angle=20, max_angle=15)


# --------------------------------------------------------------------------- synthetic


@pytest.fixture(scope="module")
def twisted():
    rest, deformed, faces, evaluate, project, tools = _twisted_sphere()
    settings = RemeshSettings(max_edge=0.12, min_edge=0.03)
    res = remesh(rest, deformed, faces, np.zeros(len(rest), np.int32), evaluate, settings,
                 project=project)
    return rest, faces, res, settings, tools


def test_twisted_sphere_topology(twisted):
    rest, faces, res, _, _ = twisted
    assert mu.is_closed(res.faces)
    assert mu.is_manifold_oriented(res.faces)
    assert mu.euler_characteristic(len(res.rest), res.faces) == 2
    assert res.splits > 0 and res.collapses >= 0 and res.passes >= 1


def test_twisted_sphere_consistency(twisted):
    _, _, res, _, tools = twisted
    np.testing.assert_allclose(res.deformed, NumpyBackend().deform(tools, res.rest), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(res.rest, axis=1), 1.0, atol=1e-9)


def test_twisted_sphere_edges_volume_quality(twisted):
    _, _, res, settings, _ = twisted
    assert res.converged
    assert _edges_len(res.deformed, res.faces).max() <= settings.max_edge * (1 + 1e-12)
    vol = mu.signed_volume(res.deformed, res.faces)
    assert abs(vol / (4 / 3 * math.pi) - 1) < 5e-3
    q = _min_angles_deg(res.deformed, res.faces)
    assert q.min() > 0
    assert np.mean(q >= 15) >= 0.95
    assert len(self_intersections(res.deformed, res.faces)) == 0


def _open_twisted_grid(n=21):
    """The unit square as a grid, twisted about its x axis (an open mesh)."""
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    rest = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], 1)
    idx = np.arange(n * n).reshape(n, n)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    tools = [Weld((0.5, 0.5, 0), (1, 0, 0), 3.0)]
    be = NumpyBackend()

    def ev(p, o):
        return be.deform(tools, p)

    return rest, ev(rest, None), faces, ev


def _region_case(name):
    from types import SimpleNamespace

    from marble_core.scene_remesh import pattern_label

    if name == "open grid":
        rest, d, faces, ev = _open_twisted_grid()
        return (rest, d, faces, ev, RemeshSettings(max_edge=0.06, min_edge=0.02)), {}
    rest, d, faces, evaluate, project, _ = _twisted_sphere()
    args = (rest, d, faces, evaluate)
    if name == "sphere":
        return args + (RemeshSettings(max_edge=0.12, min_edge=0.03),), {"project": project}
    if name == "labels":
        stripes = SimpleNamespace(kind="stripes", axis=(1.0, 0.3, 0.0), center=(0, 0, 0),
                                  period=0.25, colors=["#000000", "#ffffff"])
        return args + (RemeshSettings(max_edge=0.2, min_edge=0.02),), {
            "project": project, "label": pattern_label([stripes])}
    return args + (RemeshSettings(max_edge=0.15, curvature_weighted=True),), {
        "project": project}


@pytest.mark.parametrize("case", ["sphere", "open grid", "labels", "curvature weighted"])
def test_judging_only_around_changes_decides_as_judging_everything(monkeypatch, case):
    """Split, collapse and flip candidates are judged only around the vertices that an edit
    touched since they were last judged; that must not change a single decision (closed and
    open meshes, colour labels, curvature-weighted lengths)."""
    (rest, d, faces, ev, settings), kw = _region_case(case)
    owner = np.zeros(len(rest), np.int32)
    # The plane between the two parts (see test_the_helper_thread_changes_nothing) halves the
    # work, which judging everything changes: here it halves the vertices in both runs.
    halve = _Remesher.split_parts
    monkeypatch.setattr(_Remesher, "split_parts",
                        lambda self, work: halve(self, np.arange(0, self.nv, 7)))
    local = remesh(rest, d, faces, owner, ev, settings, **kw)
    split, collapse, sweep = K.split_marks, K.collapse_candidates, K.flip_sweep

    def everything(fn):
        def call(*args):
            args[-1][:] = K.ALL  # the touched mask: judge every edge
            return fn(*args)
        return call

    def every_sweep(hs, start, stop, F, opp, vhe, R, D, labels, flags, vn, dirty, *rest_args):
        return sweep(hs, start, stop, F, opp, vhe, R, D, labels, flags, vn,
                     np.ones_like(dirty), *rest_args)

    monkeypatch.setattr(K, "split_marks", everything(split))
    monkeypatch.setattr(K, "collapse_candidates", everything(collapse))
    monkeypatch.setattr(K, "flip_sweep", every_sweep)
    def everywhere(self, bit, what):  # every edge or face, as it is when the phase starts
        verts = np.flatnonzero(self.vhe[: self.nv] >= 0)
        seen = np.zeros(self.nf if what == K.STAR_FACES else 3 * self.nf, dtype=bool)
        return np.sort(K.star(verts, self.F, self.opp, self.vhe, seen, what))

    monkeypatch.setattr(_Remesher, "around", everywhere)
    whole = remesh(rest, d, faces, owner, ev, settings, **kw)
    assert whole.collapses > 50 and whole.flips > 50
    assert (whole.splits, whole.collapses, whole.flips, whole.passes) == (
        local.splits, local.collapses, local.flips, local.passes)
    np.testing.assert_array_equal(whole.faces, local.faces)
    np.testing.assert_array_equal(whole.rest, local.rest)


def _swirled_sphere(max_vertices=None):
    """A sphere under a spherical vortex centred on its surface, strong enough to swirl it
    without bound (its core folds; refinement stops at ``max_vertices`` if given)."""
    from marble_core.tools import Vortex

    rest, faces = icosphere((0, 0, 0), 1.0, 0.15)
    tools = [Vortex((0, 0, 1.0), (0.3, 0.2, 1.0), 0.3, 1.5, 0.3, shape="spherical")]
    be = NumpyBackend()

    def ev(p, o):
        return be.deform(tools, p)

    kw = {} if max_vertices is None else {"max_vertices": max_vertices}
    return (rest, ev(rest, None), faces, np.zeros(len(rest), np.int32), ev,
            RemeshSettings(max_edge=0.08, **kw)), {
                "project": lambda p, o: project_sphere(p, (0, 0, 0), 1.0)}


@pytest.mark.parametrize("case", ["sphere", "open grid", "labels", "swirl", "swirl stopped"])
def test_work_in_bounded_chunks_changes_nothing(monkeypatch, case):
    """The split closure, the sorts of split candidates and long edges, the gathers, the array
    growth, the compaction and the fold test run in chunks with ``cancel`` polled between
    them (at 4M faces single steps held the polls off for 2 s). Chunks of a few entries must
    give the result of the default chunks bit for bit, with more polls."""
    from marble_core import cores
    from marble_core import remesh as RM

    if case.startswith("swirl"):
        args, kw = _swirled_sphere(4000 if case == "swirl stopped" else None)
        kw["local_order"] = case == "swirl stopped"  # its sorts and gathers in chunks too
    else:
        (rest, d, faces, ev, settings), kw = _region_case(case)
        args = (rest, d, faces, np.zeros(len(rest), np.int32), ev, settings)

    def run():
        polls = []
        res = remesh(*args, **kw, cancel=lambda: polls.append(1) and False)
        return res, len(polls)

    ref, ref_polls = run()
    for name, size in [("_CLOSURE_CHUNK", 3), ("_SORT_CHUNK", 37), ("_SORT_DIRECT", 0),
                       ("_NORMAL_CHUNK", 41)]:
        monkeypatch.setattr(RM, name, size)
    monkeypatch.setattr(cores, "_FACE_CHUNK", 29)
    res, polls = run()
    assert polls > 2 * ref_polls
    for field in ("rest", "deformed", "faces", "owner"):
        np.testing.assert_array_equal(getattr(res, field), getattr(ref, field), err_msg=field)
    assert (res.splits, res.collapses, res.flips, res.passes, res.long_edges, res.cores,
            res.tangled, res.stopped_by_max_vertices) == (
        ref.splits, ref.collapses, ref.flips, ref.passes, ref.long_edges, ref.cores,
        ref.tangled, ref.stopped_by_max_vertices)
    # The long-edge count against a plain reference (many where refinement stopped).
    lengths = _edges_len(res.deformed, res.faces)
    assert res.long_edges == int(np.count_nonzero(lengths > args[5].max_edge))
    if case == "swirl stopped":
        assert res.stopped_by_max_vertices and res.long_edges > 100
    if case == "swirl":
        assert cores.folded_faces(res.deformed, res.faces).sum() == cores.folded_faces(
            ref.deformed, ref.faces).sum()


@pytest.mark.parametrize("case", ["weld", "swirl"])
def test_local_order_numbers_the_same_mesh_along_a_morton_curve(case):
    """``local_order`` renumbers the result (vertices along the Morton curve of M', faces by
    their lowest vertex) and changes nothing else: the same vertices and faces as without it,
    up to the renumbering (also where the cores step acted: it runs before)."""
    from marble_core.meshutil import morton_codes as _morton

    if case == "swirl":
        args, kw = _swirled_sphere()
    else:
        rest, deformed, faces, evaluate, project, _ = _twisted_sphere()
        args = (rest, deformed, faces, np.zeros(len(rest), np.int32), evaluate,
                RemeshSettings(max_edge=0.12, min_edge=0.03))
        kw = {"project": project}
    plain = remesh(*args, **kw)
    local = remesh(*args, **kw, local_order=True)
    assert (plain.cores + plain.tangled > 0) == (case == "swirl"), "the cores step acted"
    assert (local.splits, local.collapses, local.flips, local.cores, local.tangled) == (
        plain.splits, plain.collapses, plain.flips, plain.cores, plain.tangled)
    lo = local.deformed.min(axis=0)
    codes = _morton(local.deformed, lo, local.deformed.max(axis=0) - lo)
    assert (np.diff(codes.astype(np.float64)) >= 0).all()
    assert (np.diff(local.faces.min(axis=1)) >= 0).all()
    assert not (np.diff(plain.faces.min(axis=1)) >= 0).all(), "a renumbering happened"
    # The same rows, permuted: match them by their rest points.
    a, b = np.lexsort(plain.rest.T), np.lexsort(local.rest.T)
    np.testing.assert_array_equal(plain.rest[a], local.rest[b])
    np.testing.assert_array_equal(plain.deformed[a], local.deformed[b])
    to_plain = np.empty(len(b), np.int64)
    to_plain[b] = a
    def canonical(f):  # each face from its lowest corner (orientation kept), then sorted
        k = np.argmin(f, axis=1)[:, None]
        f = np.take_along_axis(f, (k + np.arange(3)) % 3, axis=1)
        return f[np.lexsort(f.T[::-1])]
    np.testing.assert_array_equal(canonical(to_plain[local.faces]), canonical(plain.faces))


def test_the_chunked_sort_is_numpys_lexsort():
    """The remesher's sort in passes (a stable LSD radix sort) gives ``np.lexsort``'s order:
    several keys, many ties, keys using all 64 bits."""
    from marble_core.remesh import _sorted_order

    rng = np.random.default_rng(7)
    for n in (1, 5, 1000, 70_000):
        low = rng.permutation(3 * n)[:n].astype(np.uint64)
        high = rng.choice(rng.integers(0, 2**63, max(n // 10, 1), dtype=np.uint64) * 2 + 1, n)
        tied = rng.integers(0, 3, n).astype(np.uint64)
        for keys in ([tied], [low, tied], [tied, high], [low, high, tied]):
            want = np.lexsort(keys)
            np.testing.assert_array_equal(_sorted_order(keys, lambda: None, direct=0), want)
            np.testing.assert_array_equal(_sorted_order(keys, lambda: None), want)


def test_creases_whatever_the_half_edge_order():
    """A 90-degree fold is a feature edge whichever of its faces comes first; a flat pair is
    not; a boundary edge always is."""
    for pts, crease in (([[0.0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, 0, 1]], True),
                        ([[0.0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0.01]], False)):
        rest = np.array(pts)
        for faces in ([[0, 1, 2], [1, 0, 3]], [[1, 0, 3], [0, 1, 2]]):
            f = np.array(faces, dtype=np.int64)
            opp, _, flags = K.build(f, 4)
            shared = [h for h in range(6) if opp[h] >= 0]
            assert len(shared) == 2 and not flags.any()
            assert all(K._is_feature(h, f, opp, rest) == crease for h in shared)
            assert all(K._is_feature(h, f, opp, rest) for h in range(6) if opp[h] < 0)


def test_identity_map_coarsens_fine_mesh():
    rest, faces = icosphere((0, 0, 0), 1.0, 0.05)
    res = remesh(rest, rest, faces, np.zeros(len(rest), np.int32), lambda p, o: p,
                 RemeshSettings(max_edge=0.3, min_edge=0.1),
                 project=lambda p, o: project_sphere(p, (0, 0, 0), 1.0))
    assert res.collapses > 0 and len(res.faces) < len(faces) / 2
    assert mu.is_closed(res.faces) and mu.is_manifold_oriented(res.faces)
    assert mu.euler_characteristic(len(res.rest), res.faces) == 2
    np.testing.assert_allclose(res.deformed, res.rest)


def test_an_affine_stretch_is_refined_without_churn():
    # f stretches every face's edges alike within a small ratio: the longest-edge closure is
    # skipped there, so refinement makes few edges the collapse rounds undo (with the closure
    # everywhere this case collapsed 42% as many edges as it split).
    rest, faces = icosphere((0, 0, 0), 1.0, 0.2)
    stretch = np.array([2.5, 1.0, 0.4])
    res = remesh(rest, rest * stretch, faces, np.zeros(len(rest), np.int32),
                 lambda p, o: p * stretch, RemeshSettings(max_edge=0.1),
                 project=lambda p, o: project_sphere(p, (0, 0, 0), 1.0))
    assert res.converged and _edges_len(res.deformed, res.faces).max() <= 0.1 * (1 + 1e-12)
    assert res.collapses < 0.3 * res.splits
    assert np.mean(_min_angles_deg(res.deformed, res.faces) >= 15) >= 0.95
    assert mu.is_closed(res.faces) and mu.euler_characteristic(len(res.rest), res.faces) == 2


def test_a_shear_is_refined_without_forced_cuts_across_it():
    # Under a shear good triangles of M' are thin ones of M: a longest-edge closure of rest
    # triangles thinner than 25 degrees cut across the shear, and the collapse rounds undid
    # 24.5% as many edges as were split here (17.4% with the closure below 15 degrees).
    rest, faces = icosphere((0, 0, 0), 1.0, 0.2)

    def shear(p):
        q = np.array(p, dtype=np.float64)
        q[:, 0] += 3.0 * q[:, 1]
        return q

    res = remesh(rest, shear(rest), faces, np.zeros(len(rest), np.int32),
                 lambda p, o: shear(p), RemeshSettings(max_edge=0.1),
                 project=lambda p, o: project_sphere(p, (0, 0, 0), 1.0))
    assert res.converged and _edges_len(res.deformed, res.faces).max() <= 0.1 * (1 + 1e-12)
    assert res.collapses < 0.2 * res.splits
    assert np.mean(_min_angles_deg(res.deformed, res.faces) >= 15) >= 0.95
    np.testing.assert_allclose(res.deformed, shear(res.rest), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(res.rest, axis=1), 1.0, atol=1e-12)
    assert mu.is_closed(res.faces) and mu.euler_characteristic(len(res.rest), res.faces) == 2


def test_open_mesh_keeps_boundary():
    # A grid of the unit square, bent by a twist; the boundary must survive.
    rest, d, faces, ev = _open_twisted_grid()
    res = remesh(rest, d, faces, np.zeros(len(rest), np.int32), ev,
                 RemeshSettings(max_edge=0.06, min_edge=0.02))
    assert len(mu.boundary_loops(res.faces)) == 1
    assert mu.is_manifold_oriented(res.faces)
    # Boundary vertices stay on the square's border in rest space.
    loop = mu.boundary_loops(res.faces)[0]
    r = res.rest[loop]
    on = np.isclose(r[:, 0], 0) | np.isclose(r[:, 0], 1) | np.isclose(r[:, 1], 0) | np.isclose(
        r[:, 1], 1)
    assert on.all()
    np.testing.assert_allclose(res.rest[:, 2], 0, atol=1e-12)
    np.testing.assert_allclose(res.deformed, ev(res.rest, None), atol=1e-9)


def test_open_bunny_keeps_boundary_loops():
    from marble_core.mesh_io import read_mesh

    m = read_mesh(OPEN_BUNNY)
    v, f = m.vertices, m.faces
    diag = float(np.linalg.norm(v.max(0) - v.min(0)))
    loops_in = len(mu.boundary_loops(f))
    res = remesh(v, v, f, np.zeros(len(v), np.int32), lambda p, o: p,
                 RemeshSettings(max_edge=0.03 * diag), max_passes=4)
    assert len(mu.boundary_loops(res.faces)) == loops_in
    assert mu.is_manifold_oriented(res.faces, check_vertices=False)


# --------------------------------------------------------------------------- callbacks


def test_progress_and_cancel():
    rest, deformed, faces, evaluate, project, _ = _twisted_sphere()
    seen = []
    remesh(rest, deformed, faces, np.zeros(len(rest), np.int32), evaluate,
           RemeshSettings(max_edge=0.15), project=project,
           progress=lambda fr, msg: seen.append(fr))
    assert seen[-1] == 1.0
    assert all(b >= a for a, b in zip(seen, seen[1:], strict=False))
    calls = []
    with pytest.raises(RemeshCancelled):
        remesh(rest, deformed, faces, np.zeros(len(rest), np.int32), evaluate,
               RemeshSettings(max_edge=0.15), project=project,
               progress=lambda fr, msg: calls.append(fr), cancel=lambda: len(calls) > 0)
    assert len(calls) == 1


@pytest.mark.parametrize("case", ["sphere", "open grid", "labels", "swirl"])
def test_the_helper_thread_changes_nothing(monkeypatch, case):
    """Half of the parallel phases run on a helper thread: the result must be the one of
    running both halves in turn on the calling thread, bit for bit (the halves write
    disjoint entries, so the threads' timing cannot matter)."""
    from marble_core import remesh as RM

    if case == "swirl":
        args, kw = _swirled_sphere()
    else:
        (rest, d, faces, ev, settings), kw = _region_case(case)
        args = (rest, d, faces, np.zeros(len(rest), np.int32), ev, settings)
    monkeypatch.setattr(RM, "_THREAD_MIN", 1)  # the helper even on these small meshes
    handed = []
    helper = threads._helper
    monkeypatch.setattr(threads, "_helper", lambda: handed.append(1) or helper())
    monkeypatch.setattr(threads, "THREADS", False)
    alone = remesh(*args, **kw)
    assert not handed
    monkeypatch.setattr(threads, "THREADS", True)
    for _ in range(2):
        both = remesh(*args, **kw)
        assert len(handed) > 20
        for field in ("rest", "deformed", "faces", "owner"):
            np.testing.assert_array_equal(getattr(both, field), getattr(alone, field))
        assert (both.splits, both.collapses, both.flips, both.passes, both.cores) == (
            alone.splits, alone.collapses, alone.flips, alone.passes, alone.cores)
    assert alone.collapses > 20 and alone.flips > 20


@pytest.mark.parametrize("where", ["here", "helper"])
def test_a_cancel_stops_the_helper_before_it_is_raised(where):
    """A cancel seen here (or while waiting for the helper) stops the helper's half at its
    next poll, and is raised only once the helper has let go of the arrays."""

    rest, deformed, faces, evaluate, project, _ = _twisted_sphere()
    stop = [False]
    state = _Remesher(rest, deformed, faces, np.zeros(len(rest), np.int32), evaluate,
                      RemeshSettings(max_edge=0.15), project, None, lambda: stop[0], 4)
    events = []

    def first(poll):
        if where == "here":
            stop[0] = True
            poll()
        return "first"

    def second(poll):
        try:
            for i in range(10**9):
                if where == "helper" and i == 1000:
                    stop[0] = True  # seen by the calling thread while it waits
                poll()
        finally:
            events.append("helper let go")

    assert threads.THREADS
    with pytest.raises(RemeshCancelled):
        state.both(first, second, work=10**6)
    assert events == ["helper let go"]


def test_the_first_refinement_is_handed_over_before_the_clean_up():
    """``refined`` gets the mesh refined so far twice: after the first split round that
    splits a tenth of the input's vertices, and after the first split phase. Each is closed,
    manifold and f-consistent; the second has every edge within max_edge; the clean-up after
    them still changes the mesh, and the final result is the one a remesh without the callback
    returns."""
    rest, deformed, faces, evaluate, project, tools = _twisted_sphere()
    settings = RemeshSettings(max_edge=0.12, min_edge=0.03)
    owner = np.zeros(len(rest), np.int32)
    seen, progress = [], []
    res = remesh(rest, deformed, faces, owner, evaluate, settings, project=project,
                 progress=lambda fr, msg: progress.append(msg),
                 refined=lambda r: seen.append((r, len(progress))))
    assert len(seen) == 2
    (early, at_early), (first, at) = seen
    assert 0 < at_early < at < len(progress), "handed over while the remesh runs"
    assert progress[at_early - 1].startswith("split "), "after a split round"
    assert 0.1 * len(rest) <= early.splits < first.splits == res.splits
    for r in (early, first):
        assert mu.is_closed(r.faces) and mu.is_manifold_oriented(r.faces)
        assert mu.euler_characteristic(len(r.rest), r.faces) == 2
        np.testing.assert_allclose(r.deformed, NumpyBackend().deform(tools, r.rest), atol=1e-9)
        assert not r.converged and r.collapses == 0
    assert _edges_len(early.deformed, early.faces).max() > settings.max_edge, "not done yet"
    assert _edges_len(first.deformed, first.faces).max() <= settings.max_edge * (1 + 1e-12)
    assert res.collapses > 0 and len(res.faces) != len(first.faces), "cleaned up after it"
    plain = remesh(rest, deformed, faces, owner, evaluate, settings, project=project)
    np.testing.assert_array_equal(plain.faces, res.faces)
    np.testing.assert_array_equal(plain.rest, res.rest)
    # Nothing to split: no hand-over (a coarsening only).
    fine, ffaces = icosphere((0, 0, 0), 1.0, 0.05)
    again = []
    remesh(fine, fine, ffaces, np.zeros(len(fine), np.int32), lambda p, o: p,
           RemeshSettings(max_edge=0.3), project=lambda p, o: project_sphere(p, (0, 0, 0), 1.0),
           refined=again.append)
    assert again == []


def test_max_vertices_stops_refinement():
    rest, deformed, faces, evaluate, project, _ = _twisted_sphere()
    handed = []
    res = remesh(rest, deformed, faces, np.zeros(len(rest), np.int32), evaluate,
                 RemeshSettings(max_edge=0.03, max_vertices=len(rest) + 500), project=project,
                 refined=handed.append)
    assert res.stopped_by_max_vertices and not res.converged
    assert handed == [], "no refinement where the result follows at once"
    assert len(res.rest) <= len(rest) + 500
    assert mu.is_closed(res.faces) and mu.is_manifold_oriented(res.faces)


# --------------------------------------------------------------------------- demo sessions


def test_colour_boundaries_are_refined_down_to_min_edge():
    # Stripes across a twisted sphere: edges joining two colours end at most 2 * min_edge
    # long (within the edge bound elsewhere), and the colour of every vertex is its rest one.
    from types import SimpleNamespace

    from marble_core.pattern import pattern_index
    from marble_core.scene_remesh import pattern_label

    rest, d, faces, evaluate, project, _ = _twisted_sphere()
    stripes = SimpleNamespace(kind="stripes", axis=(1.0, 0.3, 0.0), center=(0, 0, 0),
                              period=0.25, colors=["#000000", "#ffffff"])
    settings = RemeshSettings(max_edge=0.2, min_edge=0.02)
    owner = np.zeros(len(rest), np.int32)
    plain = remesh(rest, d, faces, owner, evaluate, settings, project=project)
    res = remesh(rest, d, faces, owner, evaluate, settings, project=project,
                 label=pattern_label([stripes]))
    assert res.converged
    e, _ = mu.unique_edges(res.faces)
    k = pattern_index(stripes, res.rest)
    cross = k[e[:, 0]] != k[e[:, 1]]
    length = np.linalg.norm(res.deformed[e[:, 0]] - res.deformed[e[:, 1]], axis=1)
    assert cross.sum() > 100
    assert length[cross].max() <= 2 * settings.min_edge * (1 + 1e-9)
    e0, _ = mu.unique_edges(plain.faces)
    k0 = pattern_index(stripes, plain.rest)
    cross0 = k0[e0[:, 0]] != k0[e0[:, 1]]
    length0 = np.linalg.norm(plain.deformed[e0[:, 0]] - plain.deformed[e0[:, 1]], axis=1)
    assert length0[cross0].max() > 4 * settings.min_edge  # without labels: not resolved
    assert mu.is_closed(res.faces) and mu.is_manifold_oriented(res.faces)
    np.testing.assert_allclose(res.deformed, evaluate(res.rest, None), atol=1e-12)


def test_curvature_weighted_lengths_refine_where_the_surface_bends():
    # A sphere stretched into a cigar: its tips bend much more than its waist.
    rest, faces = icosphere((0, 0, 0), 1.0, 0.3)
    stretch = np.array([1.0, 1.0, 3.0])

    def run(weighted):
        return remesh(rest, rest * stretch, faces, np.zeros(len(rest), np.int32),
                      lambda p, o: p * stretch,
                      RemeshSettings(max_edge=0.3, max_angle=60, curvature_weighted=weighted),
                      project=lambda p, o: project_sphere(p, (0, 0, 0), 1.0))

    def tip_share(res):
        return np.mean(np.abs(res.deformed[:, 2]) > 2.5)  # vertices near the tips

    plain, weighted = run(False), run(True)
    assert plain.converged and weighted.converged
    assert tip_share(weighted) > 1.5 * tip_share(plain)
    assert _edges_len(weighted.deformed, weighted.faces).max() <= 0.3 * (1 + 1e-12)
    np.testing.assert_allclose(weighted.deformed, weighted.rest * stretch)


def test_the_session_and_the_remesher_apply_the_same_setting_rules() -> None:
    """One rule each (marble_core.remesh_rules): the schema and RemeshSettings accept and
    refuse the same max_vertices and min_edge."""
    from marble_core.remesh_rules import MIN_REMESH_VERTICES
    from marble_core.session import Remesh

    def accepts(make: Callable[..., object], **settings: float) -> bool:
        try:
            make(max_edge=0.1, **settings)
        except ValueError:  # SessionError is one
            return False
        return True

    for n in (MIN_REMESH_VERTICES - 1, MIN_REMESH_VERTICES):
        session_ok = accepts(Remesh, max_vertices=n)
        remesher_ok = accepts(RemeshSettings, max_vertices=n)
        assert session_ok == remesher_ok == (n >= MIN_REMESH_VERTICES), n
    for min_edge in (0.049, 0.05):
        session_ok = accepts(Remesh, min_edge=min_edge)
        remesher_ok = accepts(RemeshSettings, min_edge=min_edge)
        assert session_ok == remesher_ok == (min_edge < 0.05), min_edge


def test_new_points_are_evaluated_in_the_callbacks_batches():
    # A callback that says a point is costly (a long history) gets smaller calls, so cancel
    # is polled between them; the result is the same mesh.
    rest, deformed, faces, evaluate, project, _ = _twisted_sphere()
    settings = RemeshSettings(max_edge=0.1)
    sizes: list[int] = []

    def small(p, o):
        sizes.append(len(p))
        return evaluate(p, o)

    small.batch = 300
    got = remesh(rest, deformed, faces, np.zeros(len(rest), np.int32), small, settings,
                 project=project)
    want = remesh(rest, deformed, faces, np.zeros(len(rest), np.int32), evaluate, settings,
                  project=project)
    assert max(sizes) == 300 and len(sizes) > 3
    np.testing.assert_array_equal(got.faces, want.faces)
    np.testing.assert_array_equal(got.deformed, want.deformed)


def test_a_long_history_asks_for_smaller_batches():
    from marble_core.scene_remesh import evaluate_callback
    from marble_core.tools import Line

    line = Line(point=(0, 0, 0), direction=(1, 0, 0), alpha=0.1, lam=0.2)
    assert evaluate_callback([line] * 14, np.zeros(1, np.int32)).batch >= 16_384
    long = evaluate_callback([line] * 5000, np.zeros(1, np.int32))
    assert 256 <= long.batch <= 2000


def _helicoid_strip(n=21, m=9, spacing=0.05, rate=8.0):
    """A planar grid of the (x, z) strip, short edges at rest, and f twisting it about the x
    axis by ``rate`` radians a unit (a helicoid: its rulings stay straight, its normals turn
    along them)."""
    x, z = np.meshgrid(np.arange(n) * spacing, (np.arange(m) - m // 2) * spacing, indexing="ij")
    rest = np.stack([x.ravel(), np.zeros(n * m), z.ravel()], 1)
    idx = np.arange(n * m).reshape(n, m)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, c, b], 1), np.stack([a, d, c], 1)])

    def f(p, o=None):
        t = rate * p[:, 0]
        return np.stack([p[:, 0], -p[:, 2] * np.sin(t), p[:, 2] * np.cos(t)], 1)

    return rest, f(rest), faces, f


def _bent_edges_left(res, f, settings):
    """Edges of ``res`` longer than ``2 * min_edge`` in M' whose end normals differ by more
    than ``max_angle``: (their rest lengths, f's midpoint's distance from the chord / chord)."""
    e = mu.unique_edges(res.faces)[0]
    vn = mu.vertex_normals(res.deformed, res.faces)
    a, b = e[:, 0], e[:, 1]
    chord = res.deformed[b] - res.deformed[a]
    length = np.linalg.norm(chord, axis=1)
    bent = ((length > 2 * settings.min_edge)
            & ((vn[a] * vn[b]).sum(1) < math.cos(math.radians(settings.max_angle))))
    mid = f(0.5 * (res.rest[a] + res.rest[b]))
    off = np.linalg.norm(mid - 0.5 * (res.deformed[a] + res.deformed[b]), axis=1)
    return (np.linalg.norm(res.rest[b] - res.rest[a], axis=1)[bent], (off / length)[bent])


def test_normal_splits_of_short_rest_edges_need_a_bend_of_f(monkeypatch):
    """A split owed to the vertex normals alone, of an edge short at rest (below max_edge /
    16), is made only where f bends across it: on a helicoid the rulings stay straight while
    the normals turn along them. Every bent edge the remesher leaves is such an edge, flat in
    f (an independent check with the exact map); without the rule it splits them all."""
    import marble_core.remesh as RM

    rest, d, faces, f = _helicoid_strip()
    settings = RemeshSettings(max_edge=1.0, min_edge=0.01)
    owner = np.zeros(len(rest), np.int32)
    res = remesh(rest, d, faces, owner, f, settings)
    assert res.converged
    rest_len, off = _bent_edges_left(res, f, settings)
    assert rest_len.size > 0  # the rule left some
    assert (rest_len < settings.max_edge / 16).all()
    # A third of the sagitta / chord of a circular arc whose end normals differ by max_angle.
    tol = math.tan(math.radians(settings.max_angle) / 4) / 2 / 3
    assert (off < tol * (1 + 1e-9)).all()
    # The points the test made for the edges it kept are the ones their splits use: the
    # same mesh, bit for bit, as evaluating them again.
    monkeypatch.setattr(_Remesher, "known_points",
                        lambda self, ea, eb, eh, known: self.new_points(ea, eb))
    again = remesh(rest, d, faces, owner, f, settings)
    for name in ("rest", "deformed", "faces"):
        np.testing.assert_array_equal(getattr(again, name), getattr(res, name))
    # Without it every such edge is split (down to 2 * min_edge), at the cost of more points.
    monkeypatch.setattr(RM, "_FLAT_REST", 0.0)
    every = remesh(rest, d, faces, owner, f, settings)
    assert every.converged
    assert _bent_edges_left(every, f, settings)[0].size == 0
    assert every.splits > res.splits
