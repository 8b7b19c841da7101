"""marble_core.shapes: per kind, volume, bounds, tessellation, projection and inside test agree
with the analytic definitions of the shapes (written out again here, independently)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from marble_core import shapes
from marble_core.meshutil import signed_volume
from marble_core.session import (
    SHAPE_KINDS,
    BoxShape,
    CylinderShape,
    MeshShape,
    SphereShape,
    TorusShape,
)

SPHERE = SphereShape(center=(0.3, -0.2, 0.1), radius=0.8)
TORUS = TorusShape(center=(0.1, 0.2, -0.3), axis=(1.0, 2.0, 2.0), major_radius=1.0,
                   minor_radius=0.35)
BOX = BoxShape(center=(0.2, -0.1, 0.3), size=(1.0, 0.6, 1.4))
CYLINDER = CylinderShape(center=(-0.1, 0.2, 0.0), axis=(0.0, 1.0, 1.0), radius=0.5, height=1.3)
ANALYTIC = [SPHERE, TORUS, BOX, CYLINDER]
IDS = [s.kind for s in ANALYTIC]


def _axial(p: np.ndarray, shape: Any) -> tuple[np.ndarray, np.ndarray]:
    """Axial coordinate z and distance rho from the axis."""
    w = np.asarray(shape.axis, float) / np.linalg.norm(shape.axis)
    q = p - np.asarray(shape.center, float)
    z = q @ w
    return z, np.linalg.norm(q - z[:, None] * w, axis=1)


def _surface_distance(shape: Any, p: np.ndarray) -> np.ndarray:
    """Signed distance to the surface of a sphere or torus, or the cylinder's side."""
    if shape.kind == "sphere":
        return np.linalg.norm(p - np.asarray(shape.center), axis=1) - shape.radius
    z, rho = _axial(p, shape)
    if shape.kind == "torus":
        return np.hypot(rho - shape.major_radius, z) - shape.minor_radius
    assert shape.kind == "cylinder"
    return rho - shape.radius


def _inside(shape: Any, p: np.ndarray) -> np.ndarray:
    """The closed solid, from its definition."""
    if shape.kind == "box":
        return np.all(np.abs(p - np.asarray(shape.center)) <= np.asarray(shape.size) / 2, axis=1)
    if shape.kind == "cylinder":
        z, rho = _axial(p, shape)
        return (rho <= shape.radius) & (np.abs(z) <= shape.height / 2)
    return _surface_distance(shape, p) <= 0


def _cloud(shape: Any, n: int = 4000, seed: int = 0) -> np.ndarray:
    """Random points around the shape, about half of them inside its bounding box."""
    lo, hi = shapes.of(shape).bounds()
    rng = np.random.default_rng(seed)
    return (lo + hi) / 2 + (hi - lo) * rng.uniform(-0.75, 0.75, size=(n, 3))


def test_every_kind_of_the_session_has_an_adapter() -> None:
    assert set(shapes.KINDS) == set(SHAPE_KINDS)
    for kind, adapter in shapes.KINDS.items():
        assert adapter.kind == kind
        assert adapter.analytic == (kind != "mesh")
    for shape in ANALYTIC:
        assert shapes.of(shape).model is shape


def test_an_unknown_kind_is_refused() -> None:
    class Cone:
        kind = "cone"

    with pytest.raises(ValueError, match="unknown shape kind 'cone'"):
        shapes.of(Cone())


def test_the_exact_volumes() -> None:
    assert shapes.of(SPHERE).volume() == pytest.approx(4 / 3 * np.pi * 0.8**3, rel=1e-15)
    assert shapes.of(TORUS).volume() == pytest.approx(np.pi * 0.35**2 * 2 * np.pi * 1.0,
                                                      rel=1e-15)
    assert shapes.of(BOX).volume() == pytest.approx(1.0 * 0.6 * 1.4, rel=1e-15)
    assert shapes.of(CYLINDER).volume() == pytest.approx(np.pi * 0.25 * 1.3, rel=1e-15)
    assert shapes.of(MeshShape(path="x.obj")).volume() is None


@pytest.mark.parametrize("shape", ANALYTIC, ids=IDS)
def test_tessellation_volume_converges_to_the_exact_volume(shape: Any) -> None:
    ops = shapes.of(shape)
    exact = ops.volume()
    assert exact is not None and exact > 0
    errors = []
    for max_edge in (0.2, 0.1, 0.05):
        v, f = ops.tessellate(max_edge)
        errors.append(abs(signed_volume(v, f) - exact) / exact)
    if shape.kind == "box":  # flat faces: exact at any resolution
        assert max(errors) < 1e-12, errors
    else:  # inscribed: the error shrinks as max_edge² (about 4x for each halving)
        assert errors[0] > errors[1] * 2.5 > errors[2] * 2.5**2, errors
        assert errors[2] < 5e-3, errors


@pytest.mark.parametrize("shape", ANALYTIC, ids=IDS)
@pytest.mark.parametrize("max_edge", [0.25, 0.06])
def test_bounds_contain_the_tessellation_tightly(shape: Any, max_edge: float) -> None:
    ops = shapes.of(shape)
    lo, hi = ops.bounds()
    v, f = ops.tessellate(max_edge)
    vlo, vhi = v.min(axis=0), v.max(axis=0)
    assert np.all(lo <= vlo + 1e-12) and np.all(vhi <= hi + 1e-12), (lo, vlo, vhi, hi)
    assert np.all(vlo - lo <= max_edge) and np.all(hi - vhi <= max_edge), (lo, vlo, vhi, hi)
    assert np.max(np.linalg.norm(v[f[:, 1]] - v[f[:, 0]], axis=1)) <= max_edge * (1 + 1e-9)


def test_box_and_axis_bounds_are_exact() -> None:
    lo, hi = shapes.of(BOX).bounds()
    np.testing.assert_allclose(lo, [-0.3, -0.4, -0.4], atol=1e-15)
    np.testing.assert_allclose(hi, [0.7, 0.2, 1.0], atol=1e-15)
    upright = CylinderShape(center=(0, 0, 0), axis=(0, 0, 1), radius=0.5, height=2.0)
    np.testing.assert_allclose(shapes.of(upright).bounds(), [[-0.5, -0.5, -1], [0.5, 0.5, 1]],
                               atol=1e-15)
    flat = TorusShape(center=(0, 0, 0), axis=(0, 0, 1), major_radius=1.0, minor_radius=0.25)
    np.testing.assert_allclose(shapes.of(flat).bounds(),
                               [[-1.25, -1.25, -0.25], [1.25, 1.25, 0.25]], atol=1e-15)


@pytest.mark.parametrize("shape", [SPHERE, TORUS], ids=["sphere", "torus"])
def test_projection_is_the_closest_surface_point(shape: Any) -> None:
    ops = shapes.of(shape)
    p = _cloud(shape)
    q = ops.project(p)
    scale = float(np.max(ops.bounds()[1] - ops.bounds()[0]))
    np.testing.assert_allclose(_surface_distance(shape, q), 0.0, atol=1e-12 * scale)
    # as far as the point is from the surface: no surface point is closer
    np.testing.assert_allclose(np.linalg.norm(q - p, axis=1),
                               np.abs(_surface_distance(shape, p)), atol=1e-12 * scale)
    np.testing.assert_allclose(ops.project(q), q, atol=1e-12 * scale)


def test_cylinder_projection_moves_points_between_the_caps_onto_the_side() -> None:
    ops = shapes.of(CYLINDER)
    p = _cloud(CYLINDER)
    z, rho = _axial(p, CYLINDER)
    between = np.abs(z) < CYLINDER.height / 2
    assert 0.2 < between.mean() < 0.9
    q = ops.project(p)
    zq, rhoq = _axial(q, CYLINDER)
    np.testing.assert_allclose(rhoq[between], CYLINDER.radius, atol=1e-12)
    np.testing.assert_allclose(zq, z, atol=1e-12)  # radially
    np.testing.assert_array_equal(q[~between], p[~between])  # flat caps: left alone
    np.testing.assert_allclose(ops.project(q), q, atol=1e-12)


@pytest.mark.parametrize("shape", [BOX, MeshShape(path="x.obj")], ids=["box", "mesh"])
def test_flat_and_imported_surfaces_keep_their_points(shape: Any) -> None:
    p = _cloud(BOX)
    q = shapes.of(shape).project(p)
    np.testing.assert_array_equal(q, p)
    assert q is not p


@pytest.mark.parametrize("shape", ANALYTIC, ids=IDS)
def test_tessellation_vertices_are_fixed_points_of_the_projection(shape: Any) -> None:
    ops = shapes.of(shape)
    v, _ = ops.tessellate(0.1)
    np.testing.assert_allclose(ops.project(v), v, atol=1e-12)


@pytest.mark.parametrize("shape", ANALYTIC, ids=IDS)
def test_inside_is_the_closed_solid(shape: Any) -> None:
    p = _cloud(shape, seed=1)
    expected = _inside(shape, p)
    assert 0.03 < expected.mean() < 0.9
    ops = shapes.of(shape)
    got = ops.inside(p)
    assert got.dtype == bool
    np.testing.assert_array_equal(got, expected)
    # vertices (on the surface) moved a little towards the solid's core or away from it
    v, _ = ops.tessellate(0.2)
    core = np.broadcast_to(np.asarray(shape.center, float), v.shape)
    if shape.kind == "torus":  # the nearest point of the core circle
        w = np.asarray(shape.axis, float) / np.linalg.norm(shape.axis)
        z, rho = _axial(v, shape)
        radial = v - core - z[:, None] * w
        core = core + shape.major_radius * radial / rho[:, None]
    assert ops.inside(core + (v - core) * (1 - 1e-9)).all()
    assert not ops.inside(core + (v - core) * (1 + 1e-6)).any()


@pytest.mark.parametrize("shape", ANALYTIC, ids=IDS)
@pytest.mark.parametrize("exact", [False, True])
def test_a_mesh_of_the_tessellation_has_the_same_inside(shape: Any, exact: bool) -> None:
    """The imported-mesh adapter (winding numbers) on the primitive's tessellation agrees with
    the analytic solid away from the surface (farther than the tessellation's sagitta)."""
    v, f = shapes.of(shape).tessellate(0.1)
    mesh = shapes.of(MeshShape(path="x.obj"), mesh=(v, f))
    assert not mesh.analytic and mesh.volume() is None
    same = mesh.tessellate(0.01)
    assert same[0] is v and same[1] is f and mesh.estimate_faces(0.01) == len(f)
    np.testing.assert_array_equal(mesh.bounds(), [v.min(axis=0), v.max(axis=0)])
    p = _cloud(shape, n=1500, seed=2)
    far = _far_from_surface(shape, p, 0.02)
    assert far.mean() > 0.8
    trees: list[Any] = []

    def tree() -> Any:
        from marble_core.winding import WindingTree

        trees.append(WindingTree(v, f))
        return trees[-1]

    got = mesh.inside(p[far], exact=exact, winding=tree)
    np.testing.assert_array_equal(got, _inside(shape, p[far]))
    assert len(trees) == (0 if exact else 1)


def _far_from_surface(shape: Any, p: np.ndarray, d: float) -> np.ndarray:
    """Points farther than ``d`` from the surface."""
    if shape.kind in ("sphere", "torus"):
        return np.abs(_surface_distance(shape, p)) > d
    if shape.kind == "box":
        grown = [shape.model_copy(update={"size": tuple(s + 2 * e for s in shape.size)})
                 for e in (d, -d)]
    else:
        grown = [shape.model_copy(update={"radius": shape.radius + e,
                                          "height": shape.height + 2 * e}) for e in (d, -d)]
    return _inside(grown[0], p) == _inside(grown[1], p)


@pytest.mark.parametrize("shape", ANALYTIC, ids=IDS)
def test_face_estimates_are_close(shape: Any) -> None:
    ops = shapes.of(shape)
    for max_edge in (0.2, 0.07):
        faces = len(ops.tessellate(max_edge)[1])
        assert 0.85 * faces <= ops.estimate_faces(max_edge) <= 1.15 * faces


TETRA = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"


def test_a_mesh_file_is_read_once_through_the_cache(tmp_path: Path) -> None:
    (tmp_path / "tetra.obj").write_text(TETRA)
    shape = MeshShape(path="tetra.obj")
    cache: dict[str, Any] = {}
    ops = shapes.of(shape, base_dir=tmp_path, cache=cache)
    np.testing.assert_array_equal(ops.bounds(), [[0, 0, 0], [1, 1, 1]])
    assert len(cache) == 1 and ops.estimate_faces(0.1) == 4.0
    (tmp_path / "tetra.obj").unlink()  # a second read would fail
    again = shapes.of(shape, base_dir=tmp_path, cache=cache)
    v, f = again.tessellate(0.1)
    assert signed_volume(v, f) == pytest.approx(1 / 6)
    assert again.inside([[0.1, 0.1, 0.1], [0.5, 0.5, 0.5]]).tolist() == [True, False]
    assert shapes.load_mesh(shape, tmp_path, cache) is cache[str(tmp_path / "tetra.obj")]
