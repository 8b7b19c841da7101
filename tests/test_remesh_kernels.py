"""The compiled half-edge core (marble_core.remesh_kernels): its tables stay consistent.

After every phase of the remesher the twin table, the leaving half-edge of each vertex and the
faces must describe the same closed (or bounded) oriented manifold, checked here against
independent numpy references (meshutil's edge counts, orientation and Euler characteristic).
"""

from __future__ import annotations

import numpy as np
import pytest

from marble_core import meshutil as mu
from marble_core import remesh_kernels as K
from marble_core.evaluate import NumpyBackend
from marble_core.primitives import icosphere, project_sphere
from marble_core.remesh import RemeshSettings, _Remesher
from marble_core.tools import Line, Vortex


def _check_tables(state: _Remesher) -> None:
    F, opp, vhe = state.F[: state.nf], state.opp[: 3 * state.nf], state.vhe[: state.nv]
    live = F[:, 0] >= 0
    h = np.flatnonzero(np.repeat(live, 3))
    org = F.ravel()[h]
    dst = F[h // 3, (h % 3 + 1) % 3]
    t = opp[h]
    inner = t >= 0
    # Twins are symmetric and run the other way.
    np.testing.assert_array_equal(opp[t[inner]], h[inner])
    np.testing.assert_array_equal(F.ravel()[t[inner]], dst[inner])
    ti = t[inner]
    np.testing.assert_array_equal(F[ti // 3, (ti % 3 + 1) % 3], org[inner])
    assert (F[t[inner] // 3, 0] >= 0).all()
    # Every used vertex leaves by a live half-edge of its own; unused ones have none.
    used = np.zeros(state.nv, dtype=bool)
    used[F[live].ravel()] = True
    assert (vhe[~used] == -1).all()
    hv = vhe[used]
    assert (F[hv // 3, 0] >= 0).all()
    np.testing.assert_array_equal(F.ravel()[hv], np.flatnonzero(used))
    # Each vertex's fan walk reaches all of its faces (a manifold vertex).
    count = np.bincount(F[live].ravel(), minlength=state.nv)
    buf = np.empty(512, np.int64)
    for v in np.flatnonzero(used)[:: max(1, used.sum() // 400)]:  # a spread sample
        n, _ = K._fan(v, state.F, state.opp, state.vhe, buf)
        assert n == count[v]


def _sphere_state(tools, max_edge=0.1):
    rest, faces = icosphere((0, 0, 0), 1.0, 0.25)
    be = NumpyBackend()

    def evaluate(p, o):
        return be.deform(tools, p)

    return _Remesher(rest, evaluate(rest, None), faces, np.zeros(len(rest), np.int32), evaluate,
                     RemeshSettings(max_edge=max_edge), lambda p, o: project_sphere(p, (0, 0, 0),
                                                                                    1.0),
                     None, None, 10)


@pytest.mark.parametrize("tools", [
    [Line((0, 0, 0), (1, 0, 0), 0.8, 0.3)],
    [Vortex((0.1, 0, 0), (0.3, 0, 1), 0.5, 0.3, 0.5, shape="cylindrical")],
], ids=["line", "vortex"])
def test_tables_stay_consistent_through_every_phase(tools):
    state = _sphere_state(tools)
    _check_tables(state)
    for _ in range(3):
        state.split_phase(0.0, 0.0)
        _check_tables(state)
        state.collapse_pass()
        _check_tables(state)
        state.flip_phase()
        _check_tables(state)
    rest, deformed, faces, _ = state.live()
    assert state.splits > 100 and state.collapses > 10 and state.flips > 10
    assert mu.is_closed(faces) and mu.is_manifold_oriented(faces)
    assert mu.euler_characteristic(len(rest), faces) == 2
    np.testing.assert_allclose(deformed, NumpyBackend().deform(tools, rest), atol=1e-12)


def test_non_manifold_vertices_are_pinned_and_kept():
    # Two tetrahedra sharing one vertex (0): its faces form two fans.
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1],
                  [-1, 0, 0], [0, -1, 0], [0, 0, -1]], float)
    tet = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    other = np.array([[0, 5, 4], [0, 4, 6], [0, 6, 5], [4, 5, 6]])
    faces = np.concatenate([tet, np.where(other == 0, 0, other)])
    opp, vhe, flags = K.build(faces, len(v))
    F = faces.astype(np.int64)
    K.pin_nonmanifold(F, len(F), opp, vhe, len(v), flags)
    assert flags[0] & K.PINNED and not (flags[1:] & K.PINNED).any()
    # Twins are still found for every edge (each edge has exactly two faces).
    assert (opp >= 0).all()


def test_inconsistent_orientation_becomes_a_boundary_and_pins():
    faces = np.array([[0, 1, 2], [0, 1, 3]], dtype=np.int64)  # both run 0 -> 1
    opp, _, flags = K.build(faces, 4)
    assert (opp == -1).all()
    assert flags[0] & K.PINNED and flags[1] & K.PINNED and not flags[2] and not flags[3]


def _build_reference(F: np.ndarray, nv: int):
    """The twin table by sorting (the remesher's numpy code before it was compiled)."""
    F = np.asarray(F, dtype=np.int64)
    nh = 3 * len(F)
    a, b = F.ravel(), F[:, [1, 2, 0]].ravel()
    n = np.int64(max(nv, 1))
    key = a * n + b
    order = np.argsort(key, kind="stable")
    sk = key[order]
    flags = np.zeros(nv, np.int8)
    dup = np.zeros(nh, dtype=bool)
    same = sk[1:] == sk[:-1]
    dup[order[1:][same]] = True
    dup[order[:-1][same]] = True
    rkey = b * n + a
    pos = np.minimum(np.searchsorted(sk, rkey), nh - 1)
    found = sk[pos] == rkey
    opp = np.where(found, order[pos], -1).astype(np.int64)
    bad = dup | (found & dup[np.maximum(opp, 0)])
    opp[bad] = -1
    sym = opp >= 0
    back = np.full(nh, -1, np.int64)
    back[sym] = opp[opp[sym]]
    lost = sym & (back != np.arange(nh))
    opp[lost] = -1
    bad |= lost
    flags[a[bad]] |= K.PINNED
    flags[b[bad]] |= K.PINNED
    vhe = np.full(nv, -1, np.int64)
    vhe[a] = np.arange(nh, dtype=np.int64)
    return opp, vhe, flags


@pytest.mark.parametrize("case", ["sphere", "open", "nonmanifold", "flipped", "random"])
def test_the_twin_table_is_the_sorting_reference(case):
    """The compiled, linear-time table equals the one found by sorting the half-edge keys, on
    closed and open meshes, a vertex shared by two fans, faces turned the wrong way, an edge of
    three faces and random faces with repeated and degenerate edges."""
    rest, faces = icosphere((0, 0, 0), 1.0, 0.2)
    rng = np.random.default_rng(11)
    nv = len(rest)
    if case == "open":
        faces = faces[rest[faces].mean(axis=1)[:, 2] < 0.4]
    elif case == "nonmanifold":
        faces = np.concatenate([faces, faces[:3, ::-1] + 0, [[0, 1, nv]]])
        nv += 1
    elif case == "flipped":
        pick = rng.random(len(faces)) < 0.05
        faces = np.where(pick[:, None], faces[:, ::-1], faces)
    elif case == "random":
        nv = 30
        faces = rng.integers(0, nv, (400, 3))
    got = K.build(faces, nv)
    want = _build_reference(faces, nv)
    for g, w, name in zip(got, want, ("opp", "vhe", "flags"), strict=True):
        np.testing.assert_array_equal(g, w, err_msg=name)
    assert case in ("sphere", "open") or (got[2] & K.PINNED).any()


@pytest.mark.parametrize("open_mesh", [False, True])
def test_the_star_of_vertices_is_their_edges_and_faces(open_mesh):
    """Collapse candidates come from the edges around touched vertices: each edge with an end
    among them exactly once, as its canonical half-edge, on closed and open meshes."""
    rest, faces = icosphere((0, 0, 0), 1.0, 0.3)
    if open_mesh:
        faces = faces[rest[faces].mean(axis=1)[:, 2] < 0.3]
    opp, vhe, _ = K.build(faces.astype(np.int64), len(rest))
    rng = np.random.default_rng(3)
    verts = np.unique(faces[rng.integers(0, len(faces), 40)].ravel())
    seen = np.zeros(3 * len(faces), dtype=bool)
    got = K.star(verts, faces.astype(np.int64), opp, vhe, seen, K.STAR_EDGES)
    # Reference: every half-edge h = 3f + k runs faces[f, k] -> faces[f, (k + 1) % 3].
    h = np.arange(3 * len(faces))
    a, b = faces.ravel(), faces[:, [1, 2, 0]].ravel()
    canonical = np.where(opp >= 0, np.minimum(h, opp), h) == h
    want = h[canonical & (np.isin(a, verts) | np.isin(b, verts))]
    assert len(got) == len(np.unique(got))
    np.testing.assert_array_equal(np.sort(got), want)
    assert seen[got].all() and seen.sum() == len(got)
    if open_mesh:
        assert (opp[got] < 0).any()  # boundary edges are among them
    seen_f = np.zeros(len(faces), dtype=bool)
    got_f = K.star(verts, faces.astype(np.int64), opp, vhe, seen_f, K.STAR_FACES)
    np.testing.assert_array_equal(np.sort(got_f),
                                  np.flatnonzero(np.isin(faces, verts).any(axis=1)))
    links = K.star(verts, faces.astype(np.int64), opp, vhe,
                   np.zeros(3 * len(faces), dtype=bool), K.STAR_LINKS)
    around = np.isin(faces, verts).any(axis=1)  # opposite edges too: every edge of a star face
    want_links = h[canonical & (around[h // 3] | around[np.where(opp >= 0, opp, h) // 3])]
    np.testing.assert_array_equal(np.sort(links), want_links)


def test_the_compile_table_is_every_kernel_as_the_remesher_calls_it():
    """Each kernel was called (by the session's warm-up remesh) with exactly the argument types
    of ``SIGNATURES``: a call with other types would compile a second copy at its first use,
    and a kernel missing from the table would not be compiled ahead."""
    import numba
    from numba.core.sigutils import normalize_signature

    from marble_core.remesh import warm_up

    warm_up()
    called = {name for name in dir(K)
              if isinstance(getattr(K, name), numba.core.registry.CPUDispatcher)
              and getattr(K, name).signatures and not name.startswith("_")}
    assert called == set(K.SIGNATURES)
    for name, sig in K.SIGNATURES.items():
        args, _ = normalize_signature(sig)
        assert getattr(K, name).signatures == [tuple(args)], name
    assert set(K.HELPER_KERNELS) < set(K.SIGNATURES)


def test_a_kernel_compiled_ahead_is_loaded_from_the_cache_by_a_later_call(tmp_path):
    """What ``compile_kernels`` writes into numba's cache is what a call in another process
    looks up (numba keys its cache by the signature object it was given)."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    ahead = ("from marble_core import remesh_kernels as K; "
             "print(K.cache_is_cold()); K.compile_kernels(['simple_polygon'])")
    later = ("import numpy as np\n"
             "from numba.core import event\n"
             "seen = []\n"
             "class Listen(event.Listener):\n"
             "    def on_start(self, e): seen.append(e.data['dispatcher'].py_func.__name__)\n"
             "    def on_end(self, e): pass\n"
             "event.register('numba:compile', Listen())\n"
             "from marble_core import remesh_kernels as K\n"
             "print(K.simple_polygon(np.array([[0.0, 0], [1, 0], [1, 1], [0, 1]])))\n"
             "print('simple_polygon' in seen)\n")
    first = subprocess.run([sys.executable, "-c", ahead], env=env, capture_output=True,
                           text=True, timeout=300, check=True)
    assert first.stdout.split() == ["True"]  # nothing compiled in this cache yet
    second = subprocess.run([sys.executable, "-c", later], env=env, capture_output=True,
                            text=True, timeout=300, check=True)
    assert second.stdout.split() == ["True", "False"]  # the right answer, and no compile


def _snapshot(state: _Remesher) -> dict[str, np.ndarray]:
    names = ("F", "opp", "vhe", "R", "D", "labels", "gen", "weight", "vn", "touched")
    return {n: getattr(state, n).copy() for n in names}


def _changed_rows(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    diff = before != after
    return np.flatnonzero(diff.reshape(len(diff), -1).any(axis=1))


@pytest.mark.parametrize("edit", ["collapse", "flip"])
def test_an_edit_of_one_part_touches_only_that_part(edit):
    """The remesher collapses and flips in two parts of the mesh at once, one a thread. With
    ``which`` 0 a kernel must write only vertices of part 0 and faces whose corners are all
    of part 0 (a flip also the twins along its quad's sides, both ends of part 0), and defer
    what it may not make: so two threads never write what the other reads."""
    state = _sphere_state([Vortex((0.1, 0, 0), (0.3, 0, 1), 0.5, 0.3, 0.5,
                                  shape="cylindrical")], max_edge=0.08)
    if edit == "flip":  # splits without their flips: many edges to flip
        state.flip_phase = lambda sweeps=0: 0
    state.split_phase(0.0, 0.0)
    vars(state).pop("flip_phase", None)
    state.split_parts(np.arange(state.nv))
    part = state.part[: state.nv]
    assert 0.3 < part.mean() < 0.7
    vn = state.normals()
    state.touched[:] = K.ALL
    s = state.s
    before = _snapshot(state)
    if edit == "collapse":
        hs = np.arange(3 * state.nf, dtype=np.int64)
        cls = np.full(state.nv, -1, np.int8)
        ea, eb, el, em = K.collapse_candidates(
            hs, 0, hs.size, state.F, state.opp, state.vhe, state.R, state.D, state.flags,
            state.weight, vn, cls, s.min_edge, s.max_edge, state.cos_min, state.touched)
        order = np.argsort(el, kind="stable")
        ea, eb, em = ea[order], eb[order], em[order]
        mr, md, ml = state.new_points(ea, eb)
        before = _snapshot(state)
        deferred = np.empty(ea.size, np.int64)
        done, nd = K.apply_collapses(
            ea, eb, em, mr, md, ml, 0, ea.size, state.F, state.opp, state.vhe, state.R,
            state.D, state.labels, state.gen, state.flags, state.weight, vn,
            np.zeros(state.nv, dtype=bool), s.min_edge, s.max_edge, state.cos_min,
            state.cos_max, state.touched, state.part, 0, deferred)
        outside = (part[ea] == 1) | (part[eb] == 1)
    else:
        hs = np.arange(3 * state.nf, dtype=np.int64)
        deferred = np.empty(hs.size, np.int64)
        done, nd = K.flip_sweep(
            hs, 0, hs.size, state.F, state.opp, state.vhe, state.R, state.D, state.labels,
            state.flags, vn, np.ones(state.nv, dtype=bool), state.touched, s.max_edge,
            s.min_edge, state.cos_max, state.part, 0, deferred)
        outside = part[state.F.reshape(-1)[np.maximum(hs, 0)]] == 1
    assert done > 20 and nd > 0 and outside.sum() > 20
    after = _snapshot(state)
    for name in ("vhe", "R", "D", "labels", "gen", "weight", "vn", "touched"):
        rows = _changed_rows(before[name][: state.nv], after[name][: state.nv])
        assert (part[rows] == 0).all(), name
    assert _changed_rows(before["vhe"], after["vhe"]).size > 0
    faces = _changed_rows(before["F"], after["F"])
    assert faces.size > 0
    for F in (before["F"], after["F"]):
        corners = F[faces]
        alive = corners[:, 0] >= 0
        assert (part[corners[alive]] == 0).all()
    # Twins: for a collapse in faces all of part 0, for a flip along edges of part 0.
    h = np.flatnonzero(before["opp"] != after["opp"])
    for F in (before["F"], after["F"]):
        org, dst = F.reshape(-1)[h], F[h // 3, (h % 3 + 1) % 3]
        alive = org >= 0
        assert (part[org[alive]] == 0).all() and (part[dst[alive]] == 0).all()
        if edit == "collapse":
            rows = F[h // 3][alive]
            assert (part[rows] == 0).all()
    # What was deferred was not made: a second call anywhere may make it.
    assert (deferred[:nd] >= 0).all() and np.unique(deferred[:nd]).size == nd
