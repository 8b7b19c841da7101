"""OpenCL backend (package ``opencl``) against the float64 numpy reference.

These tests need a working OpenCL device (CI runs PoCL's CPU device); they FAIL, never skip,
when there is none. The device is picked once per session, preferring PoCL (the portable
platform, like ``PYOPENCL_TEST=portable``), without any conftest.

Errors are measured relative to the bounding-box diagonal of the rest points and compared as
quantiles: near a vortex or shell axis ``1/d`` magnifies float32 rounding for every float32
implementation, so a few points are always worse than the bulk.
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

import opencl
import opencl.device as cldev
from app.backends import BackendError, resolve_backend
from app.bench import mixed_tools
from marble_core.evaluate import NumpyBackend
from marble_core.tools import Comb, Line, Shell, SphereInsertion, Tool, Vortex, Wave, Weld
from opencl import OpenCLBackend, OpenCLError, build_program, list_devices, pack_tools
from opencl.records import FIELDS, RECORD_SIZE, TYPE_CODES

REF = NumpyBackend()
A = (0.1, -0.2, 0.3)
M = (0.3, 0.5, 0.8)


# ---------------------------------------------------------------------------------------------
# fixtures and helpers


@pytest.fixture(scope="session")
def selector() -> str:
    """Selector of the PoCL device (or the first device); fails when OpenCL is unavailable."""
    devices = list_devices()
    if not devices:
        pytest.fail("no OpenCL device: the OpenCL tests need PoCL (pocl-binary-distribution)")
    portable = [d for d in devices if "portable" in d.platform.lower()]
    return (portable or devices)[0].selector


@pytest.fixture(scope="session")
def vector(selector: str) -> OpenCLBackend:
    return OpenCLBackend(selector, variant="vector")


@pytest.fixture(scope="session")
def scalar(selector: str) -> OpenCLBackend:
    return OpenCLBackend(selector, variant="scalar")


@pytest.fixture(params=["vector", "scalar"])
def backend(request: pytest.FixtureRequest) -> OpenCLBackend:
    return request.getfixturevalue(request.param)


def points(n: int, seed: int = 0) -> np.ndarray:
    """Points filling a box around the tools (off the unit sphere too)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.5, 1.5, (n, 3))


def rel_errors(ref: np.ndarray, got: np.ndarray, rest: np.ndarray) -> np.ndarray:
    diag = float(np.linalg.norm(rest.max(axis=0) - rest.min(axis=0))) if len(rest) > 1 else 1.0
    return np.linalg.norm(ref - got, axis=1) / diag


def every_variant() -> list[Tool]:
    """Every tool type and variant, with both decay modes where allowed."""
    tools: list[Tool] = [SphereInsertion(center=A, radius=0.7)]
    for decay, lam in (("exponential", 0.3), ("hyperbolic", 0.4)):
        tools += [
            Line(A, M, alpha=0.8, lam=lam, decay=decay),
            Comb(A, M, alpha=0.5, lam=lam, decay=decay, spacing=0.6),
            Comb(A, M, alpha=0.5, lam=lam, decay=decay, spacing=0.6, layout="rake"),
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
        Wave(A, M, amplitude=(0.25,), frequency=(4.0,), phase=(0.3,), pattern="rings"),
        Weld(A, M, twist=2.0),
        Weld(A, (0, 0, 1), twist=-7.0),  # large angles: range reduction of sin/cos
        Line(A, M, alpha=0.5, lam=0.01),  # exp of large negative x * log(lambda)
    ]
    return tools


def _ids(tools: list[Tool]) -> list[str]:
    return [f"{i}-{t.type}-{getattr(t, 'layout', '')}{getattr(t, 'shape', '')}"
            f"{getattr(t, 'pattern', '')}-{getattr(t, 'decay', '')}" for i, t in enumerate(tools)]


VARIANTS = every_variant()


def _random_tool(j: int, rng: np.random.Generator) -> Tool:
    """Tool kind ``j % 11`` at a random place, with moderate random strength."""
    a = tuple(rng.uniform(-0.6, 0.6, 3))
    m = tuple(rng.normal(size=3))
    s = rng.uniform(0.5, 1.0)
    decay = "hyperbolic" if rng.random() < 0.4 else "exponential"
    lam = rng.uniform(0.2, 0.6)
    kind = j % 11
    if kind == 0:
        return SphereInsertion(a, 0.15 * s)
    if kind == 1:
        return Line(a, m, alpha=0.2 * s, lam=lam, decay=decay)
    if kind in (2, 3):
        layout = "rake" if kind == 3 else "concentric"
        spine = tuple(rng.normal(size=3)) if kind == 3 else None
        return Comb(a, m, alpha=0.1 * s, lam=lam, decay=decay, spacing=0.5, layout=layout,
                    spine=spine)
    if kind in (4, 5):
        shape = "cylindrical" if kind == 5 else "spherical"
        return Shell(a, m, radius=0.5, alpha=0.3 * s, lam=lam, decay=decay, shape=shape)
    if kind in (6, 7):
        shape = "cylindrical" if kind == 7 else "spherical"
        return Vortex(a, m, radius=0.5, alpha=0.3 * s, lam=lam, shape=shape)
    if kind == 8:
        return Wave(a, m, amplitude=(0.04 * s, 0.03), frequency=(4.0, 3.0), phase=(0.2, 1.0))
    if kind == 9:
        return Wave(a, m, amplitude=(0.04 * s,), frequency=(5.0,), pattern="rings")
    return Weld(a, m, twist=0.5 * s)


def random_tools(k: int, seed: int) -> list[Tool]:
    """``k`` random tools cycling through every type and variant (moderate strengths)."""
    rng = np.random.default_rng(seed)
    return [_random_tool(j, rng) for j in range(k)]


def float32_floor(tools: list[Tool], rest: np.ndarray, ref: np.ndarray) -> float:
    """99.9th percentile error of the float64 maps with positions rounded to float32 after
    every step: what any float32-position implementation can at best achieve."""
    p = rest.astype(np.float32).astype(np.float64)
    for tool in tools:
        p = tool.forward(p).astype(np.float32).astype(np.float64)
    return float(np.quantile(rel_errors(ref, p, rest), 0.999))


# ---------------------------------------------------------------------------------------------
# single tools, compositions, births


@pytest.mark.parametrize("tool", VARIANTS, ids=_ids(VARIANTS))
def test_every_tool_and_variant(backend: OpenCLBackend, tool: Tool) -> None:
    rest = points(20_000, seed=1)
    err = rel_errors(REF.deform([tool], rest), backend.deform([tool], rest), rest)
    assert np.quantile(err, 0.999) < 1e-6
    assert err.max() < 1e-5


@pytest.fixture
def launches(backend: OpenCLBackend, monkeypatch: pytest.MonkeyPatch) -> list[tuple[int, int]]:
    """The ``(k0, k1)`` of every kernel launch of ``backend`` during the test."""
    seen: list[tuple[int, int]] = []
    real = backend.launch

    def spy(layout, pos_in, pos_out, birth, records, k0, k1):  # type: ignore[no-untyped-def]
        seen.append((k0, k1))
        return real(layout, pos_in, pos_out, birth, records, k0, k1)

    monkeypatch.setattr(backend, "launch", spy)
    return seen


@pytest.mark.parametrize("tool", VARIANTS, ids=_ids(VARIANTS))
def test_every_tool_with_late_births(
    backend: OpenCLBackend, launches: list[tuple[int, int]], tool: Tool
) -> None:
    """Every tool alone and before a no-op step, with a third of the points born after the
    tool: those must not move (the per-group birth mask), the rest match the reference."""
    rest = points(20_000, seed=2)
    birth = (np.arange(len(rest)) % 3 == 0).astype(np.int32)
    noop = Weld(A, M, twist=0.0)
    ref = REF.deform([tool], rest, birth)
    one = backend.deform([tool], rest, birth)
    two = backend.deform([tool, noop], rest, birth)
    assert launches == [(0, 1), (0, 2)]
    for got in (one, two):
        err = rel_errors(ref, got, rest)
        assert np.quantile(err, 0.999) < 1e-6 and err.max() < 1e-5
        np.testing.assert_allclose(got[birth == 1], rest[birth == 1], rtol=0, atol=1e-6)
    moved = np.linalg.norm(ref - rest, axis=1) > 1e-3
    assert moved[birth == 0].any()


def test_single_disabled_record_copies(
    backend: OpenCLBackend, launches: list[tuple[int, int]]
) -> None:
    """Disabling the last step re-evaluates that one record from the checkpoint before it
    into a new buffer: with nothing applied, the kernel copies its input."""
    rest = points(10_000, seed=9)
    tools = random_tools(3, seed=4)
    ev = backend.evaluator(rest)
    ev.set_tools(tools)
    launches.clear()
    got = ev.set_tools(tools, [True, True, False])
    assert launches == [(2, 3)]
    np.testing.assert_array_equal(got, backend.deform(tools[:2], rest))


def test_sphere_at_its_centre(backend: OpenCLBackend) -> None:
    tool = SphereInsertion(center=(0.25, 0.5, -0.125), radius=0.5)
    rest = np.array([[0.25, 0.5, -0.125], [1.0, 1.0, 1.0]])
    got = backend.deform([tool], rest)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, REF.deform([tool], rest), atol=1e-6)


@pytest.mark.parametrize("k", [1, 10, 50])
@pytest.mark.parametrize("seed", [0, 1])
def test_random_compositions(backend: OpenCLBackend, k: int, seed: int) -> None:
    tools = random_tools(k, seed=100 * k + seed)
    rest = points(20_000, seed=seed)
    ref = REF.deform(tools, rest)
    err = rel_errors(ref, backend.deform(tools, rest), rest)
    assert np.quantile(err, 0.999) <= 1e-5
    assert np.quantile(err, 0.5) <= 1e-6


def test_benchmark_mix_at_the_float32_floor(vector: OpenCLBackend) -> None:
    """``app.bench.mixed_tools(50)`` is so strongly stretching that rounding positions to
    float32 after every step already costs ~2e-5 of the diagonal; the kernel stays within a
    small factor of that floor (and at 1e-5 for 10 tools)."""
    rest = points(20_000, seed=3) * 0.8
    for k, bound in ((10, 1e-5), (50, None)):
        tools = mixed_tools(k, seed=3)
        ref = REF.deform(tools, rest)
        q = float(np.quantile(rel_errors(ref, vector.deform(tools, rest), rest), 0.999))
        assert q <= (bound if bound is not None else 3.0 * float32_floor(tools, rest, ref))


@pytest.mark.parametrize("pattern", ["mixed", "interleaved", "late", "all-late"])
def test_birth_indices(backend: OpenCLBackend, pattern: str) -> None:
    tools = random_tools(12, seed=7)
    rest = points(30_001, seed=2)
    n, k = len(rest), len(tools)
    rng = np.random.default_rng(5)
    birth = {
        "mixed": rng.integers(0, k + 1, n),
        "interleaved": np.where(np.arange(n) % 2 == 0, 0, k // 2),
        "late": np.full(n, k - 1),
        "all-late": np.full(n, k),
    }[pattern].astype(np.int32)
    ref = REF.deform(tools, rest, birth)
    got = backend.deform(tools, rest, birth)
    assert np.quantile(rel_errors(ref, got, rest), 0.999) <= 1e-6
    if pattern == "all-late":
        np.testing.assert_allclose(got, rest, rtol=0, atol=1e-6)


@pytest.mark.parametrize("n", [1, 7, 1000, 1_000_003])
def test_sizes_not_multiple_of_lanes(backend: OpenCLBackend, n: int) -> None:
    tools = [Weld(A, M, twist=1.5)] if n > 10_000 else random_tools(11, seed=n)
    rest = points(n, seed=n % 97)
    err = rel_errors(REF.deform(tools, rest), backend.deform(tools, rest), rest)
    assert err.shape == (n,)
    assert err.max() < 1e-5


def test_empty_input_and_empty_history(backend: OpenCLBackend) -> None:
    out = backend.deform(random_tools(3, seed=0), np.zeros((0, 3)))
    assert out.shape == (0, 3) and out.dtype == np.float64
    rest = points(100)
    np.testing.assert_allclose(backend.deform([], rest), rest, atol=1e-6)
    with pytest.raises(ValueError):
        backend.deform([], np.zeros((4, 2)))
    with pytest.raises(ValueError):
        backend.deform(random_tools(2, 0), rest, np.full(100, 3))


def test_backend_attributes(vector: OpenCLBackend, scalar: OpenCLBackend) -> None:
    assert vector.name == scalar.name == "opencl"
    assert isinstance(vector.device_name, str) and vector.device_name
    assert vector.variant == "vector" and scalar.variant == "scalar"
    assert 0.0 < vector.build_seconds < 60.0
    auto = OpenCLBackend(vector.device)
    assert auto.variant == ("vector" if vector.device.type & cl.device_type.CPU else "scalar")


# ---------------------------------------------------------------------------------------------
# record buffer


def test_records_layout_and_enabled_flag() -> None:
    tools = [Comb(A, M, 0.5, 0.3, spacing=0.25, layout="rake", spine=(1, 0, 0)),
             Wave(A, M, amplitude=(0.1, 0.2), frequency=(1.0, 2.0)),
             Line(A, M, 0.5, 2.0, decay="hyperbolic")]
    rec = pack_tools(tools, [True, False, True], origin=(0.1, 0.0, 0.0))
    assert rec.shape == (3, RECORD_SIZE) and rec.dtype == np.float32
    assert rec[:, FIELDS["TYPE"]].tolist() == [TYPE_CODES["comb"], TYPE_CODES["wave"],
                                               TYPE_CODES["line"]]
    assert rec[:, FIELDS["ENABLED"]].tolist() == [1.0, 0.0, 1.0]
    np.testing.assert_allclose(rec[0, FIELDS["AX"]:FIELDS["AX"] + 3], (0.0, -0.2, 0.3), atol=1e-7)
    n_prime, b = tools[0].rake_frame()
    np.testing.assert_allclose(rec[0, FIELDS["UX"]:FIELDS["UX"] + 3], n_prime, atol=1e-7)
    np.testing.assert_allclose(rec[0, FIELDS["VX"]:FIELDS["VX"] + 3], b, atol=1e-7)
    assert rec[0, FIELDS["LAM"]] == pytest.approx(np.log(0.3))
    assert rec[2, FIELDS["LAM"]] == pytest.approx(2.0) and rec[2, FIELDS["DECAY"]] == 1.0
    n, u, v = tools[1].frame()
    np.testing.assert_allclose(rec[1, FIELDS["VX"]:FIELDS["VX"] + 3], v, atol=1e-7)
    with pytest.raises(TypeError):
        pack_tools([object()])  # type: ignore[list-item]


def test_record_projections_follow_the_origin() -> None:
    """Packed once per tool and shifted per call: every projection ``(P - o) . F + F_O(o)`` of
    a world point P is the same for any origin o (modulo the period where the kernel uses
    one: the rake's tines 1, the planar wave's sines 2), and A is the tool point minus o."""
    tools = random_tools(40, seed=5) + [Comb(A, M, 0.5, 0.3, spacing=0.25, layout="rake",
                                             spine=(1, 0, 0))]
    world = np.array([0.7, -0.4, 1.9])
    origins = [np.zeros(3), np.array([0.3, -1.2, 2.5]), np.array([-4.0, 0.5, 0.25])]
    packs = [pack_tools(tools, origin=o).astype(np.float64) for o in origins]
    for name in ("FU", "FV", "FM"):
        x = FIELDS[name + "X"]
        for o, rec in zip(origins, packs, strict=True):
            has = np.array([name != "FM" or t.type in ("shell", "vortex", "weld") for t in tools])
            proj = ((world - o) * rec[:, x:x + 3]).sum(axis=1) + rec[:, x + 3]
            base = ((world - origins[0]) * packs[0][:, x:x + 3]).sum(axis=1) + packs[0][:, x + 3]
            d = (proj - base)[has]
            np.testing.assert_allclose(d - np.rint(d), 0.0, atol=2e-5)
    for o, rec in zip(origins, packs, strict=True):
        for t, row in zip(tools, rec, strict=True):
            anchor = t.center if isinstance(t, SphereInsertion) else t.point
            np.testing.assert_allclose(row[FIELDS["AX"]:FIELDS["AX"] + 3],
                                       np.asarray(anchor) - o, atol=2e-6)
    # A second packing (the per-tool cache) gives the same rows, alone or in any order.
    again = pack_tools(tools[::-1], origin=origins[1])[::-1]
    assert np.array_equal(again, pack_tools(tools, origin=origins[1]))


def test_a_history_packs_as_its_tools_one_by_one() -> None:
    """The stacked packing of a whole history equals each tool's own record (float64 before
    the cast, bit for bit), for origins far and near, disabled steps, and histories that share
    tools; the IEEE remainder of the periodic offsets equals ``math.remainder``, ties included."""
    import math

    from opencl.records import _remainder, pack_tool

    tools = random_tools(60, seed=8) + [Comb(A, M, 0.5, 0.3, spacing=0.25, layout="rake",
                                             spine=(1, 0, 0))]
    enabled = [i % 4 != 2 for i in range(len(tools))]
    for o in (np.zeros(3), np.array([123.25, -7.5, 0.125]), np.array([-0.3, 0.9, 40.0])):
        for history, on in ((tools, enabled), (tools[5:30], enabled[5:30])):
            want = np.array([pack_tool(t, enabled=e, origin=o) for t, e in zip(history, on,
                                                                               strict=True)])
            assert np.array_equal(pack_tools(history, on, origin=o), want.astype(np.float32))
    x = np.array([2.5, -2.5, 3.5, 1.0, 7.25, -1e9 + 0.3, 0.0, 5.0, 3.0, -3.0])
    p = np.array([2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 1.0, 2.0, 2.0, 2.0])
    assert [float(v) for v in _remainder(x, p)] == [math.remainder(a, b) for a, b in zip(x, p,
                                                                                     strict=True)]


def test_disabled_records_are_skipped(backend: OpenCLBackend) -> None:
    tools = random_tools(10, seed=11)
    enabled = [i % 3 != 1 for i in range(10)]
    rest = points(20_000, seed=4)
    birth = np.random.default_rng(1).integers(0, 11, len(rest)).astype(np.int32)
    ev = backend.evaluator(rest, birth)
    got = ev.set_tools(tools, enabled)
    ref_ev = REF.evaluator(rest, birth)
    ref = ref_ev.set_tools(tools, enabled)
    assert np.quantile(rel_errors(ref, got, rest), 0.999) <= 1e-6
    # without births, disabling equals dropping the steps
    kept = [t for t, on in zip(tools, enabled, strict=True) if on]
    np.testing.assert_allclose(REF.evaluator(rest).set_tools(tools, enabled),
                               REF.deform(kept, rest), rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# extra points and incremental evaluation


def test_extra_points_through_the_history(backend: OpenCLBackend) -> None:
    tools = random_tools(15, seed=3)
    rest = points(5_000, seed=5)
    ev = backend.evaluator(rest)
    ev.set_tools(tools)
    extra = points(3_001, seed=6) * 0.5
    birth = np.random.default_rng(2).integers(0, 16, len(extra)).astype(np.int32)
    ref = REF.deform(tools, extra, birth)
    assert np.quantile(rel_errors(ref, ev.evaluate_points(extra, birth), extra), 0.999) < 1e-6
    assert np.quantile(rel_errors(ref, backend.deform(tools, extra, birth), extra), 0.999) < 1e-6
    assert ev.evaluate_points(np.zeros((0, 3))).shape == (0, 3)


@pytest.fixture(params=["numpy", "vector", "scalar"])
def any_backend(request: pytest.FixtureRequest) -> NumpyBackend | OpenCLBackend:
    return REF if request.param == "numpy" else request.getfixturevalue(request.param)


def test_incremental_edits(any_backend: NumpyBackend | OpenCLBackend) -> None:
    be = any_backend
    rest = points(20_000, seed=8)
    birth = np.random.default_rng(3).integers(0, 6, len(rest)).astype(np.int32)
    born_upto = np.cumsum(np.bincount(birth, minlength=21))
    tools = random_tools(20, seed=9)
    ev = be.evaluator(rest, birth, checkpoint_every=8)

    def full(ts: list[Tool]) -> np.ndarray:
        return be.deform(ts, rest, birth)

    out = ev.set_tools(tools)
    assert ev.last_update.start == 0 and ev.last_update.tools_evaluated == 20
    assert ev.last_update.tool_evals == int(born_upto[:20].sum())
    assert ev.checkpoint_steps == [0, 8, 16, 19, 20]
    np.testing.assert_array_equal(out, full(tools))

    # dragging the last step: exactly one tool evaluated, for the points born before it
    tools[-1] = Weld(A, M, twist=0.9)
    out = ev.set_tools(tools)
    u = ev.last_update
    assert (u.first_changed, u.start, u.tools_evaluated) == (19, 19, 1)
    assert u.tool_evals == int(born_upto[19]) == len(rest)
    np.testing.assert_array_equal(out, full(tools))

    # unchanged history: nothing evaluated
    np.testing.assert_array_equal(ev.set_tools(list(tools)), out)
    assert ev.last_update.tools_evaluated == 0

    # editing step 13 restarts at checkpoint 8
    tools[13] = Line(A, M, alpha=0.1, lam=0.5)
    out = ev.set_tools(tools)
    assert (ev.last_update.first_changed, ev.last_update.start) == (13, 8)
    assert ev.last_update.tools_evaluated == 12
    np.testing.assert_array_equal(out, full(tools))

    # appending evaluates the new step only; removing it evaluates nothing
    tools.append(Wave(A, M, amplitude=(0.05,), frequency=(3.0,), pattern="rings"))
    out = ev.set_tools(tools)
    assert (ev.last_update.start, ev.last_update.tools_evaluated) == (20, 1)
    np.testing.assert_array_equal(out, full(tools))
    out = ev.set_tools(tools[:-1])
    assert ev.last_update.tools_evaluated == 0
    np.testing.assert_array_equal(out, full(tools[:-1]))
    tools.pop()

    # toggling a step (enabled flag) restarts at the checkpoint before it
    enabled = [True] * 20
    enabled[17] = False
    out = ev.set_tools(tools, enabled)
    assert (ev.last_update.first_changed, ev.last_update.start) == (17, 16)
    assert ev.last_update.tools_evaluated == 3  # steps 16, 18, 19
    np.testing.assert_array_equal(out, be.evaluator(rest, birth).set_tools(tools, enabled))

    # positions before a step equal a full evaluation of the prefix
    for k in (0, 5, 8, 19):
        before = ev.positions_before(k)
        prefix = REF.evaluator(rest, np.minimum(birth, k)).set_tools(tools[:k], enabled[:k])
        assert np.quantile(rel_errors(prefix, before, rest), 0.999) < 1e-5
    with pytest.raises(IndexError):
        ev.positions_before(21)
    with pytest.raises(ValueError):
        ev.set_tools(tools[:3])  # births up to 5 need at least 5 steps


def test_incremental_matches_reference(vector: OpenCLBackend) -> None:
    rest = points(20_000, seed=12)
    tools = random_tools(30, seed=13)
    ev, ref_ev = vector.evaluator(rest), REF.evaluator(rest)
    for j in (29, 3, 17):
        tools[j] = random_tools(j + 1, seed=j)[j]
        got, ref = ev.set_tools(tools), ref_ev.set_tools(tools)
        assert ev.last_update == ref_ev.last_update
        assert np.quantile(rel_errors(ref, got, rest), 0.999) <= 1e-5


def test_checkpoint_memory_is_bounded() -> None:
    rest = points(500, seed=1)
    ev = REF.evaluator(rest, checkpoint_every=4, max_checkpoints=3)
    tools = random_tools(100, seed=2)
    ev.set_tools(tools)
    steps = ev.checkpoint_steps
    assert len(steps) <= 3 + 3 and steps[-2:] == [99, 100] and steps[0] == 0
    tools[60] = Weld(A, M, twist=0.1)
    np.testing.assert_array_equal(ev.set_tools(tools), REF.deform(tools, rest))
    assert 0 < ev.last_update.start <= 60


# ---------------------------------------------------------------------------------------------
# devices, selection, errors


def test_list_devices_and_selector_env(selector: str, monkeypatch: pytest.MonkeyPatch) -> None:
    devices = list_devices()
    assert any(d.selector == selector for d in devices)
    assert all(str(d).startswith(d.selector) for d in devices)
    monkeypatch.setenv("MARBLE_OPENCL", selector)
    be = OpenCLBackend()
    chosen = next(d for d in devices if d.selector == selector)
    assert be.device_name == chosen.name
    platform = selector.split(":")[0]
    monkeypatch.setenv("MARBLE_OPENCL", platform)
    assert OpenCLBackend().device_name == devices[
        [d.selector for d in devices].index(f"{platform}:0")].name
    # name substrings, for the platform part and the device part
    assert cldev.select_device(chosen.name[:6]).name.strip() == chosen.name
    assert cldev.select_device(f"{chosen.platform[:5]}:{chosen.name[:4]}").name.strip() \
        == chosen.name


@pytest.mark.parametrize("bad", ["99", "0:99", "no-such-device", "0:1:2", ":"])
def test_bad_selector_is_a_clear_error(bad: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MARBLE_OPENCL", bad)
    with pytest.raises(OpenCLError) as info:
        OpenCLBackend()
    message = str(info.value)
    assert "\n" not in message and "MARBLE_OPENCL" in message and repr(bad) in message
    with pytest.raises(BackendError) as info2:
        resolve_backend("opencl")
    assert "\n" not in str(info2.value)


def test_resolve_backend(selector: str, monkeypatch: pytest.MonkeyPatch) -> None:
    be, notice = resolve_backend("auto", selector)
    assert be.name == "opencl" and notice is None
    be, notice = resolve_backend("numpy", "ignored")
    assert be.name == "numpy" and notice is None
    with pytest.raises(BackendError):
        resolve_backend("cuda")
    # OpenCL made unavailable: auto falls back with a one-line notice, opencl fails clearly
    monkeypatch.setattr(cldev, "_platforms", lambda: [])
    be, notice = resolve_backend("auto")
    assert be.name == "numpy" and notice is not None and "\n" not in notice
    assert "numpy" in notice
    with pytest.raises(BackendError, match="no OpenCL platform"):
        resolve_backend("opencl")
    assert opencl.list_devices() == []


def test_kernel_build_failure_is_an_error_message(vector: OpenCLBackend) -> None:
    bad = "__kernel void f(__global float *x) { x[0] = undefined_symbol_marble; }"
    with pytest.raises(OpenCLError) as info:
        build_program(vector.context, bad)
    message = str(info.value)
    assert message.startswith("OpenCL kernel build failed")
    assert "undefined_symbol_marble" in message and "\n" not in message


def test_kernel_source_has_layout() -> None:
    src = opencl.kernel_source()
    assert "#define REC_SIZE 32" in src and "__kernel void deform_history" in src


@pytest.mark.parametrize("which", ["numpy", "opencl"])
def test_replay_reevaluates_without_changing_the_evaluator(which: str, vector: OpenCLBackend
                                                           ) -> None:
    """``replay`` (the benchmark's resident launch) runs the history and leaves the
    evaluator's checkpoints, buffers and results as they were."""
    be = NumpyBackend() if which == "numpy" else vector
    rng = np.random.default_rng(4)
    pts = rng.normal(size=(5000, 3))
    tools = mixed_tools(6, seed=2)
    ev = be.evaluator(pts, checkpoint_every=2)
    before = ev.set_tools(tools)
    steps = ev.checkpoint_steps
    for _ in range(4):
        ev.replay()
    assert ev.checkpoint_steps == steps
    np.testing.assert_array_equal(ev.set_tools(tools), before)
    np.testing.assert_allclose(before, NumpyBackend().deform(tools, pts), atol=1e-5)


# ---------------------------------------------------------------------------------------------
# the remesh worker's backend


def test_a_worker_backend_deforms_on_a_private_context_beside_the_shared_one(
        vector: OpenCLBackend) -> None:
    """The window's remesh worker deforms on OpenCL with a context, queue and kernel of its
    own (two threads must not share a kernel object); results as the shared backend's."""
    import threading

    from app.backends import WorkerBackend

    worker = WorkerBackend(vector)
    assert worker.name == "opencl"
    tools = random_tools(6, seed=3)
    rest = points(5_000, seed=2)
    birth = np.random.default_rng(0).integers(0, 3, len(rest)).astype(np.int32)
    ref = REF.deform(tools, rest, birth)
    out: dict[str, np.ndarray] = {}

    def run(name: str, backend: object) -> None:
        for _ in range(20):  # interleaved launches on both contexts
            out[name] = backend.deform(tools, rest, birth)  # type: ignore[attr-defined]

    threads = [threading.Thread(target=run, args=("worker", worker)),
               threading.Thread(target=run, args=("shared", vector))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert worker._opencl is not None and worker._opencl.context is not vector.context
    assert worker._opencl._kernel is not vector._kernel
    for name in ("worker", "shared"):
        assert np.quantile(rel_errors(ref, out[name], rest), 0.999) <= 1e-5, name


def test_a_worker_backend_goes_on_in_numpy_after_an_opencl_failure(
        vector: OpenCLBackend, monkeypatch: pytest.MonkeyPatch) -> None:
    from app.backends import WorkerBackend

    worker = WorkerBackend(vector)
    tools = random_tools(3, seed=5)
    rest = points(100, seed=4)
    worker.deform(tools, rest)

    def broken(*_: object, **__: object) -> None:
        raise cl.Error("CL_OUT_OF_RESOURCES")

    monkeypatch.setattr(worker._opencl, "deform", broken)
    got = worker.deform(tools, rest)
    assert worker.name == "numpy" and "CL_OUT_OF_RESOURCES" in (worker.failure or "")
    np.testing.assert_array_equal(got, REF.deform(tools, rest))  # the float64 reference
    assert WorkerBackend(REF).name == "numpy"


def test_the_window_remeshes_an_opened_session_as_the_command_line_does(
        vector: OpenCLBackend) -> None:
    """What the app shows is what ``info`` / ``render`` / ``export`` make: the window's first
    remesh of an opened session (its worker's backend on a private context) is the command
    line's ``remesh_scene`` on the same device, vertex for vertex."""
    from app.backends import WorkerBackend
    from app.demos import DEMO_SESSION
    from app.gui.engine import SceneEngine
    from app.gui.remesh_state import remesh_job
    from marble_core.scene import Scene
    from marble_core.scene_remesh import remesh_scene
    from marble_core.session import load_session

    # The rose: large enough that float32 and float64 deformations decide some edits apart
    # (a remesh on numpy gives 44,925 vertices there, on OpenCL 44,919).
    session = load_session(DEMO_SESSION)
    engine = SceneEngine(vector)
    engine.set_session(session)
    snapshot = engine.remesh_input()
    app_res = remesh_job(snapshot, WorkerBackend(vector))(lambda f, m: None, lambda: False)
    cli_res = remesh_scene(Scene.from_session(session), vector)
    assert app_res.splits > 0
    np.testing.assert_array_equal(app_res.faces, cli_res.faces)
    np.testing.assert_array_equal(app_res.rest, cli_res.rest)
