"""Tools of shared/spec/tools.md: volume preservation, exact inverses, hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from marble_core.evaluate import NumpyBackend
from marble_core.tools import (
    Comb,
    Line,
    Shell,
    SphereInsertion,
    ToolError,
    Vortex,
    Wave,
    Weld,
    frame_from_normal,
    tool_from_dict,
    tri,
)

RNG = np.random.default_rng(1234)
A = (0.1, -0.2, 0.3)
M = (0.3, 0.5, 0.8)


def all_tools() -> list:
    """Every tool type and variant, with both decay modes where allowed."""
    tools = [SphereInsertion(center=A, radius=0.7)]
    for decay, lam in (("exponential", 0.3), ("hyperbolic", 0.4)):
        tools += [
            Line(A, M, alpha=0.8, lam=lam, decay=decay),
            Comb(A, M, alpha=0.5, lam=lam, decay=decay, spacing=0.6),
            Comb(A, M, alpha=0.5, lam=lam, decay=decay, spacing=0.6, layout="rake",
                 spine=(1, 0, 0)),
            Shell(A, M, radius=0.9, alpha=1.3, lam=lam, decay=decay, shape="spherical"),
            Shell(A, M, radius=0.9, alpha=1.3, lam=lam, decay=decay, shape="cylindrical"),
        ]
    tools += [
        Vortex(A, M, radius=0.9, alpha=1.1, lam=0.4, shape="spherical"),
        Vortex(A, M, radius=0.9, alpha=1.1, lam=0.4, shape="cylindrical"),
        Wave(A, M, amplitude=(0.2, 0.1), frequency=(3.0, 2.0), phase=(0.1, 0.4)),
        Wave(A, M, amplitude=(0.2, 0.1), frequency=(3.0, 2.0), axis=(0, 1, 0)),
        Wave(A, M, amplitude=(0.25,), frequency=(4.0,), pattern="rings"),
        Weld(A, M, twist=2.0),
    ]
    return tools


def _ids(tools):
    return [f"{t.type}-{getattr(t, 'layout', '')}{getattr(t, 'shape', '')}"
            f"{getattr(t, 'pattern', '')}-{getattr(t, 'decay', '')}" for t in tools]


TOOLS = all_tools()


def singular_distance(tool, p: np.ndarray) -> np.ndarray:
    """Distance of points to the tool's non-differentiable set (kinks and singularities)."""
    a = np.asarray(tool.point if hasattr(tool, "point") else tool.center)
    q = p - a
    big = np.full(len(p), np.inf)
    if isinstance(tool, SphereInsertion):
        return np.linalg.norm(q, axis=1)
    m = np.asarray(tool.direction)
    perp = np.linalg.norm(q - np.outer(q @ m, m), axis=1)
    if isinstance(tool, Weld):
        return np.abs(q @ m)
    if isinstance(tool, Comb):
        k = tool.spacing
        if tool.layout == "concentric":
            s = perp
            return np.minimum(np.abs(tri(s, k)), np.abs(tri(s - k / 2, k)))
        n_prime, _ = tool.rake_frame()
        s = q @ n_prime
        return np.minimum(np.abs(tri(s, k)), np.abs(tri(s - k / 2, k)))
    if isinstance(tool, Line):
        return perp
    if isinstance(tool, Shell):
        d = np.linalg.norm(q, axis=1) if tool.shape == "spherical" else perp
        return np.minimum(d, np.abs(d - tool.radius)) if tool.type == "shell" else d
    if isinstance(tool, Wave) and tool.pattern == "rings":
        n, u, v = tool.frame()
        return np.hypot(q @ u, q @ v)
    return big


def jacobian_det(f, p: np.ndarray, h: float = 1e-6) -> np.ndarray:
    cols = []
    for axis in range(3):
        e = np.zeros(3)
        e[axis] = h
        cols.append((f(p + e) - f(p - e)) / (2 * h))
    jac = np.stack(cols, axis=2)  # (N, 3 outputs, 3 inputs)
    return np.linalg.det(jac)


@pytest.mark.parametrize("tool", TOOLS, ids=_ids(TOOLS))
def test_jacobian_determinant_is_one(tool):
    p = RNG.uniform(-2, 2, size=(4000, 3))
    p = p[singular_distance(tool, p) > 1e-2][:500]
    assert len(p) > 200
    det = jacobian_det(tool.forward, p)
    np.testing.assert_allclose(det, 1.0, atol=2e-6)


@pytest.mark.parametrize("tool", TOOLS, ids=_ids(TOOLS))
def test_inverse_of_forward_is_identity(tool):
    p = RNG.uniform(-3, 3, size=(2000, 3))
    back = tool.inverse(tool.forward(p))
    np.testing.assert_allclose(back, p, atol=1e-10)


@pytest.mark.parametrize("tool", TOOLS, ids=_ids(TOOLS))
def test_forward_of_inverse_is_identity(tool):
    q = RNG.uniform(-3, 3, size=(2000, 3))
    if isinstance(tool, SphereInsertion):
        q = q[~tool.inside(q)]
    np.testing.assert_allclose(tool.forward(tool.inverse(q)), q, atol=1e-10)


@pytest.mark.parametrize("tool", TOOLS, ids=_ids(TOOLS))
def test_tools_move_points(tool):
    """Guard against a tool that is accidentally the identity (which passes the tests above)."""
    p = RNG.uniform(-1.5, 1.5, size=(500, 3))
    assert np.max(np.linalg.norm(tool.forward(p) - p, axis=1)) > 1e-2


def test_sphere_insertion_hand_values():
    t = SphereInsertion(center=(0, 0, 0), radius=1.0)
    out = t.forward(np.array([[1.0, 0, 0], [0, 2.0, 0]]))
    np.testing.assert_allclose(out, [[2 ** (1 / 3), 0, 0], [0, 9 ** (1 / 3), 0]], rtol=1e-14)
    # A point at the centre is jittered, then pushed onto the inserted sphere.
    at_c = t.forward(np.zeros((1, 3)))
    assert np.isfinite(at_c).all()
    assert abs(np.linalg.norm(at_c) - 1.0) < 1e-9
    assert t.inside(np.array([[0.5, 0, 0], [1.01, 0, 0]])).tolist() == [True, False]


def test_sphere_insertion_preserves_shell_volume():
    """Appendix 1: the shell a<|P-C|<b keeps its volume b^3 - a^3."""
    t = SphereInsertion(center=(0, 0, 0), radius=0.8)
    a, b = 0.3, 0.9
    ra = np.linalg.norm(t.forward(np.array([[a, 0, 0]])))
    rb = np.linalg.norm(t.forward(np.array([[0, 0, b]])))
    assert math.isclose(rb**3 - ra**3, b**3 - a**3, rel_tol=1e-12)


def test_line_hand_values():
    t = Line((0, 0, 0), (0, 0, 2), alpha=1.0, lam=0.5)
    out = t.forward(np.array([[1.0, 0, 0], [2.0, 0, 3.0], [0, 0, 5.0]]))
    np.testing.assert_allclose(out, [[1, 0, 0.5], [2, 0, 3.25], [0, 0, 6.0]], rtol=1e-14)
    h = Line((0, 0, 0), (0, 0, 1), alpha=1.0, lam=1.0, decay="hyperbolic")
    np.testing.assert_allclose(h.forward(np.array([[1.0, 0, 0]])), [[1, 0, 0.5]])


def test_comb_hand_values():
    c = Comb((0, 0, 0), (0, 0, 1), alpha=1.0, lam=0.5, spacing=1.0)
    out = c.forward(np.array([[1.3, 0, 0]]))
    np.testing.assert_allclose(out, [[1.3, 0, 0.5**0.3]], rtol=1e-12)
    r = Comb((0, 0, 0), (0, 0, 1), alpha=1.0, lam=0.5, spacing=1.0, layout="rake",
             spine=(1, 0, 0))
    out = r.forward(np.array([[1.25, 0.5, 0.0], [3.0, 0.0, 0.0]]))
    # tines at x = j; b = z × x = y: distance hypot(0.25, 0.5); x = 3 lies on a tine.
    np.testing.assert_allclose(out[0], [1.25, 0.5, 0.5 ** math.hypot(0.25, 0.5)], rtol=1e-12)
    np.testing.assert_allclose(out[1], [3.0, 0.0, 1.0], rtol=1e-12)


def test_rake_default_spine_follows_frame_rule():
    r = Comb((0, 0, 0), (0, 0, 1), alpha=1.0, lam=0.5, spacing=1.0, layout="rake")
    n_prime, b = r.rake_frame()
    np.testing.assert_allclose(n_prime, [0, 1, 0])  # z × x
    np.testing.assert_allclose(b, [-1, 0, 0])


def test_shell_and_vortex_hand_values():
    s = Shell((0, 0, 0), (0, 0, 1), radius=1.0, alpha=math.pi / 2, lam=0.5)
    np.testing.assert_allclose(s.forward(np.array([[1.0, 0, 0]])), [[0, 1, 0]], atol=1e-14)
    v = Vortex((0, 0, 0), (0, 0, 1), radius=1.0, alpha=1.0, lam=0.5)
    out = v.forward(np.array([[2.0, 0, 0], [0.5, 0, 0]]))
    th_out, th_in = 0.5 / 2.0, 0.5**-0.5 / 0.5
    np.testing.assert_allclose(out[0], [2 * math.cos(th_out), 2 * math.sin(th_out), 0])
    np.testing.assert_allclose(out[1], [0.5 * math.cos(th_in), 0.5 * math.sin(th_in), 0])
    # Shell: unsigned distance, so inside and outside at equal |d - r| rotate alike.
    s2 = Shell((0, 0, 0), (0, 0, 1), radius=1.0, alpha=1.0, lam=0.5)
    th = s2.angle(np.array([[0.5, 0, 0], [1.5, 0, 0]]), 1.0)
    np.testing.assert_allclose(th, [0.5**0.5 / 0.5, 0.5**0.5 / 1.5])
    # Cylindrical: the height along the axis does not matter.
    c = Shell((0, 0, 0), (0, 0, 1), radius=1.0, alpha=1.0, lam=0.5, shape="cylindrical")
    np.testing.assert_allclose(c.angle(np.array([[2.0, 0, 0], [2.0, 0, 7.0]]), 1.0), 0.25)
    # The axis itself is fixed (theta = 0 at d = 0).
    np.testing.assert_allclose(c.forward(np.array([[0, 0, 3.0]])), [[0, 0, 3.0]])


def test_wave_hand_values_and_frame():
    n, u, v = frame_from_normal((0, 0, 1))
    np.testing.assert_allclose([n, u, v], [[0, 0, 1], [0, 1, 0], [-1, 0, 0]])
    w = Wave((0, 0, 0), (0, 0, 1), amplitude=(1.0, 0.5), frequency=(1.0, 1.0))
    p = np.array([[0.0, math.pi / 2, 0.0], [-math.pi / 2, 0.0, 2.0]])
    np.testing.assert_allclose(w.forward(p), [[0, math.pi / 2, 1.0], [-math.pi / 2, 0, 2.5]],
                               atol=1e-14)
    rings = Wave((0, 0, 0), (1, 0, 0), amplitude=(0.3,), frequency=(2.0,), phase=(0.5,),
                 pattern="rings")
    out = rings.forward(np.array([[0.0, 3.0, 4.0]]))
    np.testing.assert_allclose(out, [[0.3 * math.sin(10.5), 3.0, 4.0]])
    tilted = Wave((0, 0, 0), (0, 0, 1), amplitude=(1.0, 0.0), frequency=(1.0, 1.0),
                  axis=(1, 0, 5))
    np.testing.assert_allclose(tilted.frame()[1], [1, 0, 0])


def test_weld_hand_values():
    w = Weld((0, 0, 0), (0, 0, 1), twist=math.pi / 2)
    out = w.forward(np.array([[1.0, 0, 1.0], [1.0, 0, -1.0], [1.0, 0, 0.0]]))
    np.testing.assert_allclose(out, [[0, 1, 1], [0, 1, -1], [1, 0, 0]], atol=1e-14)


def test_composition_order_matters_and_is_history_order():
    t1 = Line((0, 0, 0), (1, 0, 0), alpha=0.7, lam=0.3)
    t2 = Weld((0, 0, 0), (0, 0, 1), twist=1.5)
    p = RNG.uniform(-1, 1, size=(100, 3))
    got = NumpyBackend().deform([t1, t2], p)
    np.testing.assert_allclose(got, t2.forward(t1.forward(p)))
    assert not np.allclose(got, t1.forward(t2.forward(p)))
    np.testing.assert_allclose(NumpyBackend().inverse([t1, t2], got), p, atol=1e-12)


def test_birth_index_skips_earlier_tools():
    tools = TOOLS[:6]
    p = RNG.uniform(-1, 1, size=(60, 3))
    birth = np.repeat(np.arange(6), 10)
    got = NumpyBackend().deform(tools, p, birth=birth)
    for b in range(6):
        ref = p[birth == b]
        for tool in tools[b:]:
            ref = tool.forward(ref)
        np.testing.assert_allclose(got[birth == b], ref)
    np.testing.assert_array_equal(NumpyBackend().deform(tools, p, birth=np.full(60, 6)), p)
    with pytest.raises(ValueError):
        NumpyBackend().deform(tools, p, birth=np.full(60, 7))


@pytest.mark.parametrize(
    ("step", "field", "text"),
    [
        ({"type": "line", "point": [0, 0, 0], "direction": [0, 0, 0], "alpha": 1, "lambda": 0.5},
         "direction", "nonzero"),
        ({"type": "line", "point": [0, 0, 0], "direction": [0, 0, 1], "alpha": 1, "lambda": 1.5},
         "lambda", "must be in (0, 1) for exponential decay, got 1.5"),
        ({"type": "line", "point": [0, 0, 0], "direction": [0, 0, 1], "alpha": 1, "lambda": -1,
          "decay": "hyperbolic"}, "lambda", "> 0 for hyperbolic"),
        ({"type": "vortex", "point": [0, 0, 0], "direction": [0, 0, 1], "radius": 1, "alpha": 1,
          "lambda": 0.5, "decay": "hyperbolic"}, "decay", "exponential"),
        ({"type": "comb", "point": [0, 0, 0], "direction": [0, 0, 1], "alpha": 1, "lambda": 0.5,
          "spacing": 0}, "spacing", "> 0"),
        ({"type": "comb", "point": [0, 0, 0], "direction": [0, 0, 1], "alpha": 1, "lambda": 0.5,
          "spacing": 1, "layout": "rake", "spine": [0, 0, 3]}, "spine", "parallel"),
        ({"type": "wave", "point": [0, 0, 0], "direction": [0, 0, 1], "amplitude": [1],
          "frequency": [1, 1]}, "amplitude", "2 entries"),
        ({"type": "wave", "point": [0, 0, 0], "direction": [0, 0, 1], "amplitude": [1],
          "frequency": [1, 1], "pattern": "rings"}, "frequency", "1 entry"),
        ({"type": "weld", "point": [0, 0, 0], "direction": [0, 0, 1], "twist": float("nan")},
         "twist", "finite"),
        ({"type": "weld", "point": [0, 0], "direction": [0, 0, 1], "twist": 1}, "point", "3"),
        ({"type": "weld", "point": [0, 0, 0], "direction": [0, 0, 1]}, "twist", "missing"),
        ({"type": "weld", "point": [0, 0, 0], "direction": [0, 0, 1], "twist": 1, "twsit": 2},
         "twsit", "unknown"),
        ({"type": "stir"}, "type", "must be one of"),
        ({"type": "sphere", "center": [0, 0, 0], "radius": -1}, "radius", "> 0"),
        ({"type": "shell", "point": [0, 0, 0], "direction": [0, 0, 1], "radius": 1, "alpha": 1,
          "lambda": 0.5, "shape": "cubic"}, "shape", "spherical"),
    ],
)
def test_invalid_parameters_name_the_field(step, field, text):
    with pytest.raises(ToolError) as info:
        tool_from_dict(step)
    assert info.value.field == field
    assert text in str(info.value)


def test_tool_from_dict_round_trips_to_dict():
    for tool in TOOLS:
        again = tool_from_dict(tool.to_dict())
        assert again == tool


@pytest.mark.parametrize("tool", TOOLS, ids=_ids(TOOLS))
def test_at_strength_grows_from_identity_to_the_tool(tool):
    p = RNG.uniform(-1.5, 1.5, size=(300, 3))
    np.testing.assert_array_equal(tool.at_strength(1.0).forward(p), tool.forward(p))
    zero = tool.at_strength(0.0).forward(p)
    if isinstance(tool, SphereInsertion):  # a vanishing drop: radius 1e-3 of the original
        np.testing.assert_allclose(zero, p, atol=1e-6)
    else:
        np.testing.assert_allclose(zero, p, atol=1e-15)
    half = tool.at_strength(0.5).forward(p)
    moved_half = np.linalg.norm(half - p, axis=1).max()
    moved_full = np.linalg.norm(tool.forward(p) - p, axis=1).max()
    assert 0 < moved_half < moved_full


def test_huge_direction_components_normalise_without_overflow():
    line = Line((0, 0, 0), (1e308, 1e308, 1e308), alpha=1.0, lam=0.5)
    np.testing.assert_allclose(line.direction, np.full(3, 1 / math.sqrt(3)))
