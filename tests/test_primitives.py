"""Tests for marble_core.primitives: mesh validity, resolution, exact surfaces, projections."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from marble_core import primitives as prim

TILT = (1.0, 2.0, 3.0)


# --------------------------------------------------------------------------- local helpers


def directed_edges(faces: np.ndarray) -> np.ndarray:
    return np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])


def undirected_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges and how many faces use each."""
    e = np.sort(directed_edges(faces), axis=1)
    n = int(faces.max()) + 1
    keys, counts = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)
    return np.stack([keys // n, keys % n], axis=1), counts


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    p = vertices[faces]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


def edge_lengths(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    e, _ = undirected_edges(faces)
    return np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1)


def triangle_angles(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """All interior angles in degrees, shape (M, 3)."""
    p = vertices[faces]
    out = []
    for k in range(3):
        a = p[:, (k + 1) % 3] - p[:, k]
        b = p[:, (k + 2) % 3] - p[:, k]
        cos = np.einsum("ij,ij->i", a, b) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
        out.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return np.stack(out, axis=1)


def axial(points: np.ndarray, center, axis) -> tuple[np.ndarray, np.ndarray]:
    """(axial coordinate z, distance rho from the axis line) w.r.t. the normalised axis."""
    w = np.asarray(axis, float) / np.linalg.norm(axis)
    q = np.asarray(points, float) - np.asarray(center, float)
    z = q @ w
    rho = np.linalg.norm(q - z[:, None] * w, axis=1)
    return z, rho


def torus_distance(points, center, axis, big, small) -> np.ndarray:
    """Analytic unsigned distance to the torus surface."""
    z, rho = axial(points, center, axis)
    return np.abs(np.hypot(rho - big, z) - small)


def check_mesh(vertices: np.ndarray, faces: np.ndarray, chi: int, max_edge: float) -> None:
    """Closed, edge-manifold, oriented, welded, non-degenerate, edges <= max_edge."""
    assert vertices.dtype == np.float64 and vertices.ndim == 2 and vertices.shape[1] == 3
    assert faces.dtype == np.int64 and faces.ndim == 2 and faces.shape[1] == 3
    assert np.all(np.isfinite(vertices))
    assert np.array_equal(np.unique(faces), np.arange(len(vertices)))  # all used, in range
    assert np.all(faces[:, 0] != faces[:, 1]) and np.all(faces[:, 1] != faces[:, 2])
    assert np.all(faces[:, 2] != faces[:, 0])
    edges, count = undirected_edges(faces)
    assert np.all(count == 2), "every edge must be shared by exactly two faces"
    d = directed_edges(faces)
    assert len(np.unique(d[:, 0] * len(vertices) + d[:, 1])) == len(d), "directed edge twice"
    assert len(vertices) - len(edges) + len(faces) == chi
    assert signed_volume(vertices, faces) > 0.0
    assert not cKDTree(vertices).query_pairs(1e-6 * max_edge), "duplicate vertices"
    p = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    assert area.min() > 1e-3 * max_edge**2
    assert edge_lengths(vertices, faces).max() <= max_edge * (1.0 + 1e-9)


# --------------------------------------------------------------------------- mesh validity

CASES = {
    "sphere": (lambda h: prim.icosphere((0.1, -0.2, 0.3), 1.0, h), 2, 50.0),
    "sphere_big": (lambda h: prim.icosphere((3.0, -1.0, 2.0), 2.5, 2.5 * h), 2, 50.0),
    "torus_z": (lambda h: prim.torus((0, 0, 0), (0, 0, 1), 1.0, 0.4, h), 0, 38.0),
    "torus_tilt": (lambda h: prim.torus((0.5, 0, -1), TILT, 1.0, 0.3, h), 0, 38.0),
    "torus_fat": (lambda h: prim.torus((0, 0, 0), (1, 1, 0), 1.0, 0.7, h), 0, 38.0),
    "cyl_z": (lambda h: prim.cylinder((0, 0, 0), (0, 0, 1), 0.7, 1.5, h), 2, 25.0),
    "cyl_tilt": (lambda h: prim.cylinder((1, 2, 3), TILT, 0.5, 2.0, h), 2, 25.0),
    "cyl_disc": (lambda h: prim.cylinder((0, 0, 0), (0, -1, 0), 1.0, 0.4, h), 2, 25.0),
    "box": (lambda h: prim.box((0.1, 0.2, 0.3), (1.0, 2.0, 0.7), h), 2, 35.0),
    "cube": (lambda h: prim.box((0, 0, 0), (1.0, 1.0, 1.0), h), 2, 44.0),
}


@pytest.mark.parametrize("max_edge", [0.5, 0.2, 0.08])
@pytest.mark.parametrize("name", sorted(CASES))
def test_mesh_is_valid_closed_oriented_and_resolved(name: str, max_edge: float) -> None:
    build, chi, min_angle = CASES[name]
    vertices, faces = build(max_edge)
    h = 2.5 * max_edge if name == "sphere_big" else max_edge
    check_mesh(vertices, faces, chi, h)
    # near-uniform: well-shaped triangles, most edges in [~0.5, 1] x max_edge
    assert triangle_angles(vertices, faces).min() > min_angle
    lengths = edge_lengths(vertices, faces)
    assert np.percentile(lengths, 5) >= 0.45 * h
    assert np.median(lengths) >= 0.6 * h


def test_mesh_coarse_limits_are_still_valid() -> None:
    """A max_edge far above the shape size gives the coarsest valid tessellation."""
    v, f = prim.icosphere((0, 0, 0), 1.0, 10.0)
    assert (len(v), len(f)) == (12, 20)
    check_mesh(v, f, 2, 10.0)
    check_mesh(*prim.torus((0, 0, 0), (0, 0, 1), 1.0, 0.5, 10.0), 0, 10.0)
    check_mesh(*prim.cylinder((0, 0, 0), (0, 0, 1), 1.0, 3.0, 10.0), 2, 10.0)
    v, f = prim.box((0, 0, 0), (1, 1, 1), 10.0)
    assert (len(v), len(f)) == (8, 12)


# --------------------------------------------------------------------------- volumes


def _volume_errors(build, exact: float, hs) -> list[float]:
    return [(exact - signed_volume(*build(h))) / exact for h in hs]


# Relative volume deficit of a surface interpolated by near-equilateral triangles of edge l:
# mean chord-to-surface gap is H l²/8 (H the mean curvature), so the deficit is
# (l²/8) ∫H dA / V: 3/8 (l/r)² for a sphere, 1/8 (l/r)² for a torus (∫H dA = 2π²R) and for a
# cylinder side (flat caps are exact). With l <= max_edge, c = 4/3 x these estimates.
VOLUME_CASES = {
    "sphere": (lambda h: prim.icosphere((0.3, 0, 0), 1.0, h), 4 / 3 * math.pi, 1.0, 0.5),
    "torus": (
        lambda h: prim.torus((0, 0, 0), TILT, 1.0, 0.4, h),
        2 * math.pi**2 * 1.0 * 0.4**2,
        0.4,
        1 / 6,
    ),
    "cylinder": (
        lambda h: prim.cylinder((0, 1, 0), TILT, 0.7, 1.5, h),
        math.pi * 0.7**2 * 1.5,
        0.7,
        1 / 6,
    ),
}


@pytest.mark.parametrize("name", sorted(VOLUME_CASES))
def test_volume_converges_quadratically(name: str) -> None:
    build, exact, r, c = VOLUME_CASES[name]
    hs = [0.4 * r, 0.2 * r, 0.1 * r]
    errors = _volume_errors(build, exact, hs)
    for h, err in zip(hs, errors, strict=True):
        assert 0.0 < err < c * (h / r) ** 2  # inscribed: always a deficit, O(h²)
    # halving max_edge cuts the error by ~4 (allow 2.5 for the integer resolution choices)
    assert errors[0] / errors[1] > 2.5 and errors[1] / errors[2] > 2.5


def test_box_volume_is_exact() -> None:
    for h in (0.5, 0.13, 0.07):
        v, f = prim.box((1, -2, 3), (1.0, 2.0, 0.7), h)
        assert signed_volume(v, f) == pytest.approx(1.4, rel=1e-12)


# --------------------------------------------------------------------------- exact surfaces


@pytest.mark.parametrize("max_edge", [0.3, 0.05])
def test_icosphere_vertices_exactly_on_sphere(max_edge: float) -> None:
    c, r = np.array([3.0, -1.0, 2.0]), 2.5
    v, f = prim.icosphere(c, r, max_edge * r)
    assert np.abs(np.linalg.norm(v - c, axis=1) - r).max() <= 1e-12 * r


def test_icosphere_frequency_is_the_smallest_that_fits() -> None:
    r = 1.7
    for h in (0.9, 0.31, 0.123, 0.05):
        v, f = prim.icosphere((0, 0, 0), r, h)
        n = math.isqrt(len(f) // 20)
        assert len(f) == 20 * n * n and len(v) == 10 * n * n + 2
        longest = edge_lengths(v, f).max()
        assert longest == pytest.approx(r * prim.ico_unit_max_edge(n), rel=1e-12)
        assert longest <= h < r * prim.ico_unit_max_edge(n - 1)
        # tracks max_edge closely (every frequency, not only powers of two): L(n) ~ 1/n
        assert longest > 0.98 * h * (n - 1) / n


def test_torus_vertices_exactly_on_torus_with_tilted_axis() -> None:
    c, big, small = np.array([0.5, -1.0, 2.0]), 1.3, 0.45
    v, _ = prim.torus(c, TILT, big, small, 0.07)
    assert torus_distance(v, c, TILT, big, small).max() <= 1e-12 * (big + small)
    # the tube really is around this axis: it spans the full torus extent along and across it
    z, rho = axial(v, c, TILT)
    assert np.abs(z).max() == pytest.approx(small, rel=5e-3)  # no ring exactly at the top
    assert rho.min() == pytest.approx(big - small, rel=1e-3)
    assert rho.max() == pytest.approx(big + small, rel=1e-3)


def test_cylinder_vertices_on_side_and_caps() -> None:
    c, r, hh = np.array([1.0, 2.0, 3.0]), 0.5, 2.0
    v, f = prim.cylinder(c, TILT, r, hh, 0.06)
    z, rho = axial(v, c, TILT)
    on_cap = np.isclose(np.abs(z), 0.5 * hh, rtol=0, atol=1e-12)
    side = ~on_cap
    assert side.sum() > 0 and on_cap.sum() > 0
    assert np.abs(rho[side] - r).max() <= 1e-12 * r  # side vertices exactly on the side
    assert rho[on_cap].max() <= r * (1 + 1e-12)
    assert np.abs(z).max() <= 0.5 * hh * (1 + 1e-12)
    # the rim (cap vertices on the side surface) is shared: each cap rim has the side count
    rim = on_cap & np.isclose(rho, r, rtol=1e-12)
    n_ring = np.sum(side & np.isclose(z, z[side][0], atol=1e-12))
    assert np.sum(rim & (z > 0)) == n_ring and np.sum(rim & (z < 0)) == n_ring


def test_box_vertex_counts_and_surface() -> None:
    c, size, h = np.array([0.1, 0.2, 0.3]), np.array([1.0, 2.0, 0.7]), 0.2
    v, f = prim.box(c, size, h)
    n = np.ceil(math.sqrt(2) * size / h).astype(int)
    total = n[0] * n[1] + n[1] * n[2] + n[2] * n[0]
    assert len(f) == 4 * total and len(v) == 2 * total + 2
    t = np.abs(v - c) / (0.5 * size)
    assert np.all(t <= 1 + 1e-12)
    assert np.allclose(t.max(axis=1), 1.0, rtol=0, atol=1e-12)  # every vertex on a face
    # grid spacing on each axis is size_i / n_i
    for i in range(3):
        assert len(np.unique(np.round(v[:, i], 9))) == n[i] + 1


# --------------------------------------------------------------------------- axis frame


def test_axis_frame_orthonormal_right_handed_and_deterministic() -> None:
    rng = np.random.default_rng(1)
    for a in [*rng.normal(size=(20, 3)), (0, 0, 1), (1, 1, 1), (0, -2, 0)]:
        u, v, w = prim.axis_frame(a)
        m = np.stack([u, v, w])
        assert np.allclose(m @ m.T, np.eye(3), atol=1e-14)
        assert np.allclose(np.cross(u, v), w, atol=1e-14)
        assert np.allclose(w, np.asarray(a) / np.linalg.norm(a))
        assert np.allclose(prim.axis_frame(7.5 * np.asarray(a, float))[0], u)
    u, v, w = prim.axis_frame((0, 0, 1))  # e = x: u = z × x = y
    assert np.allclose(u, (0, 1, 0)) and np.allclose(v, (-1, 0, 0))
    u, _, _ = prim.axis_frame((1, 1, 1))  # tie: first axis x, u ∝ w × x = (0, 1, -1)
    assert np.allclose(u, np.array([0, 1, -1]) / math.sqrt(2))
    u, _, _ = prim.axis_frame((0.1, 5, -3))  # least aligned: x
    assert np.allclose(u, np.cross((0.1, 5, -3), (1, 0, 0)) / np.linalg.norm((0, 3, 5)))


# --------------------------------------------------------------------------- projections


@pytest.fixture(scope="module")
def cloud() -> np.ndarray:
    return np.random.default_rng(7).uniform(-3, 3, size=(2000, 3))


def test_project_sphere(cloud: np.ndarray) -> None:
    c, r = np.array([0.2, -0.1, 0.4]), 1.3
    p = prim.project_sphere(cloud, c, r)
    assert p.shape == cloud.shape
    q = cloud - c
    assert np.allclose(p, c + r * q / np.linalg.norm(q, axis=1, keepdims=True), atol=1e-14)
    assert np.abs(np.linalg.norm(p - c, axis=1) - r).max() <= 1e-12 * r
    assert np.allclose(prim.project_sphere(p, c, r), p, rtol=0, atol=1e-12)
    centre = prim.project_sphere(c, c, r)  # degenerate input still lands on the sphere
    assert np.isclose(np.linalg.norm(centre - c), r)


def test_project_torus(cloud: np.ndarray) -> None:
    c, big, small = np.array([0.5, 0.0, -0.3]), 1.5, 0.5
    p = prim.project_torus(cloud, c, TILT, big, small)
    assert p.shape == cloud.shape
    assert torus_distance(p, c, TILT, big, small).max() <= 1e-12 * (big + small)
    assert np.allclose(prim.project_torus(p, c, TILT, big, small), p, rtol=0, atol=1e-12)
    # closest point: the moved distance equals the analytic distance to the surface
    moved = np.linalg.norm(p - cloud, axis=1)
    assert np.allclose(moved, torus_distance(cloud, c, TILT, big, small), atol=1e-12)
    # brute-force check against a dense sample of the surface
    some = cloud[:50]
    dense, _ = prim.torus(c, TILT, big, small, 0.02)
    brute = cKDTree(dense).query(some)[0]
    assert np.all(np.linalg.norm(p[:50] - some, axis=1) <= brute + 1e-12)
    w = np.asarray(TILT) / np.linalg.norm(TILT)
    degenerate = np.stack([c, c + 0.3 * w, c + big * prim.axis_frame(TILT)[1]])
    out = prim.project_torus(degenerate, c, TILT, big, small)
    assert np.all(torus_distance(out, c, TILT, big, small) <= 1e-12)


def test_project_cylinder_side(cloud: np.ndarray) -> None:
    c, r = np.array([1.0, 2.0, 3.0]), 0.8
    p = prim.project_cylinder_side(cloud, c, TILT, r)
    z0, _ = axial(cloud, c, TILT)
    z1, rho1 = axial(p, c, TILT)
    assert np.allclose(z1, z0, atol=1e-12)  # radial projection keeps the axial coordinate
    assert np.abs(rho1 - r).max() <= 1e-12 * r
    assert np.allclose(prim.project_cylinder_side(p, c, TILT, r), p, rtol=0, atol=1e-12)
    _, rho_on_axis = axial(prim.project_cylinder_side(c[None], c, TILT, r), c, TILT)
    assert np.isclose(rho_on_axis[0], r)


# --------------------------------------------------------------------------- inside tests


def test_inside_analytic_points() -> None:
    c = np.array([0.5, -0.5, 1.0])
    u, v, w = prim.axis_frame(TILT)
    d = np.array([0.6, 0.0, 0.8])
    assert list(prim.inside_sphere([c + 0.999 * 2 * d, c + 1.001 * 2 * d, c], c, 2.0)) == [
        True,
        False,
        True,
    ]
    big, small = 1.5, 0.4
    pts = [
        c + big * u,  # core circle
        c,  # the hole
        c + (big + 0.999 * small) * v,
        c + (big + 1.001 * small) * v,
        c - (big - 0.999 * small) * u,
        c - (big - 1.001 * small) * u,
        c + big * u + 0.999 * small * w,
        c + big * u + 1.001 * small * w,
    ]
    assert list(prim.inside_torus(pts, c, TILT, big, small)) == [True, False] + [True, False] * 3
    r, hh = 0.7, 2.0
    pts = [c, c + 0.999 * w, c + 1.001 * w, c - 0.999 * w, c + 0.69 * v, c + 0.71 * v]
    assert list(prim.inside_cylinder(pts, c, TILT, r, hh)) == [True, True, False, True, True, False]
    size = np.array([1.0, 2.0, 0.5])
    corners = np.array([[1, 1, 1], [-1, 1, -1], [1, -1, 1]]) * 0.5 * size
    assert np.all(prim.inside_box(c + 0.999 * corners, c, size))
    assert not np.any(prim.inside_box(c + corners * [1.002, 1, 1], c, size))
    assert not np.any(prim.inside_box(c + corners * [1, 1, 1.002], c, size))


def test_inside_tests_match_volumes_by_monte_carlo() -> None:
    """The fraction of uniform points inside equals volume / sampling-box volume (4 sigma)."""
    rng = np.random.default_rng(3)
    n = 200_000
    pts = rng.uniform(-2.0, 2.0, size=(n, 3))
    cube = 64.0
    cases = [
        (prim.inside_sphere(pts, (0.1, 0, 0), 1.2), 4 / 3 * math.pi * 1.2**3),
        (prim.inside_torus(pts, (0, 0, 0), TILT, 1.2, 0.5), 2 * math.pi**2 * 1.2 * 0.25),
        (prim.inside_cylinder(pts, (0, 0, 0), TILT, 0.8, 2.5), math.pi * 0.64 * 2.5),
        (prim.inside_box(pts, (0.2, 0, -0.1), (1.0, 3.0, 2.0)), 6.0),
    ]
    for inside, volume in cases:
        frac = volume / cube
        sigma = math.sqrt(frac * (1 - frac) / n)
        assert abs(inside.mean() - frac) < 4 * sigma


def test_tessellations_lie_in_their_solids() -> None:
    c = np.array([0.2, 0.1, -0.3])
    v, _ = prim.torus(c, TILT, 1.0, 0.3, 0.1)
    w = np.asarray(TILT) / np.linalg.norm(TILT)
    radial = (v - c) - np.outer((v - c) @ w, w)
    core = c + radial / np.linalg.norm(radial, axis=1, keepdims=True)  # nearest core points
    assert np.all(prim.inside_torus(core + 0.999 * (v - core), c, TILT, 1.0, 0.3))
    assert not np.any(prim.inside_torus(core + 1.001 * (v - core), c, TILT, 1.0, 0.3))
    v, _ = prim.cylinder(c, TILT, 0.5, 1.0, 0.1)
    assert np.all(prim.inside_cylinder(c + 0.999 * (v - c), c, TILT, 0.5, 1.0))
    assert not np.any(prim.inside_cylinder(c + 1.001 * (v - c), c, TILT, 0.5, 1.0))


# --------------------------------------------------------------------------- properties


@settings(max_examples=25, deadline=None)
@given(
    axis=st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda a: np.linalg.norm(a) > 1e-3),
    ratio=st.floats(0.05, 0.9),
    max_edge=st.floats(0.12, 0.8),
)
def test_torus_property(axis, ratio: float, max_edge: float) -> None:
    v, f = prim.torus((0.0, 0.0, 0.0), axis, 1.0, ratio, max_edge)
    check_mesh(v, f, 0, max_edge)
    assert torus_distance(v, (0, 0, 0), axis, 1.0, ratio).max() <= 1e-12 * 2
    assert triangle_angles(v, f).min() > 20.0


@settings(max_examples=25, deadline=None)
@given(
    axis=st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda a: np.linalg.norm(a) > 1e-3),
    radius=st.floats(0.1, 1.0),
    height=st.floats(0.3, 2.0),
    max_edge=st.floats(0.12, 0.8),
)
def test_cylinder_property(axis, radius: float, height: float, max_edge: float) -> None:
    v, f = prim.cylinder((0.0, 0.0, 0.0), axis, radius, height, max_edge)
    check_mesh(v, f, 2, max_edge)
    if height >= max_edge:  # a band shorter than the ring spacing needs slivers
        assert triangle_angles(v, f).min() > 20.0


@settings(max_examples=25, deadline=None)
@given(radius=st.floats(0.05, 3.0), ratio=st.floats(0.04, 1.2))
def test_icosphere_property(radius: float, ratio: float) -> None:
    v, f = prim.icosphere((0.0, 1.0, 0.0), radius, ratio * radius)
    check_mesh(v, f, 2, ratio * radius)
    assert np.abs(np.linalg.norm(v - (0, 1, 0), axis=1) - radius).max() <= 1e-12 * radius


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: prim.icosphere((0, 0, 0), -1.0, 0.1), "radius"),
        (lambda: prim.icosphere((0, 0, 0), 1.0, float("nan")), "max_edge"),
        (lambda: prim.icosphere((0, 0), 1.0, 0.1), "center"),
        (lambda: prim.icosphere((0, np.inf, 0), 1.0, 0.1), "center"),
        (lambda: prim.icosphere((0, 0, 0), "big", 0.1), "radius"),
        (lambda: prim.torus((0, 0, 0), (0, 0, 0), 1.0, 0.5, 0.1), "axis"),
        (lambda: prim.torus((0, 0, 0), (0, 0, 1), 1.0, 1.0, 0.1), "minor_radius"),
        (lambda: prim.torus((0, 0, 0), (0, 0, 1), 1.0, 0.0, 0.1), "minor_radius"),
        (lambda: prim.torus((0, 0, 0), (0, 0, 1), -1.0, 0.5, 0.1), "major_radius"),
        (lambda: prim.cylinder((0, 0, 0), (0, 0, 1), 1.0, 0.0, 0.1), "height"),
        (lambda: prim.cylinder((0, 0, 0), (0, 0, 1), 1.0, 1.0, -0.1), "max_edge"),
        (lambda: prim.cylinder((0, 0, 0), (0, 0, 1), np.inf, 1.0, 0.1), "radius"),
        (lambda: prim.box((0, 0, 0), (1, 0, 1), 0.1), "size"),
        (lambda: prim.box((0, 0, 0), (1, 1), 0.1), "size"),
        (lambda: prim.box((0, 0, 0), (1, 1, 1), 0.0), "max_edge"),
        (lambda: prim.project_sphere(np.zeros((4, 2)), (0, 0, 0), 1.0), "points"),
        (lambda: prim.project_torus(np.zeros((1, 3)), (0, 0, 0), (0, 0, 1), 1.0, -1), "minor"),
        (lambda: prim.inside_box(np.zeros((1, 3)), (0, 0, 0), (1, -1, 1)), "size"),
    ],
)
def test_invalid_parameters_raise(call, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        call()


@pytest.mark.parametrize(
    "call",
    [
        lambda: prim.icosphere((0, 0, 0), 1.0, 1e-3),
        lambda: prim.torus((0, 0, 0), (0, 0, 1), 1.0, 0.5, 1e-4),
        lambda: prim.cylinder((0, 0, 0), (0, 0, 1), 1.0, 1.0, 1e-4),
        lambda: prim.box((0, 0, 0), (1, 1, 1), 1e-4),
    ],
)
def test_face_budget_is_enforced(call) -> None:
    with pytest.raises(ValueError, match="faces"):
        call()


def test_face_budget_boundary_for_icosphere() -> None:
    """20 n² faces: n = 500 is the largest frequency allowed."""
    ratio = prim.ico_unit_max_edge(500)
    with pytest.raises(ValueError, match="faces"):
        prim.icosphere((0, 0, 0), 1.0, 0.999 * ratio)
