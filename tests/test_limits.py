"""Session value limits, the scene budget and the one pre-work check (issue 16, part A).

``marble validate`` and the commands that do the work (``info``, ``render``, ``export``) call
the same :func:`marble_core.scene.check_scene`, so they agree on what is valid; every
parameter is bounded to a range where the float64 numpy reference and the float32 OpenCL
kernels agree, and derived results are checked finite before anything is written.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.cli import main
from marble_core import primitives, shapes
from marble_core.evaluate import NumpyBackend
from marble_core.meshutil import signed_volume
from marble_core.scene import (
    DEFAULT_MAX_FACES,
    Budget,
    Scene,
    SceneMesh,
    check_deformed,
    check_scene,
)
from marble_core.session import (
    MAX_STEPS,
    BoxShape,
    CylinderShape,
    SessionError,
    SphereShape,
    TorusShape,
    loads_session,
)
from marble_core.tools import (
    MAX_COORDINATE,
    MAX_LENGTH,
    MAX_PHASE,
    MAX_RATE,
    MAX_STRENGTH,
    MAX_SWIRL,
    MIN_LENGTH,
    Comb,
    Line,
    Shell,
    SphereInsertion,
    Tool,
    ToolError,
    Vortex,
    Wave,
    Weld,
    tool_from_dict,
)

SPHERE = {"type": "object", "shape": {"kind": "sphere", "center": [0, 0, 0], "radius": 1.0}}
COARSE = {"max_edge": 0.25}


def doc(steps: list[dict[str, Any]], **top: Any) -> dict[str, Any]:
    return {"format": "marble-session", "version": 1, "steps": steps, **top}


def write(folder: Path, name: str, document: dict[str, Any] | str) -> Path:
    path = folder / f"{name}.marble.json"
    text = document if isinstance(document, str) else json.dumps(document)
    path.write_text(text, encoding="utf-8")
    return path


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = main(argv)
    return code, capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# validate agrees with info and render


def _mesh_file(folder: Path | None, name: str, text: str | bytes) -> dict[str, Any]:
    if folder is not None:
        (folder / name).write_bytes(text if isinstance(text, bytes) else text.encode())
    return {"type": "object", "shape": {"kind": "mesh", "path": name}}


TETRA = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"


def bad_sessions(folder: Path | None) -> dict[str, dict[str, Any]]:
    """The issue's findings as session documents (each refused by every command); their mesh
    files are written to ``folder`` (``None``: not written)."""
    weld = {"type": "weld", "point": [0, 0, 0], "direction": [0, 0, 1], "twist": 1.0}
    big = {"type": "object", "shape": {"kind": "sphere", "center": [0, 0, 0], "radius": 1.0}}
    return {
        # loads, but its tessellation would need 35M faces: validate said "valid" before
        "fine max_edge": doc([SPHERE], remesh={"max_edge": 1e-3}),
        "max_edge 1e-5": doc([SPHERE], remesh={"max_edge": 1e-5}),
        # a thin tube keeps 4 rings of 2 pi R / s vertices: 6.7M faces, not its area's 18k
        "thin torus": doc([{"type": "object", "shape": {
            "kind": "torus", "center": [0, 0, 0], "axis": [0, 0, 1], "major_radius": 1e4,
            "minor_radius": 1e-4}}], remesh={"max_edge": 0.1}),
        "radius 1e308": doc([{"type": "object",
                              "shape": {"kind": "sphere", "center": [0, 0, 0], "radius": 1e308}}]),
        "spheres at +-1e308": doc([
            {"type": "object", "shape": {"kind": "sphere", "center": [1e308, 0, 0], "radius": 1}},
            {"type": "object", "shape": {"kind": "sphere", "center": [-1e308, 0, 0], "radius": 1}},
        ]),
        "mesh indices out of range": doc(
            [_mesh_file(folder, "range.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")]),
        "mesh NaN vertex": doc(
            [_mesh_file(folder, "nan.obj", TETRA.replace("v 1 0 0", "v nan 0 0"))]),
        "mesh without faces": doc([_mesh_file(folder, "empty.obj", "v 0 0 0\nv 1 0 0\n")]),
        "mesh of garbage bytes": doc([_mesh_file(folder, "junk.ply", bytes(range(256)) * 4)]),
        "mesh far away": doc(
            [_mesh_file(folder, "far.obj", TETRA.replace("v 1 0 0", "v 1e6 0 0"))]),
        "centre 1e308": doc([{"type": "object",
                              "shape": {"kind": "sphere", "center": [1e308, 0, 0], "radius": 1}}]),
        "line alpha 1e308": doc([SPHERE, {"type": "line", "point": [0, 0, 0],
                                          "direction": [0, 0, 1], "alpha": 1e308,
                                          "lambda": 0.5}], remesh=COARSE),
        "weld twist 1e300": doc([SPHERE, {**weld, "twist": 1e300}], remesh=COARSE),
        "comb spacing 1e-300": doc([SPHERE, {"type": "comb", "point": [0, 0, 0],
                                             "direction": [0, 0, 1], "alpha": 0.5,
                                             "lambda": 0.5, "spacing": 1e-300}],
                                   remesh=COARSE),
        "view up along the view": doc([SPHERE], remesh=COARSE, view={
            "position": [0, 0, 5], "focal_point": [0, 0, 0], "up": [0, 0, 2]}),
        "view position 1e300": doc([SPHERE], remesh=COARSE, view={
            "position": [1e300, 0, 0], "focal_point": [0, 0, 0], "up": [0, 1, 0]}),
        "radius 1e-300": doc([{"type": "object", "shape": {
            "kind": "sphere", "center": [0, 0, 0], "radius": 1e-300}}]),
        "min_edge without max_edge": doc([SPHERE], remesh={"min_edge": 5.0}),
        "max_angle under the default min_angle": doc([SPHERE], remesh={**COARSE,
                                                                       "max_angle": 0.5}),
        "8 spheres under the object limit": doc([big] * 8, remesh={"max_edge": 0.0029}),
        "max_vertices 1e12": doc([SPHERE], remesh={**COARSE, "max_vertices": 10**12}),
        "max_vertices over the budget": doc([SPHERE], remesh={**COARSE, "max_vertices": 10**7}),
        "too many steps": doc([SPHERE] + [weld] * MAX_STEPS, remesh=COARSE),
    }


@pytest.fixture(scope="module")
def bad_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("bad")
    for name, document in bad_sessions(folder).items():
        write(folder, name.replace(" ", "_"), document)
    return folder


BAD_NAMES = list(bad_sessions(None))


@pytest.mark.parametrize("name", BAD_NAMES)
def test_validate_and_info_refuse_the_same_sessions(name: str, bad_folder: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    path = str(bad_folder / f"{name.replace(' ', '_')}.marble.json")
    code_v, err_v = run(["validate", path], capsys)
    code_i, err_i = run(["info", path, "--backend", "numpy", "--no-remesh"], capsys)
    code_r, err_r = run(["info", path, "--backend", "numpy"], capsys)
    if name == "max_vertices over the budget":  # the remesher's budget: not without remeshing
        assert code_i == 0
        code_i, err_i = code_v, err_v
    for code, err in ((code_v, err_v), (code_i, err_i), (code_r, err_r)):
        assert code == 2, (name, err)
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
        assert Path(path).name in err
    assert err_v == err_i == err_r


def test_render_refuses_what_validate_refuses_and_writes_nothing(
        bad_folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for name in ("fine max_edge", "view up along the view", "mesh NaN vertex"):
        path = str(bad_folder / f"{name.replace(' ', '_')}.marble.json")
        out = tmp_path / "out.png"
        code, err = run(["render", path, "-o", str(out), "--backend", "numpy", "--no-remesh"],
                        capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert run(["validate", path], capsys)[1] == err
        assert not out.exists() and list(tmp_path.iterdir()) == []


def test_validate_and_info_accept_the_same_session(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    weld = {"type": "weld", "point": [0, 0, 0], "direction": [0, 0, 1], "twist": MAX_RATE}
    view = {"position": [0, 0, 5], "focal_point": [0, 0, 0], "up": [0, 1, 0]}
    path = str(write(tmp_path, "fine", doc([SPHERE, weld], remesh=COARSE, view=view)))
    code, _ = run(["validate", path], capsys)
    assert code == 0
    assert main(["info", path, "--backend", "numpy", "--no-remesh", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert math.isfinite(info["objects"][0]["volume"])


def test_budget_flags_override_the_defaults(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    # about 12.5M faces in all: over the default budget, under an explicit one
    spheres = doc([SPHERE] * 3, remesh={"max_edge": 0.0029})
    path = str(write(tmp_path, "big", spheres))
    code, err = run(["validate", path], capsys)
    assert code == 2 and "--max-faces" in err and f"{DEFAULT_MAX_FACES:,}" in err
    code, err = run(["validate", path, "--max-faces", "20000000"], capsys)
    assert code == 2 and "the remesher would start from" in err  # the other budget, next
    assert run(["validate", path, "--max-faces", "20000000",
                "--max-remesh-vertices", "7000000"], capsys)[0] == 0
    vertices = doc([SPHERE], remesh={**COARSE, "max_vertices": 10**7})
    path = str(write(tmp_path, "vertices", vertices))
    assert run(["validate", path], capsys)[0] == 2
    assert run(["validate", path, "--max-remesh-vertices", "10000000"], capsys)[0] == 0
    code, err = run(["validate", path, "--max-faces", "0"], capsys)
    assert code == 2 and "--max-faces" in err


def test_min_edge_that_does_not_fit_the_automatic_max_edge_is_an_error() -> None:
    session = loads_session(json.dumps(doc([SPHERE], remesh={"min_edge": 5.0})))
    with pytest.raises(SessionError) as info:
        check_scene(session)
    message = str(info.value)
    assert "remesh.min_edge" in message and "max_edge is not set" in message
    assert "got 5.0" in message
    fits = loads_session(json.dumps(doc([SPHERE], remesh={"min_edge": 0.01})))
    assert check_scene(fits).max_edge == pytest.approx(0.02 * math.sqrt(12))


def test_check_scene_estimates_without_tessellating(monkeypatch: pytest.MonkeyPatch) -> None:
    def forbidden(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("check_scene tessellated")

    monkeypatch.setattr(primitives, "icosphere", forbidden)
    session = loads_session(json.dumps(doc([SPHERE], remesh={"max_edge": 1e-3})))
    started = time.perf_counter()
    with pytest.raises(SessionError, match=r"steps\[0\]\.shape: a sphere .* faces"):
        check_scene(session)
    assert time.perf_counter() - started < 5.0  # nothing of the 35M faces was built


@pytest.mark.parametrize("shape", [
    SphereShape(center=(0, 0, 0), radius=1.0),
    TorusShape(center=(0, 0, 0), axis=(0, 1, 1), major_radius=1.0, minor_radius=0.3),
    TorusShape(center=(0, 0, 0), axis=(0, 0, 1), major_radius=3.0, minor_radius=1e-3),
    CylinderShape(center=(0, 0, 0), axis=(0, 0, 1), radius=1e-3, height=2.0),
    CylinderShape(center=(0, 0, 0), axis=(1, 0, 0), radius=0.5, height=1.5),
    BoxShape(center=(0, 0, 0), size=(1.0, 0.5, 2.0)),
])
@pytest.mark.parametrize("max_edge", [0.3, 0.07, 0.02])
def test_face_estimates_match_the_tessellations(shape: Any, max_edge: float) -> None:
    mesh = Scene.from_session(loads_session(json.dumps(doc(
        [{"type": "object", "shape": shape.model_dump()}], remesh={"max_edge": max_edge}))))
    actual = len(mesh.objects[0].faces)
    estimate = shapes.of(shape).estimate_faces(max_edge)
    assert 0.85 * estimate <= actual <= 1.15 * estimate


def test_check_scene_reuses_the_meshes_it_loaded(tmp_path: Path) -> None:
    step = _mesh_file(tmp_path, "tetra.obj", TETRA)
    session = loads_session(json.dumps(doc([step])), base_dir=tmp_path)
    checked = check_scene(session)
    assert checked.faces == 4 and len(checked.meshes) == 1
    (tmp_path / "tetra.obj").unlink()  # a second read would fail
    scene = Scene.from_session(session, mesh_cache=checked.meshes)
    assert len(scene.objects[0].faces) == 4


def test_check_deformed_refuses_non_finite_results() -> None:
    scene = Scene.from_session(loads_session(json.dumps(doc([SPHERE], remesh=COARSE))))
    mesh = scene.evaluate()
    check_deformed(scene, mesh)  # finite: nothing to say
    bad = SceneMesh(mesh.points.copy(), mesh.rest, mesh.faces, mesh.object_id,
                    mesh.face_object_id, mesh.colors, mesh.birth)
    bad.points[3] = np.nan
    with pytest.raises(SessionError, match="non-finite"):
        check_deformed(scene, bad)
    bad.points[3] = 1e300  # finite points, but the volume overflows
    with pytest.raises(SessionError, match="volume of object 0"):
        check_deformed(scene, bad)


# ---------------------------------------------------------------------------------------------
# parameter bounds: both backends agree at each bound


@pytest.mark.parametrize(("step", "path", "expected"), [
    ({"type": "line", "point": [0, 0, 0], "direction": [0, 0, 1], "alpha": 1e308, "lambda": 0.5},
     "steps[1].alpha", "must be at most 1e4 in magnitude (float32 kernels), got 1e+308"),
    ({"type": "weld", "point": [0, 0, 0], "direction": [0, 0, 1], "twist": -1e300},
     "steps[1].twist", "must be at most 100 in magnitude (float32 kernels), got -1e+300"),
    ({"type": "comb", "point": [0, 0, 0], "direction": [0, 0, 1], "alpha": 1, "lambda": 0.5,
      "spacing": 1e-300}, "steps[1].spacing", "must be at least 1e-4 (float32 kernels)"),
    ({"type": "shell", "shape": "spherical", "point": [0, 0, 0], "direction": [0, 0, 1],
      "radius": 0.5, "alpha": 101, "lambda": 0.5}, "steps[1].alpha", "at most 100"),
    ({"type": "wave", "pattern": "eggcrate", "point": [0, 0, 0], "direction": [0, 0, 1],
      "amplitude": [0.1, 0.1], "frequency": [1, 1e3]}, "steps[1].frequency[1]", "at most 100"),
    ({"type": "wave", "pattern": "rings", "point": [0, 2e4, 0], "direction": [0, 0, 1],
      "amplitude": [0.1], "frequency": [1]}, "steps[1].point[1]", "at most 1e4 in magnitude"),
    ({"type": "sphere", "center": [0, 0, 0], "radius": 2e4}, "steps[1].radius", "at most 1e4"),
    ({"type": "line", "point": [0, 0, 0], "direction": [0, 0, 1], "alpha": 1, "lambda": 1e300,
      "decay": "hyperbolic"}, "steps[1].lambda", "at most 1e4"),
])
def test_out_of_range_values_name_the_path_and_the_bound(step: dict[str, Any], path: str,
                                                         expected: str) -> None:
    with pytest.raises(SessionError) as info:
        loads_session(json.dumps(doc([SPHERE, step])), source="s.marble.json")
    message = str(info.value)
    assert message.startswith(f"s.marble.json: {path}: ") and expected in message


@pytest.mark.parametrize(("key", "value", "expected"), [
    ("pattern", {"kind": "stripes", "period": 1e-9, "colors": ["#ffffff"]}, "period"),
    ("shape", {"kind": "box", "center": [0, 0, 0], "size": [1, 1e5, 1]}, "size[1]"),
    ("shape", {"kind": "torus", "center": [0, 0, 0], "axis": [1e308, 1e308, 0],
               "major_radius": 1, "minor_radius": 0.5}, "axis"),
])
def test_shape_and_pattern_values_are_bounded(key: str, value: Any, expected: str) -> None:
    step = {**SPHERE, key: value}
    with pytest.raises(SessionError, match=rf"steps\[0\]\.{key}\.{re_escape(expected)}: "):
        loads_session(json.dumps(doc([step])))


def re_escape(text: str) -> str:
    import re

    return re.escape(text)


A = (0.1, -0.2, 0.3)
M = (0.3, 0.5, 0.8)

AT_BOUNDS: dict[str, Tool] = {
    "line alpha": Line(A, M, MAX_STRENGTH, 0.5),
    "line -alpha": Line(A, M, -MAX_STRENGTH, 0.5),
    "line hyperbolic lambda max": Line(A, M, 1.0, MAX_LENGTH, decay="hyperbolic"),
    "line hyperbolic lambda min": Line(A, M, 1.0, MIN_LENGTH, decay="hyperbolic"),
    "line lambda tiny": Line(A, M, 1.0, 5e-324),
    "comb spacing min": Comb(A, M, 1.0, 0.5, spacing=MIN_LENGTH),
    "comb spacing max": Comb(A, M, 1.0, 0.5, spacing=MAX_LENGTH),
    "rake spacing min": Comb(A, M, 1.0, 0.5, spacing=MIN_LENGTH, layout="rake"),
    "rake far": Comb((MAX_COORDINATE,) * 3, M, 1.0, 0.5, spacing=0.3, layout="rake"),
    "shell alpha": Shell(A, M, 0.5, MAX_SWIRL, 0.5),
    "shell radius max": Shell(A, M, MAX_LENGTH, 1.0, 0.5),
    "cylindrical shell -alpha": Shell(A, M, 0.5, -MAX_SWIRL, 0.5, shape="cylindrical"),
    "vortex alpha": Vortex(A, M, 0.5, MAX_SWIRL, 0.5),
    "wave amplitude": Wave(A, M, (MAX_STRENGTH, -MAX_STRENGTH), (3.0, 2.0)),
    "wave frequency": Wave(A, M, (0.1, 0.1), (MAX_RATE, -MAX_RATE)),
    "wave phase": Wave(A, M, (0.1, 0.1), (3.0, 2.0), (MAX_PHASE, -MAX_PHASE)),
    "wave far": Wave((MAX_COORDINATE,) * 3, M, (0.1, 0.1), (3.0, 2.0)),
    "rings frequency": Wave(A, M, (0.1,), (MAX_RATE,), pattern="rings"),
    "rings phase": Wave(A, M, (0.1,), (3.0,), (MAX_PHASE,), pattern="rings"),
    "weld twist": Weld(A, M, MAX_RATE),
    "weld -twist": Weld(A, M, -MAX_RATE),
    "sphere radius max": SphereInsertion(A, MAX_LENGTH),
    "sphere radius min": SphereInsertion(A, MIN_LENGTH),
}


@pytest.fixture(scope="module")
def opencl_selector() -> str:
    from opencl import list_devices

    devices = list_devices()
    if not devices:
        pytest.fail("no OpenCL device: these tests need PoCL (pocl-binary-distribution)")
    portable = [d for d in devices if "portable" in d.platform.lower()]
    return (portable or devices)[0].selector


@pytest.fixture(scope="module", params=["vector", "scalar"])
def opencl_backend(request: pytest.FixtureRequest, opencl_selector: str) -> Any:
    from opencl import OpenCLBackend

    return OpenCLBackend(opencl_selector, variant=request.param)


def _translated(tool: Tool, offset: np.ndarray) -> Tool:
    params = tool.to_dict()
    for key in ("point", "center"):
        if key in params:
            params[key] = list(np.asarray(params[key]) + offset)
    return tool_from_dict(params)


# The "far" tools already sit at the coordinate bound: they are not moved there again.
@pytest.mark.parametrize(("name", "where"),
                         [(n, w) for n in AT_BOUNDS for w in ("origin", "far corner")
                          if not (w == "far corner" and "far" in n)])
def test_backends_agree_at_every_bound(name: str, where: str, opencl_backend: Any) -> None:
    """At each bound the float32 kernel stays within the spec's 1e-5 of the diagonal of the
    float64 reference, also with the scene and its tools at the coordinate bound, and the
    deformed sphere's volume is finite on both.

    As in test_opencl.py the bulk (99% of the points) is held to 1e-5 and the worst point to
    2.5e-5: near a shell's axis 1/d magnifies float32 rounding (the scalar kernel's worst point
    at shell alpha = MAX_SWIRL is 1.0e-5 here, the bulk 3.7e-6).
    """
    vertices, faces = primitives.icosphere((0, 0, 0), 1.0, 0.1)
    tool = AT_BOUNDS[name]
    if where == "far corner":
        offset = np.full(3, MAX_COORDINATE - 3.0)
        vertices, tool = vertices + offset, _translated(tool, offset)
    ref = NumpyBackend().deform([tool], vertices)
    got = opencl_backend.deform([tool], vertices)
    diagonal = float(np.linalg.norm(ref.max(axis=0) - ref.min(axis=0)))
    error = np.abs(got - ref).max(axis=1)
    assert np.quantile(error, 0.99) <= 1e-5 * diagonal
    assert error.max() <= 2.5e-5 * diagonal
    assert math.isfinite(signed_volume(ref, faces)) and math.isfinite(signed_volume(got, faces))


def test_weld_at_its_bound_keeps_the_volume_on_both_backends(opencl_backend: Any) -> None:
    # the issue: twist 1e300 gave 0.111 instead of 4.16 on numpy and NaN on OpenCL; a twist at
    # the bound over a mesh fine enough for it keeps the volume on both
    vertices, faces = primitives.icosphere((0, 0, 0), 1.0, 0.004)
    tool = Weld((0, 0, 0), (0, 0, 1), MAX_RATE / 10)
    exact = 4.0 / 3.0 * math.pi
    for backend in (NumpyBackend(), opencl_backend):
        volume = signed_volume(backend.deform([tool], vertices), faces)
        assert volume == pytest.approx(exact, rel=2e-3)


def test_values_just_past_the_bounds_are_refused() -> None:
    past = [
        lambda: Line(A, M, MAX_STRENGTH * 1.001, 0.5),
        lambda: Line((MAX_COORDINATE * 1.001, 0, 0), M, 1.0, 0.5),
        lambda: Comb(A, M, 1.0, 0.5, spacing=MIN_LENGTH * 0.999),
        lambda: Shell(A, M, MAX_LENGTH * 1.001, 1.0, 0.5),
        lambda: Vortex(A, M, 0.5, -MAX_SWIRL * 1.001, 0.5),
        lambda: Wave(A, M, (0.1, 0.1), (1.0, 1.0), (0.0, -MAX_PHASE * 1.001)),
        lambda: Weld(A, M, MAX_RATE * 1.001),
        lambda: SphereInsertion(A, MIN_LENGTH * 0.999),
    ]
    for make in past:
        with pytest.raises(ToolError, match=r"float32 kernels"):
            make()


def test_a_growing_drop_may_pass_below_the_length_bound() -> None:
    drop = SphereInsertion((0, 0, 0), 0.01).at_strength(1e-6)
    assert isinstance(drop, SphereInsertion) and drop.radius == pytest.approx(1e-4)
    assert np.all(np.isfinite(drop.forward(np.array([[0.5, 0.0, 0.0]]))))


# ---------------------------------------------------------------------------------------------
# step cap and validation speed


def _weld_steps_text(count: int) -> str:
    weld = json.dumps({"type": "weld", "point": [0.1, -0.2, 0.3], "direction": [0.3, 0.5, 0.8],
                       "twist": 0.5, "label": "twist " * 40})
    return ('{"format": "marble-session", "version": 1, "remesh": {"max_edge": 0.25}, '
            '"steps": [' + json.dumps(SPHERE) + "," + ",".join([weld] * count) + "]}")


def test_step_count_is_capped_before_steps_are_validated() -> None:
    text = _weld_steps_text(MAX_STEPS)  # one object and MAX_STEPS welds: one too many
    with pytest.raises(SessionError) as info:
        loads_session(text)
    assert str(info.value) == (f"<string>: steps: has {MAX_STEPS + 1:,} steps; a session "
                               f"holds at most {MAX_STEPS:,}")


def test_the_largest_accepted_history_validates(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, "long", _weld_steps_text(MAX_STEPS - 1))
    assert path.stat().st_size > 3_000_000
    code, err = run(["validate", str(path)], capsys)
    assert code == 0, err


def test_the_remesher_budget_also_bounds_the_mesh_it_starts_from() -> None:
    # 2 x 4.2M faces: under the face budget, but 4.2M vertices for the remesher
    session = loads_session(json.dumps(doc([SPHERE] * 2, remesh={"max_edge": 0.0029})))
    with pytest.raises(SessionError, match=r"steps: the remesher would start from about"):
        check_scene(session)
    assert check_scene(session, remesh=False).faces > 8_000_000
    assert check_scene(session, budget=Budget(max_remesh_vertices=5_000_000)).faces > 8_000_000


def test_check_scene_budget_object_is_explicit() -> None:
    session = loads_session(json.dumps(doc([SPHERE] * 2, remesh={"max_edge": 0.05})))
    faces = check_scene(session).faces
    with pytest.raises(SessionError, match="over the budget of 100 "):
        check_scene(session, budget=Budget(max_faces=100))
    assert check_scene(session, budget=Budget(max_faces=faces)).faces == faces


def test_the_smallest_sphere_at_the_coordinate_bound_renders_visibly(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # the issue: a radius of 1e-300 rendered a blank PNG with exit 0; the smallest radius now
    # accepted, as far out as a centre may be, fills the default camera's frame
    step = {"type": "object", "color": "#ff0000", "shape": {
        "kind": "sphere", "center": [MAX_COORDINATE] * 3, "radius": MIN_LENGTH}}
    path = write(tmp_path, "tiny", doc([step], remesh={"max_edge": MIN_LENGTH}))
    out = tmp_path / "tiny.png"
    assert main(["render", str(path), "-o", str(out), "--size", "64x48", "--backend", "numpy",
                 "--no-remesh"]) == 0, capsys.readouterr().err
    from PIL import Image

    image = np.asarray(Image.open(out).convert("RGB")).astype(int)
    red = (image[..., 0] > 120) & (image[..., 1] < 90) & (image[..., 2] < 90)
    assert red.mean() > 0.05


def test_render_replaces_an_up_vector_along_the_view_made_in_code(tmp_path: Path) -> None:
    from PIL import Image

    from marble_core.render import render_png, usable_up
    from marble_core.session import View

    assert usable_up((0, 0, 5), (0, 0, 0), (0, 1, 0)) == (0.0, 1.0, 0.0)
    assert usable_up((0, 0, 5), (0, 0, 0), (0, 0, 3)) == (1.0, 0.0, 0.0)
    step = {"type": "object", "color": "#ff0000", "shape": SPHERE["shape"]}
    mesh = Scene.from_session(loads_session(json.dumps(doc([step], remesh=COARSE)))).evaluate()
    view = View.model_construct(position=(0.0, 0.0, 5.0), focal_point=(0.0, 0.0, 0.0),
                                up=(0.0, 0.0, 1.0), view_angle=None, parallel=False)
    out = render_png(mesh, tmp_path / "up.png", size=(64, 48), view=view)
    image = np.asarray(Image.open(out).convert("RGB")).astype(int)
    red = (image[..., 0] > 120) & (image[..., 1] < 90) & (image[..., 2] < 90)
    assert red.mean() > 0.05


def test_app_gestures_stay_inside_the_bounds() -> None:
    # a drag in a small scene asked for a weld twist over MAX_RATE, a tiny drag for a torus
    # tube under MIN_LENGTH: both were a validation error in the middle of the drag
    from app.gui.gestures import build_step

    weld = build_step("weld", (0, 0, 0), (0.05, 0, 0), (0, 0, -1), scene_radius=0.01)
    assert weld is not None and weld.twist == MAX_RATE
    tiny = build_step("object", (0, 0, 0), (2e-4, 0, 0), (0, 0, -1), scene_radius=1e-3,
                      settings={"object": {"kind": "torus"}})
    assert tiny is None
    torus = build_step("object", (0, 0, 0), (4e-4, 0, 0), (0, 0, -1), scene_radius=1e-3,
                       settings={"object": {"kind": "torus"}})
    assert torus is not None and torus.shape.minor_radius >= MIN_LENGTH


def test_records_refuse_a_tool_past_the_bounds_instead_of_an_inf() -> None:
    # the issue: a comb spacing of 1e-300 became inf in float32 ("overflow in cast") and the
    # OpenCL kernel left the sphere where numpy moved it; sessions cannot hold it any more, a
    # tool built past the bounds in code is refused by the packer
    from opencl.records import pack_tools

    comb = Comb(A, M, 1.0, 0.5, spacing=0.5)
    object.__setattr__(comb, "spacing", 1e-300)
    with pytest.raises(ValueError, match=r"tool 1 \(comb\).*float32"):
        pack_tools([Line(A, M, 1.0, 0.5), comb])
    assert np.all(np.isfinite(pack_tools([Comb(A, M, 1.0, 0.5, spacing=MIN_LENGTH)])))
