"""Tests for marble_core.meshutil against hand-built meshes with known measures."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from marble_core import meshutil as mu

# --------------------------------------------------------------------------- reference meshes


def unit_cube() -> tuple[np.ndarray, np.ndarray]:
    """Unit cube [0,1]^3, 8 vertices, 12 outward triangles."""
    v = np.array(
        [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
        dtype=float,
    )
    quads = [
        [0, 3, 2, 1],  # z = 0, normal -z
        [4, 5, 6, 7],  # z = 1, normal +z
        [0, 1, 5, 4],  # y = 0, normal -y
        [2, 3, 7, 6],  # y = 1, normal +y
        [1, 2, 6, 5],  # x = 1, normal +x
        [0, 4, 7, 3],  # x = 0, normal -x
    ]
    f = np.array([[q[0], q[1], q[2]] for q in quads] + [[q[0], q[2], q[3]] for q in quads])
    return v, f


def tetrahedron() -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return v, f


def icosahedron() -> tuple[np.ndarray, np.ndarray]:
    """Regular icosahedron with edge length 2; faces from scipy's convex hull, outward."""
    from scipy.spatial import ConvexHull

    p = (1 + math.sqrt(5)) / 2
    v = []
    for a in (-1, 1):
        for b in (-p, p):
            v += [[0, a, b], [a, b, 0], [b, 0, a]]
    v = np.array(v, dtype=float)
    f = ConvexHull(v).simplices.copy()
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    inward = np.einsum("ij,ij->i", n, v[f].mean(axis=1)) < 0
    f[inward] = f[inward][:, [0, 2, 1]]
    return v, f


def grid(n: int) -> tuple[np.ndarray, np.ndarray]:
    """n x n square grid of the unit square in the z=0 plane, 2 n^2 triangles, normal +z."""
    ij = np.stack(np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij"), -1)
    v = np.c_[ij.reshape(-1, 2) / n, np.zeros((n + 1) ** 2)]

    def idx(i: np.ndarray, j: np.ndarray) -> np.ndarray:
        return i * (n + 1) + j

    i, j = (a.ravel() for a in np.meshgrid(np.arange(n), np.arange(n), indexing="ij"))
    f = np.r_[
        np.c_[idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)],
        np.c_[idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)],
    ]
    return v, f


def cube_grids(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Six separate n x n grids covering the cube [-1,1]^3 (unwelded), outward faces."""
    gv, gf = grid(n)
    uv = gv[:, :2] * 2 - 1
    vs, fs = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            p = np.zeros((uv.shape[0], 3))
            others = [k for k in range(3) if k != axis]
            p[:, axis] = sign
            p[:, others[0]] = uv[:, 0]
            p[:, others[1]] = uv[:, 1]
            f = gf.copy()
            n_ = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
            if np.einsum("ij,ij->", n_, p[f].mean(axis=1)) < 0:
                f = f[:, [0, 2, 1]]
            fs.append(f + sum(len(x) for x in vs))
            vs.append(p)
    return np.concatenate(vs), np.concatenate(fs)


# --------------------------------------------------------------------------- measures


def test_cube_measures() -> None:
    v, f = unit_cube()
    assert mu.signed_volume(v, f) == pytest.approx(1.0, abs=1e-12)
    assert mu.surface_area(v, f) == pytest.approx(6.0, abs=1e-12)
    assert mu.is_closed(f)
    assert mu.is_manifold_oriented(f)
    assert mu.euler_characteristic(len(v), f) == 2
    assert mu.boundary_loops(f) == []
    # flipped orientation flips the sign
    assert mu.signed_volume(v, f[:, ::-1]) == pytest.approx(-1.0, abs=1e-12)


def test_volume_in_chunks_is_the_analytic_one_centred_or_not() -> None:
    # More faces than one chunk of the sum: an icosphere's volume, against the analytic
    # volume of its polyhedron (tetrahedra from the centre, each face's own).
    from marble_core.primitives import icosphere

    v, f = icosphere((0.3, -0.2, 0.1), 1.0, 0.02)
    assert len(f) > 2 * mu._VOLUME_CHUNK
    p = v[f] - np.array([0.3, -0.2, 0.1])
    exact = float(np.sum(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])))) / 6
    assert mu.signed_volume(v, f) == pytest.approx(exact, rel=1e-12)
    assert mu.signed_volume(v, f, centred=False) == pytest.approx(exact, rel=1e-12)
    assert mu.signed_volume(v, f[: len(f) // 2]) != pytest.approx(exact, rel=0.1)


def test_cube_volume_translation_invariant_far_from_origin() -> None:
    v, f = unit_cube()
    assert mu.signed_volume(v + 1e7, f) == pytest.approx(1.0, rel=1e-9)


def test_tetrahedron_measures() -> None:
    v, f = tetrahedron()
    assert mu.signed_volume(v, f) == pytest.approx(1 / 6, abs=1e-14)
    assert mu.surface_area(v, f) == pytest.approx(1.5 + math.sqrt(3) / 2, abs=1e-14)
    assert mu.is_closed(f)
    assert mu.euler_characteristic(4, f) == 2
    edges, counts = mu.edge_face_counts(f)
    assert edges.shape == (6, 2)
    assert np.all(counts == 2)


def test_icosahedron_measures() -> None:
    v, f = icosahedron()
    a = 2.0
    assert f.shape == (20, 3)
    assert mu.signed_volume(v, f) == pytest.approx(5 * (3 + math.sqrt(5)) / 12 * a**3, rel=1e-12)
    assert mu.surface_area(v, f) == pytest.approx(5 * math.sqrt(3) * a**2, rel=1e-12)
    edges, face_edge = mu.unique_edges(f)
    assert edges.shape == (30, 2)
    lengths = np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1)
    np.testing.assert_allclose(lengths, a, rtol=1e-12)
    assert mu.euler_characteristic(len(v), f) == 2
    assert mu.is_manifold_oriented(f)


@settings(max_examples=25, deadline=None)
@given(
    scale=st.floats(0.01, 100.0),
    shift=st.tuples(*[st.floats(-1e3, 1e3)] * 3),
)
def test_volume_and_area_scale(scale: float, shift: tuple[float, float, float]) -> None:
    v, f = icosahedron()
    w = v * scale + np.array(shift)
    assert mu.signed_volume(w, f) == pytest.approx(mu.signed_volume(v, f) * scale**3, rel=1e-9)
    assert mu.surface_area(w, f) == pytest.approx(mu.surface_area(v, f) * scale**2, rel=1e-9)


# --------------------------------------------------------------------------- topology


def test_unique_edges_face_edge_mapping() -> None:
    v, f = unit_cube()
    edges, face_edge = mu.unique_edges(f)
    assert edges.shape == (18, 2)  # 12 cube edges + 6 face diagonals
    assert np.all(edges[:, 0] < edges[:, 1])
    keys = edges[:, 0] * 100 + edges[:, 1]
    assert np.all(np.diff(keys) > 0)  # sorted and unique
    for k, (a, b) in enumerate([(0, 1), (1, 2), (2, 0)]):
        expect = np.sort(f[:, [a, b]], axis=1)
        np.testing.assert_array_equal(edges[face_edge[:, k]], expect)


def test_grid_boundary_loop() -> None:
    n = 5
    v, f = grid(n)
    assert not mu.is_closed(f)
    assert mu.euler_characteristic(len(v), f) == 1
    loops = mu.boundary_loops(f)
    assert len(loops) == 1
    loop = loops[0]
    assert len(loop) == 4 * n
    assert len(np.unique(loop)) == 4 * n
    # every loop vertex lies on the square's border, consecutive vertices are neighbours
    p = v[loop]
    assert (np.isclose(p[:, :2], 0) | np.isclose(p[:, :2], 1)).any(axis=1).all()
    step = np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1)
    np.testing.assert_allclose(step, 1 / n)
    # orientation follows the faces (+z normal): counter-clockwise, positive shoelace area
    x, y = p[:, 0], p[:, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) == pytest.approx(1.0)


def test_grid_with_hole_has_two_loops() -> None:
    n = 4
    v, f = grid(n)
    centre = v[f].mean(axis=1)
    hole = np.all(np.abs(centre[:, :2] - 0.5) < 0.25, axis=1)  # the 4 middle quads
    f = f[~hole]
    loops = sorted(mu.boundary_loops(f), key=len)
    assert [len(lp) for lp in loops] == [8, 16]
    assert mu.euler_characteristic(len(v), f) == 0
    edges, counts = mu.edge_face_counts(f)
    boundary = {tuple(e) for e in edges[counts == 1]}
    for lp in loops:
        ring = {tuple(sorted(e)) for e in zip(lp, np.roll(lp, -1), strict=True)}
        assert ring <= boundary
    assert sum(len(lp) for lp in loops) == len(boundary)


def test_not_manifold_oriented_cases() -> None:
    v, f = unit_cube()
    flipped = f.copy()
    flipped[0] = flipped[0, ::-1]
    assert mu.is_closed(flipped)  # still closed, but inconsistent orientation
    assert not mu.is_manifold_oriented(flipped)
    # three faces on one edge
    fan = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    assert not mu.is_manifold_oriented(fan)
    # two triangles touching at one vertex only (bow tie): edge-manifold, not vertex-manifold
    bowtie = np.array([[0, 1, 2], [0, 3, 4]])
    assert mu.is_manifold_oriented(bowtie, check_vertices=False)
    assert not mu.is_manifold_oriented(bowtie)
    assert [len(lp) for lp in mu.boundary_loops(bowtie)] == [3, 3]
    # an open but clean grid is fine
    assert mu.is_manifold_oriented(grid(3)[1])


def test_is_closed_empty_is_false() -> None:
    assert not mu.is_closed(np.empty((0, 3), dtype=np.int64))


# --------------------------------------------------------------------------- normals


def test_face_normals_known_triangle() -> None:
    v = np.array([[0, 0, 0], [2, 0, 0], [0, 3, 0]], dtype=float)
    f = np.array([[0, 1, 2]])
    np.testing.assert_allclose(mu.face_normals(v, f), [[0, 0, 1]])
    np.testing.assert_allclose(mu.face_normals(v, f, normalize=False), [[0, 0, 6]])
    assert mu.surface_area(v, f) == pytest.approx(3.0)


def test_cube_sphere_weld_normals_volume() -> None:
    n = 12
    cube, f = cube_grids(n)
    assert not mu.is_closed(f)  # six separate patches before welding
    assert len(mu.boundary_loops(f)) == 6
    wv, wf = mu.weld_vertices(cube, f)
    assert len(wv) == 6 * n * n + 2  # V of a subdivided cube: 6n^2 + 2
    assert wf.shape[0] == 12 * n * n
    assert mu.is_closed(wf) and mu.is_manifold_oriented(wf)
    assert mu.euler_characteristic(len(wv), wf) == 2
    sphere = wv / np.linalg.norm(wv, axis=1, keepdims=True)
    normals = mu.vertex_normals(sphere, wf)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
    assert np.einsum("ij,ij->i", normals, sphere).min() > 0.99
    assert mu.signed_volume(sphere, wf) == pytest.approx(4 / 3 * math.pi, rel=0.02)
    assert mu.signed_volume(sphere, wf) < 4 / 3 * math.pi  # inscribed polyhedron


def test_vertex_normals_are_area_weighted() -> None:
    # vertex 0 shared by a big triangle (normal +z) and a small one (normal +x)
    v = np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0], [0, 0, 1], [0, 1, 0]], dtype=float)
    f = np.array([[0, 1, 2], [0, 4, 3]])
    n0 = mu.vertex_normals(v, f)[0]
    expect = np.array([0.5, 0, 8.0])  # area 0.5 along +x, area 8 along +z
    np.testing.assert_allclose(n0, expect / np.linalg.norm(expect))


def test_bounding_box() -> None:
    v, _ = icosahedron()
    lo, hi = mu.bounding_box(v)
    p = (1 + math.sqrt(5)) / 2
    np.testing.assert_allclose(lo, [-p, -p, -p])
    np.testing.assert_allclose(hi, [p, p, p])
    with pytest.raises(ValueError):
        mu.bounding_box(np.empty((0, 3)))


# --------------------------------------------------------------------------- welding


def test_weld_split_cube() -> None:
    v, f = unit_cube()
    split_v = v[f].reshape(-1, 3)  # triangle soup: 36 vertices
    split_f = np.arange(36).reshape(-1, 3)
    wv, wf = mu.weld_vertices(split_v, split_f)
    assert wv.shape == (8, 3)
    assert wf.shape == (12, 3)
    assert mu.is_closed(wf)
    assert mu.signed_volume(wv, wf) == pytest.approx(1.0)
    np.testing.assert_array_equal(wv[wf], v[f])  # same triangles, same corner order


def test_weld_drops_degenerate_duplicate_and_unreferenced() -> None:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 1, 0], [5, 5, 5], [-0.0, 0, 0]])
    f = np.array([
        [0, 1, 2],  # kept
        [1, 2, 0],  # rotation of the first: duplicate
        [0, 2, 1],  # opposite orientation: kept
        [2, 3, 1],  # 2 and 3 coincide: degenerate
        [5, 1, 2],  # -0.0 equals 0.0: duplicate of the first
    ])
    wv, wf = mu.weld_vertices(v, f)
    assert wv.shape == (3, 3)  # vertex 4 unreferenced, 3 and 5 merged
    np.testing.assert_array_equal(wf, [[0, 1, 2], [0, 2, 1]])


def test_weld_with_tolerance() -> None:
    v, f = unit_cube()
    soup = v[f].reshape(-1, 3) + np.random.default_rng(1).uniform(-1e-9, 1e-9, (36, 3)) + 0.25
    soup_f = np.arange(36).reshape(-1, 3)
    wv, wf = mu.weld_vertices(soup, soup_f, tol=1e-3)
    assert wv.shape == (8, 3)
    assert mu.is_closed(wf)
    wv0, _ = mu.weld_vertices(soup, soup_f)  # exact: nothing merges
    assert wv0.shape == (36, 3)


# --------------------------------------------------------------------------- triangulation


def test_triangulate_mixed_polygons() -> None:
    r = 2.0
    ang = np.arange(6) * np.pi / 3
    hexagon = np.c_[r * np.cos(ang), r * np.sin(ang), np.zeros(6)]
    square = np.array([[10, 0, 0], [11, 0, 0], [11, 1, 0], [10, 1, 0]], dtype=float)
    v = np.r_[hexagon, square, [[0, 0, 5]]]
    tri = mu.triangulate_polygons([np.arange(6), np.arange(6, 10), np.array([0, 1, 10])])
    assert tri.shape == (4 + 2 + 1, 3)
    np.testing.assert_array_equal(tri[:4, 0], 0)  # fan from the first corner
    np.testing.assert_array_equal(tri[:4, 1:], [[1, 2], [2, 3], [3, 4], [4, 5]])
    area_hex = mu.surface_area(v, tri[:4])
    assert area_hex == pytest.approx(3 * math.sqrt(3) / 2 * r**2)
    assert mu.surface_area(v, tri[4:6]) == pytest.approx(1.0)
    np.testing.assert_allclose(mu.face_normals(v, tri[:6])[:, 2], 1.0)


def test_triangulate_array_input_and_errors() -> None:
    quads = np.array([[0, 1, 2, 3], [4, 5, 6, 7]])
    tri = mu.triangulate_polygons(quads)
    np.testing.assert_array_equal(tri, [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    with pytest.raises(ValueError):
        mu.triangulate_polygons([np.array([0, 1])])
    assert mu.triangulate_polygons([]).shape == (0, 3)


def test_expand_polygons_strips() -> None:
    tri, origin = mu.expand_polygons(np.array([5]), strips=True)
    np.testing.assert_array_equal(tri, [[0, 1, 2], [2, 1, 3], [2, 3, 4]])
    np.testing.assert_array_equal(origin, [0, 0, 0])
    # a strip over a zig-zag of points gives consistently oriented (+z) triangles
    pts = np.array([[0, 0, 0], [0, 1, 0], [1, 0, 0], [1, 1, 0], [2, 0, 0]], dtype=float)
    assert np.all(mu.face_normals(pts, tri)[:, 2] < 0) or np.all(
        mu.face_normals(pts, tri)[:, 2] > 0
    )


@pytest.mark.parametrize("size", [0, 1, 2, 7, 1000, 100_000])
def test_unique_ints_equals_numpys_unique(size):
    rng = np.random.default_rng(size)
    for values in (rng.integers(-5, 5, size), rng.integers(0, 4 * 10**12, size),
                   rng.integers(0, 50, (size, 3))):
        got = mu.unique_ints(values)
        np.testing.assert_array_equal(got, np.unique(values))
        assert got.dtype == values.dtype
