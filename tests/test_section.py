"""Exact cross sections (``marble_core.section``, ``opencl.section``, ``marble section``).

References are independent of the code under test: analytic areas of discs, annuli and chord
segments, exact rotation angles of a welded bar, closed-form forward maps (a walk back after a
forward evaluation must return the start), brute-force winding numbers and analytic inside
tests. Pixel areas are pixel counts times the pixel area. The OpenCL tests need a working
device (CI runs PoCL's CPU device); they fail, never skip, when there is none.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from marble_core.evaluate import NumpyBackend
from marble_core.mesh_io import read_mesh, write_mesh
from marble_core.primitives import icosphere
from marble_core.scene import Scene
from marble_core.section import (
    SectionHistory,
    inside_rest,
    plane_frame,
    plane_grid,
    section_history,
    section_image,
    section_owner,
    walk_back_numpy,
)
from marble_core.session import load_session, loads_session
from marble_core.tools import Comb, Line, Shell, SphereInsertion, Tool, Vortex, Wave, Weld
from marble_core.winding import WindingTree, winding_number

ROOT = Path(__file__).resolve().parents[1]
SESSIONS = sorted((ROOT / "assets" / "sessions").glob("*.marble.json"))
FIG5 = ROOT / "assets" / "sessions" / "fig5-weld.marble.json"
SPOT = ROOT / "tests" / "data" / "models" / "spot.obj"
RNG = np.random.default_rng(20261213)


# ---------------------------------------------------------------------------------------------
# helpers


def session(steps: list[dict], base_dir: Path | None = None) -> object:
    doc = {"format": "marble-session", "version": 1, "steps": steps}
    return loads_session(json.dumps(doc), base_dir=base_dir)


def sphere_obj(center=(0.0, 0.0, 0.0), radius=1.0, color="#ff0000", **extra) -> dict:
    return {"type": "object", "color": color,
            "shape": {"kind": "sphere", "center": list(center), "radius": radius}, **extra}


def owner_grid(source, point, normal, n=400, extent=1.25, backend=None):
    """Owners of an n x n section, pixel area, and the pixel centres (N, 3)."""
    pts, _ = plane_grid(point, normal, (n, n), extent)
    owner, rest = section_owner(source, pts, backend)
    return owner, rest, (2 * extent / n) ** 2, pts


def chord_area(a: float, b: float, radius: float) -> float:
    """Area of the part a <= x <= b of a disc of ``radius`` centred at x = 0."""
    def prim(x: float) -> float:
        x = min(max(x, -radius), radius)
        return x * math.sqrt(radius**2 - x**2) + radius**2 * math.asin(x / radius)

    return prim(b) - prim(a)


def every_tool() -> list[tuple[str, Tool]]:
    """One instance of every tool and variant."""
    a, m = (0.1, -0.2, 0.3), (0.3, 0.5, 0.8)
    return [
        ("sphere", SphereInsertion((0.2, 0.1, -0.1), 0.35)),
        ("line-exp", Line(a, m, 0.6, 0.3)),
        ("line-hyp", Line(a, m, 0.4, 0.5, decay="hyperbolic")),
        ("comb-concentric", Comb(a, m, 0.3, 0.4, spacing=0.35)),
        ("comb-rake", Comb(a, m, 0.3, 0.4, spacing=0.3, layout="rake", spine=(1, 0, 0))),
        ("comb-rake-hyp", Comb(a, m, 0.2, 0.3, decay="hyperbolic", spacing=0.3,
                               layout="rake", spine=(0, 1, 0))),
        ("shell-spherical", Shell(a, m, 0.6, 0.8, 0.4)),
        ("shell-cylindrical", Shell(a, m, 0.6, 0.8, 0.4, shape="cylindrical")),
        ("shell-hyp", Shell(a, m, 0.6, 0.5, 0.4, decay="hyperbolic")),
        ("vortex-spherical", Vortex(a, m, 0.6, 0.8, 0.4)),
        ("vortex-cylindrical", Vortex(a, m, 0.6, 0.8, 0.4, shape="cylindrical")),
        ("wave-eggcrate", Wave(a, m, (0.1, 0.05), (3.0, 5.0), (0.2, 0.4))),
        ("wave-rings", Wave(a, m, (0.1,), (6.0,), (0.3,), pattern="rings", axis=(1, 0, 0))),
        ("weld", Weld(a, m, 1.7)),
    ]


@pytest.fixture(scope="module")
def selector() -> str:
    from opencl import list_devices

    devices = list_devices()
    if not devices:
        pytest.fail("no OpenCL device: the OpenCL tests need PoCL (pocl-binary-distribution)")
    portable = [d for d in devices if "portable" in d.platform.lower()]
    return (portable or devices)[0].selector


@pytest.fixture(scope="module", params=["vector", "scalar"])
def walker(request: pytest.FixtureRequest, selector: str):
    from opencl.section import OpenCLSectionWalker

    return OpenCLSectionWalker(selector, variant=request.param)


# ---------------------------------------------------------------------------------------------
# the history and the plane


@pytest.mark.parametrize("path", SESSIONS, ids=lambda p: p.name.split(".")[0])
def test_history_matches_scene(path: Path) -> None:
    s = load_session(path)
    h = SectionHistory.from_session(s)
    scene = Scene.from_session(s)
    assert [(o.id, o.name, o.color, o.birth, o.step_index) for o in h.objects] == [
        (o.id, o.name, o.color, o.birth, o.step_index) for o in scene.objects
    ]
    assert [t.to_dict() for t in h.tools] == [t.to_dict() for t in scene.tools]
    np.testing.assert_allclose(h.bounds, scene.bounds)
    from_scene = section_history(scene)
    assert [o.birth for o in from_scene.objects] == [o.birth for o in h.objects]


def test_plane_grid_frame_and_spacing() -> None:
    n, u, v = plane_frame((0, 0, 2))
    np.testing.assert_allclose(n, (0, 0, 1))
    np.testing.assert_allclose(u, (0, 1, 0))  # z x x: the wave tool's rule
    np.testing.assert_allclose(v, (-1, 0, 0))
    pts, shape = plane_grid((1, 2, 3), (0, 0, 1), (8, 4), extent=2.0)
    assert shape == (4, 8) and pts.shape == (32, 3)
    grid = pts.reshape(4, 8, 3)
    np.testing.assert_allclose(grid[..., 2], 3.0)
    np.testing.assert_allclose(grid.mean(axis=(0, 1)), (1, 2, 3))
    np.testing.assert_allclose(grid[0, 1] - grid[0, 0], u * 1.0)  # shorter side 4 px spans 4
    np.testing.assert_allclose(grid[0, 0] - grid[1, 0], v * 1.0)  # row 0 is the top
    with pytest.raises(ValueError, match="nonzero"):
        plane_frame((0, 0, 0))


# ---------------------------------------------------------------------------------------------
# the backward walk: exact inverses, and the kernel against the float64 reference


@pytest.mark.parametrize("path", SESSIONS, ids=lambda p: p.name.split(".")[0])
def test_walk_back_inverts_forward_history(path: Path, selector: str) -> None:
    from opencl.section import OpenCLSectionWalker

    h = SectionHistory.from_session(load_session(path))
    lo, hi = h.bounds
    rest = RNG.uniform(lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo), (3000, 3))
    q = NumpyBackend().deform(h.tools, rest)
    back = walk_back_numpy(h.tools, q, [0])[0]
    np.testing.assert_allclose(back, rest, atol=1e-9 * h.diagonal)
    cl_back = OpenCLSectionWalker(selector).walk_back(h.tools, q, [0])[0]
    err = np.linalg.norm(cl_back - rest, axis=1) / h.diagonal
    assert np.quantile(err, 0.99) < 2e-5 and err.max() < 1e-3


@pytest.mark.parametrize("name,tool", every_tool(), ids=[n for n, _ in every_tool()])
def test_kernel_walk_matches_numpy_per_tool(name: str, tool: Tool, walker) -> None:
    q = RNG.uniform(-1.2, 1.2, (4000, 3))
    tools = [Weld((0, 0, 0), (0, 0, 1), 0.3), tool]
    stops = [2, 1, 0]
    ref = walk_back_numpy(tools, q, stops)
    got = walker.walk_back(tools, q, stops)
    assert got.shape == ref.shape == (3, 4000, 3)
    np.testing.assert_allclose(got[0], q, atol=3e-7)  # stop 2: nothing undone (float32)
    err = np.linalg.norm(got - ref, axis=2)
    if name == "sphere":  # cbrt(d^3 - r^3) is ill-conditioned at the drop's surface
        d = np.linalg.norm(q - np.asarray(tool.center), axis=1)
        err = err[:, d > tool.radius * 1.02]
    assert np.quantile(err, 0.999) < 2e-5 and err.max() < 2e-4


def test_kernel_skips_nothing_and_handles_long_histories(walker) -> None:
    tools = [t for _, t in every_tool()] * 3
    q = RNG.uniform(-1.0, 1.0, (3000, 3))
    stops = [len(tools), 30, 17, 17, 5, 0]
    ref = walk_back_numpy(tools, q, stops)
    got = walker.walk_back(tools, q, stops)
    err = np.linalg.norm(got - ref, axis=2)
    assert np.median(err) < 1e-5 and np.quantile(err, 0.99) < 1e-3


def test_stops_are_validated() -> None:
    with pytest.raises(ValueError, match="non-increasing"):
        walk_back_numpy([Weld((0, 0, 0), (0, 0, 1), 1.0)], np.zeros((1, 3)), [0, 1])
    with pytest.raises(ValueError, match="lie in"):
        walk_back_numpy([], np.zeros((1, 3)), [1])


# ---------------------------------------------------------------------------------------------
# analytic areas


def test_sphere_disc_area_and_weld_perpendicular_to_plane() -> None:
    r = 1.0
    owner, _, px, _ = owner_grid(session([sphere_obj(radius=r)]), (0, 0, 0), (0, 0, 1))
    assert (owner == 0).sum() * px == pytest.approx(math.pi * r**2, rel=0.01)
    # a weld about an off-centre axis along z rotates the slice z = h rigidly about (0.3, 0)
    h, c, a = 0.4, 1.3, np.array([0.3, 0.0])
    s = session([sphere_obj(radius=r),
                 {"type": "weld", "point": [0.3, 0, 0], "direction": [0, 0, 1], "twist": c}])
    owner, _, px, pts = owner_grid(s, (0.3, 0, h), (0, 0, 1), extent=1.6)
    inside = owner == 0
    assert inside.sum() * px == pytest.approx(math.pi * (r**2 - h**2), rel=0.01)
    phi = c * h
    rot = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    centre = a + rot @ (np.zeros(2) - a)
    np.testing.assert_allclose(pts[inside, :2].mean(axis=0), centre, atol=5e-3)


@pytest.mark.parametrize("z", [0.0, 0.35, -0.7])
def test_welded_bar_keeps_its_section_and_turns_by_c_z(z: float) -> None:
    sx, sy, c = 0.6, 0.3, 1.1
    s = session([
        {"type": "object", "color": "#3355aa",
         "shape": {"kind": "box", "center": [0, 0, 0], "size": [sx, sy, 2.0]}},
        {"type": "weld", "point": [0, 0, 0], "direction": [0, 0, 1], "twist": c},
    ])
    owner, _, px, pts = owner_grid(s, (0, 0, z), (0, 0, 1), extent=0.4)
    inside = owner == 0
    assert inside.sum() * px == pytest.approx(sx * sy, rel=0.01)
    xy = pts[inside, :2] - pts[inside, :2].mean(axis=0)
    mu20, mu02, mu11 = (xy[:, 0] ** 2).mean(), (xy[:, 1] ** 2).mean(), (xy[:, 0] * xy[:, 1]).mean()
    angle = 0.5 * math.atan2(2 * mu11, mu20 - mu02)  # long side (x at rest) direction
    assert angle == pytest.approx(c * abs(z), abs=0.01)


def _stripe_areas(owner_rest_px, radius: float, period: float, ncolors: int) -> tuple:
    owner, rest, px = owner_rest_px
    k = np.mod(np.floor(rest[owner == 0, 0] / period), ncolors).astype(int)
    got = np.bincount(k, minlength=ncolors) * px
    want = np.zeros(ncolors)
    for j in range(-int(radius / period) - 2, int(radius / period) + 2):
        want[j % ncolors] += chord_area(j * period, (j + 1) * period, radius)
    return got, want


def test_striped_sphere_stripe_areas_before_and_after_weld() -> None:
    pattern = {"kind": "stripes", "axis": [1, 0, 0], "period": 0.3,
               "colors": ["#111111", "#888888", "#eeeeee"]}
    base = [sphere_obj(radius=1.0, pattern=pattern)]
    owner, rest, px, _ = owner_grid(session(base), (0, 0, 0), (0, 0, 1))
    got, want = _stripe_areas((owner, rest, px), 1.0, 0.3, 3)
    np.testing.assert_allclose(got, want, rtol=0.01)
    # colours come from the pattern: the image shows the three colours with these areas
    img = section_image(session(base), (0, 0, 0), (0, 0, 1), (400, 400), extent=1.25)
    counts = [(img == np.array(rgb)).all(axis=2).sum() * px
              for rgb in ((17, 17, 17), (136, 136, 136), (238, 238, 238))]
    np.testing.assert_allclose(counts, want, rtol=0.01)
    # a weld about the plane normal turns the slice z = 0.5 rigidly: same chord areas
    h = 0.5
    welded = base + [{"type": "weld", "point": [0, 0, 0], "direction": [0, 0, 1], "twist": 2.0}]
    owner, rest, px, _ = owner_grid(session(welded), (0, 0, h), (0, 0, 1))
    got, want = _stripe_areas((owner, rest, px), math.sqrt(1 - h * h), 0.3, 3)
    np.testing.assert_allclose(got, want, rtol=0.015)


def test_drop_disc_and_pushed_ring() -> None:
    big, small = 1.0, 0.5
    s = session([sphere_obj(radius=big),
                 {"type": "sphere", "center": [0, 0, 0], "radius": small, "color": "#00ff00"}])
    owner, rest, px, _ = owner_grid(s, (0, 0, 0), (0, 0, 1), extent=1.25)
    outer = (big**3 + small**3) ** (1 / 3)
    assert (owner == 1).sum() * px == pytest.approx(math.pi * small**2, rel=0.01)
    assert (owner == 0).sum() * px == pytest.approx(math.pi * (outer**2 - small**2), rel=0.01)
    # the drop's rest point is the point itself; the ring's rest points fill the old disc
    pts, _ = plane_grid((0, 0, 0), (0, 0, 1), (400, 400), 1.25)
    np.testing.assert_allclose(rest[owner == 1], pts[owner == 1])
    assert np.linalg.norm(rest[owner == 0], axis=1).max() <= big + 1e-12


def test_drop_agrees_between_backends(walker) -> None:
    s = session([sphere_obj(radius=1.0),
                 {"type": "sphere", "center": [0.3, 0.1, 0], "radius": 0.5},
                 {"type": "sphere", "center": [-0.5, -0.2, 0], "radius": 0.4}])
    ref, _, _, _ = owner_grid(s, (0, 0, 0), (0, 0, 1), n=300)
    got, _, _, _ = owner_grid(s, (0, 0, 0), (0, 0, 1), n=300, backend=walker)
    assert (ref == got).mean() >= 0.995


def test_later_objects_win_and_disabled_steps_are_skipped() -> None:
    steps = [sphere_obj((-0.3, 0, 0), 0.6, "#ff0000"), sphere_obj((0.3, 0, 0), 0.6, "#0000ff")]
    owner, _, px, pts = owner_grid(session(steps), (0, 0, 0), (0, 0, 1), n=200, extent=1.0)
    both = (np.linalg.norm(pts - (-0.3, 0, 0), axis=1) < 0.55) & (
        np.linalg.norm(pts - (0.3, 0, 0), axis=1) < 0.55)
    assert both.any() and np.all(owner[both] == 1)
    # a disabled object is not there; a disabled weld does nothing
    weld = {"type": "weld", "point": [0, 0, 0], "direction": [0, 0, 1], "twist": 3.0}
    off = session([steps[0], {**weld, "enabled": False}, {**steps[1], "enabled": False}])
    owner_off, _, _, _ = owner_grid(off, (0, 0, 0.2), (0, 0, 1), n=100, extent=1.0)
    plain, _, _, _ = owner_grid(session([steps[0]]), (0, 0, 0.2), (0, 0, 1), n=100, extent=1.0)
    np.testing.assert_array_equal(owner_off, plain)


def test_background_and_no_objects() -> None:
    img = section_image(session([]), (0, 0, 0), (1, 1, 1), (32, 16), background="#102030")
    assert img.shape == (16, 32, 3) and np.all(img == (16, 32, 48))


# ---------------------------------------------------------------------------------------------
# imported meshes: generalized winding numbers


@pytest.fixture(scope="module")
def sphere_mesh(tmp_path_factory: pytest.TempPathFactory) -> Path:
    v, f = icosphere((0.1, 0.0, 0.0), 1.0, 0.12)
    path = tmp_path_factory.mktemp("mesh") / "ball.obj"
    write_mesh(path, v, f)
    return path


def test_winding_tree_matches_exact_sum(sphere_mesh: Path) -> None:
    m = read_mesh(sphere_mesh)
    q = RNG.uniform(-1.6, 1.6, (3000, 3))
    exact = winding_number(m.vertices, m.faces, q)
    fast = WindingTree(m.vertices, m.faces)(q)
    assert np.abs(fast - exact).max() < 0.02
    r = np.linalg.norm(q - (0.1, 0, 0), axis=1)
    np.testing.assert_allclose(exact[r < 0.95], 1.0, atol=1e-9)
    np.testing.assert_allclose(exact[r > 1.05], 0.0, atol=1e-9)


def test_winding_tree_on_spot(tmp_path: Path) -> None:
    m = read_mesh(SPOT)
    lo, hi = m.vertices.min(axis=0), m.vertices.max(axis=0)
    q = RNG.uniform(lo, hi, (1500, 3))
    exact = winding_number(m.vertices, m.faces, q)
    fast = WindingTree(m.vertices, m.faces)(q)
    assert np.abs(fast - exact).max() < 0.05
    assert np.array_equal(np.abs(fast) > 0.5, np.abs(exact) > 0.5)


def test_mesh_section_matches_analytic_sphere(sphere_mesh: Path) -> None:
    s = session([{"type": "object", "color": "#aa7700",
                  "shape": {"kind": "mesh", "path": str(sphere_mesh)}},
                 {"type": "weld", "point": [0, 0, 0], "direction": [0, 1, 0], "twist": 0.8}])
    owner, rest, px, pts = owner_grid(s, (0, 0.2, 0), (0, 1, 0), n=160, extent=1.2)
    # the weld turns the slice y = 0.2 about the y axis: the analytic owner is the rest ball
    rest_pts = walk_back_numpy(section_history(s).tools, pts, [0])[0]
    analytic = np.linalg.norm(rest_pts - (0.1, 0, 0), axis=1) <= 1.0
    wrong = (owner == 0) != analytic
    dist = np.abs(np.linalg.norm(rest_pts - (0.1, 0, 0), axis=1) - 1.0)
    sagitta = 0.12**2 / 2  # tessellation error bound of the icosphere (edge <= 0.12)
    assert np.all(dist[wrong] < sagitta)
    assert wrong.mean() < 0.01
    obj = section_history(s).objects[0]
    sub = rest_pts[::7]
    np.testing.assert_array_equal(inside_rest(obj, sub), inside_rest(obj, sub, exact=True))


# ---------------------------------------------------------------------------------------------
# OpenCL against numpy on the Fig. 5 session


def test_fig5_section_agrees_between_backends(walker) -> None:
    h = SectionHistory.from_session(load_session(FIG5))
    pts, _ = plane_grid((4.2, 0, 0), (0, 0, 1), (256, 192), 0.5 * h.diagonal)
    o_ref, r_ref = section_owner(h, pts)
    o_cl, r_cl = section_owner(h, pts, walker)
    assert (o_ref >= 0).sum() > 1000
    assert (o_ref == o_cl).mean() >= 0.995
    img_ref = section_image(h, (8.4, 0, 0), (0, 0, 1), (96, 320), extent=0.3)
    img_cl = section_image(h, (8.4, 0, 0), (0, 0, 1), (96, 320), extent=0.3, backend=walker)
    assert (img_ref == img_cl).all(axis=2).mean() >= 0.995


def test_fig5_zero_twist_bar_shows_straight_layers() -> None:
    """The untwisted bar (created last) cut through its axis: layers of 0.05 along the bar."""
    h = SectionHistory.from_session(load_session(FIG5))
    img = section_image(h, (0, 0, 0), (0, 0, 1), (64, 256), extent=0.2)
    # image right is +y (the layer axis), up is -x (the bar axis): every row is the same
    bar = img[32:224]
    assert np.all(bar == bar[0])
    pixel = 0.4 / 64
    y = (np.arange(64) + 0.5 - 32) * pixel
    dark = (bar[0] == (0x3B, 0x3F, 0x46)).all(axis=1)
    inside = np.abs(y) <= 0.16
    np.testing.assert_array_equal(dark[inside], (np.floor(y[inside] / 0.05) % 2) == 1)


# ---------------------------------------------------------------------------------------------
# the command line


def run_cli(argv: list[str]) -> int:
    """``marble`` with ``argv``."""
    from app.cli import main

    return main(argv)


@pytest.fixture
def ball_session(tmp_path: Path) -> Path:
    path = tmp_path / "ball.marble.json"
    path.write_text(json.dumps({"format": "marble-session", "version": 1, "steps": [
        sphere_obj(radius=1.0, color="#ff0000"),
        {"type": "weld", "point": [0, 0, 0], "direction": [0, 0, 1], "twist": 1.0},
    ]}))
    return path


@pytest.mark.parametrize("backend", ["numpy", "opencl", "auto"])
def test_cli_writes_section(ball_session: Path, tmp_path: Path, backend: str, capsys) -> None:
    out = tmp_path / "slice.png"
    code = run_cli(["section", str(ball_session), "--plane", "0,0,0,0,0,1", "-o", str(out),
                    "--size", "120x80", "--extent", "1.25", "--background", "#00ff00",
                    "--backend", backend])
    assert code == 0, capsys.readouterr().err
    img = np.asarray(Image.open(out))
    assert img.shape == (80, 120, 3)
    assert tuple(img[0, 0]) == (0, 255, 0) and tuple(img[40, 60]) == (255, 0, 0)
    red = (img == (255, 0, 0)).all(axis=2).sum() * (2.5 / 80) ** 2
    assert red == pytest.approx(math.pi, rel=0.03)
    assert "wrote" in capsys.readouterr().out


def test_cli_default_extent_and_negative_plane(ball_session: Path, tmp_path: Path) -> None:
    out = tmp_path / "slice.png"
    assert run_cli(["section", str(ball_session), "--plane=-0.0,0,0,0,-1,0", "-o", str(out),
                    "--size", "64x64", "--backend", "numpy"]) == 0
    img = np.asarray(Image.open(out))
    # default L = half the diagonal sqrt(12) / 2: the disc of radius 1 covers pi / (2L)^2
    frac = (img == (255, 0, 0)).all(axis=2).mean()
    assert frac == pytest.approx(math.pi / 12, rel=0.05)


@pytest.mark.parametrize("args,needle", [
    (["--plane", "0,0,0,0,0,0"], "nonzero"),
    (["--plane", "0,0,0,1,0"], "6 comma-separated"),
    (["--plane", "0,0,0,1,0,x"], "6 numbers"),
    (["--plane", "0,0,0,1,0,nan"], "finite"),
    (["--plane", "0,0,0,0,0,1", "--size", "10x10"], "[16, 8192]"),
    (["--plane", "0,0,0,0,0,1", "--size", "big"], "WIDTHxHEIGHT"),
    (["--plane", "0,0,0,0,0,1", "--extent", "-1"], "positive"),
    (["--plane", "0,0,0,0,0,1", "--background", "red"], "#rrggbb"),
    (["--plane", "0,0,0,0,0,1", "--background", "#12345g"], "#rrggbb"),
    ([], "--plane"),
])
def test_cli_bad_arguments_exit_2_with_one_line(
    ball_session: Path, tmp_path: Path, args: list[str], needle: str, capsys
) -> None:
    code = run_cli(["section", str(ball_session), "-o", str(tmp_path / "s.png"), *args])
    err = capsys.readouterr().err
    assert code == 2
    assert needle in err and len(err.strip().splitlines()) == 1


def test_cli_output_errors(ball_session: Path, tmp_path: Path, capsys) -> None:
    base = ["section", str(ball_session), "--plane", "0,0,0,0,0,1", "--backend", "numpy",
            "--size", "32x32"]
    assert run_cli([*base, "-o", str(tmp_path / "s.jpg")]) == 2
    assert run_cli([*base, "-o", str(tmp_path / "missing" / "s.png")]) == 1
    bad = tmp_path / "bad.marble.json"
    bad.write_text('{"format": "marble-session", "version": 1, "steps": [{"type": "blob"}]}')
    assert run_cli(["section", str(bad), "--plane", "0,0,0,0,0,1", "-o",
                    str(tmp_path / "s.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("marble: ") for line in err)
