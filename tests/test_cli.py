"""The ``marble`` command line: every subcommand and exit code."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from app.cli import main
from marble_core.evaluate import NumpyBackend
from marble_core.mesh_io import read_mesh, read_vtp_arrays
from marble_core.meshutil import signed_volume
from marble_core.scene import Scene
from marble_core.session import load_session

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "tests" / "data" / "models"
ROSE = ROOT / "assets" / "sessions" / "fig8-rose.marble.json"


@pytest.fixture
def small_session(tmp_path: Path) -> Path:
    """A two-object session, coarse enough to keep the CLI tests fast."""
    doc = {
        "format": "marble-session", "version": 1, "metadata": {"title": "Small"},
        "remesh": {"max_edge": 0.15},
        "steps": [
            {"type": "object", "name": "ball", "color": "#d94f70",
             "shape": {"kind": "sphere", "center": [0, 0, 0], "radius": 1.0}},
            {"type": "weld", "point": [0.3, 0, 0], "direction": [0, 1, 0], "twist": 1.0},
            {"type": "sphere", "center": [1.6, 0, 0], "radius": 0.4, "color": "#2f6690"},
        ],
    }
    path = tmp_path / "small.marble.json"
    path.write_text(json.dumps(doc))
    return path


def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.startswith("marble ")


def test_no_command_without_a_display_explains_what_to_do(capsys, monkeypatch):
    for name in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM"):
        monkeypatch.delenv(name, raising=False)
    assert main([]) == 1
    err = capsys.readouterr().err.strip()
    assert "no display" in err and "xvfb-run" in err and "\n" not in err


@pytest.mark.parametrize("argv", [["frobnicate"], ["render"], ["render", "x.json"],
                                  ["render", "x.json", "-o", "a.png", "--size", "big"],
                                  ["export", "x.json"]])
def test_usage_errors_exit_2_with_one_line(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("marble") and "\n" not in err


def test_render_writes_a_png_of_the_requested_size(small_session, tmp_path, capsys):
    out = tmp_path / "small.png"
    assert main(["render", str(small_session), "-o", str(out), "--size", "320x240"]) == 0
    image = np.asarray(Image.open(out).convert("RGB"))
    assert image.shape == (240, 320, 3)
    # The red ball and the blue drop are both visible.
    red = (image[..., 0] > 120) & (image[..., 1] < 90) & (image[..., 2] < 110)
    blue = (image[..., 2] > 90) & (image[..., 0] < 80)
    assert red.sum() > 500 and blue.sum() > 100
    assert "wrote" in capsys.readouterr().out


def test_render_transparent_background(small_session, tmp_path):
    out = tmp_path / "t.png"
    assert main(["render", str(small_session), "-o", str(out), "--size", "160x120",
                 "--transparent"]) == 0
    rgba = np.asarray(Image.open(out))
    assert rgba.shape[2] == 4
    assert rgba[0, 0, 3] == 0 and rgba[..., 3].max() == 255


def test_render_rejects_non_png(small_session, tmp_path, capsys):
    assert main(["render", str(small_session), "-o", str(tmp_path / "x.jpg")]) == 2
    assert ".png" in capsys.readouterr().err


@pytest.mark.parametrize("remesh", [True, False], ids=["remeshed", "no-remesh"])
def test_export_vtp_is_lossless(small_session, tmp_path, remesh):
    out = tmp_path / "small.vtp"
    argv = ["export", str(small_session), "-o", str(out), "--backend", "numpy"]
    assert main(argv + ([] if remesh else ["--no-remesh"])) == 0
    mesh, point_arrays, cell_arrays = read_vtp_arrays(out)
    scene = Scene.from_session(load_session(small_session))
    # Remeshing is the default: the reference is the same remesh with the float64 backend.
    ref = scene.remeshed(NumpyBackend())[0] if remesh else scene.evaluate()
    if remesh:
        assert len(ref.faces) > len(scene.evaluate().faces)  # the remesher did refine
    np.testing.assert_array_equal(mesh.faces, ref.faces)
    np.testing.assert_allclose(mesh.vertices, ref.points, rtol=0, atol=1e-12)
    assert point_arrays["rest_position"].dtype == np.float64
    np.testing.assert_array_equal(point_arrays["rest_position"], ref.rest)
    assert point_arrays["object_id"].dtype == np.int32
    np.testing.assert_array_equal(point_arrays["object_id"], ref.object_id)
    assert point_arrays["color"].dtype == np.uint8
    np.testing.assert_array_equal(point_arrays["color"], ref.colors)
    np.testing.assert_array_equal(cell_arrays["object_id"], ref.face_object_id)
    assert set(np.unique(point_arrays["object_id"])) == {0, 1}


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".glb"])
def test_export_coloured_formats(small_session, tmp_path, suffix):
    out = tmp_path / f"small{suffix}"
    assert main(["export", str(small_session), "-o", str(out), "--no-remesh"]) == 0
    ref = Scene.from_session(load_session(small_session)).evaluate()
    loaded = trimesh.load(out, force="mesh", process=False)
    assert len(loaded.faces) == len(ref.faces)
    colours = np.asarray(loaded.visual.vertex_colors)[:, :3]
    assert {tuple(c) for c in np.unique(colours, axis=0)} == {(217, 79, 112), (47, 102, 144)}


def test_export_stl_geometry(small_session, tmp_path):
    out = tmp_path / "small.stl"
    assert main(["export", str(small_session), "-o", str(out), "--no-remesh"]) == 0
    mesh = read_mesh(out)
    ref = Scene.from_session(load_session(small_session)).evaluate()
    assert len(mesh.faces) == len(ref.faces)
    # STL stores float32 coordinates: the volume agrees to float32 precision.
    assert mesh.volume == pytest.approx(signed_volume(ref.points, ref.faces), rel=1e-5)


def test_export_unknown_format_exits_2(small_session, tmp_path, capsys):
    assert main(["export", str(small_session), "-o", str(tmp_path / "x.fbx")]) == 2
    assert "unsupported format" in capsys.readouterr().err


def test_export_into_missing_folder_exits_1(small_session, tmp_path, capsys):
    out = tmp_path / "no" / "such" / "x.vtp"
    assert main(["export", str(small_session), "-o", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "x.vtp" in err


def test_info_json(small_session, capsys):
    assert main(["info", str(small_session), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["title"] == "Small" and info["tools"] == 2 and len(info["objects"]) == 2
    ball, drop = info["objects"]
    assert ball["closed"] and ball["kind"] == "sphere"
    assert ball["exact_rest_volume"] == pytest.approx(4 / 3 * np.pi)
    assert ball["volume"] == pytest.approx(ball["rest_volume"], rel=0.02)
    assert drop["exact_rest_volume"] == pytest.approx(4 / 3 * np.pi * 0.4**3)
    assert info["evaluation_seconds"] >= 0 and info["vertices"] == ball["vertices"] + drop[
        "vertices"]
    lo, hi = np.array(drop["bounds"])
    np.testing.assert_allclose((lo + hi) / 2, [1.6, 0, 0], atol=0.05)


def test_info_text_reports_open_meshes(tmp_path, capsys):
    doc = {"format": "marble-session", "version": 1, "steps": [
        {"type": "object", "shape": {"kind": "mesh", "path": str(MODELS / "stanford-bunny.obj")}}]}
    path = tmp_path / "open.marble.json"
    path.write_text(json.dumps(doc))
    assert main(["info", str(path), "--allow-outside"]) == 0  # the mesh is in tests/data
    out = capsys.readouterr().out
    assert "open (volume undefined)" in out


def test_validate_good_and_bad(small_session, tmp_path, capsys):
    assert main(["validate", str(small_session)]) == 0
    assert "valid" in capsys.readouterr().out
    bad = tmp_path / "bad.marble.json"
    doc = json.loads(small_session.read_text())
    doc["steps"][1]["direction"] = [0, 0, 0]
    bad.write_text(json.dumps(doc))
    assert main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert "bad.marble.json" in err and "steps[1].direction" in err and "\n" not in err


def test_missing_session_exits_2(tmp_path, capsys):
    assert main(["info", str(tmp_path / "nope.marble.json")]) == 2
    assert "nope.marble.json" in capsys.readouterr().err


def test_bench_json_shape(capsys):
    assert main(["bench", "--quick", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    rows = doc["deform"]
    assert {(r["backend"], r["vertices"], r["tools"]) for r in rows} == {
        (b, 10_000, k) for b in ("numpy", "opencl") for k in (1, 10)}
    assert all(r["device"] for r in rows if r["backend"] == "opencl")
    assert doc["build_s"]["opencl"] > 0
    assert doc["cold_build_s"]["opencl"] >= doc["build_s"]["opencl"]
    assert all(r["evals_per_s"] > 0 for r in rows)
    (remesh,) = doc["remesh"]  # quick: the rose only
    assert remesh["case"] == "fig8-rose" and remesh["converged"]
    assert remesh["faces_out"] > remesh["faces_in"] and remesh["passes"] >= 1
    assert remesh["seconds"] > 0
    assert remesh["reference_seconds"] is None or remesh["reference_seconds"] > 0
    assert remesh["cores"] == 0 and remesh["max_poll_gap_ms"] > 0


def test_console_script_gives_no_traceback(tmp_path):
    bad = tmp_path / "broken.marble.json"
    bad.write_text('{"format": "marble-session", "version": 1, "steps": [')
    result = subprocess.run([sys.executable, "-m", "app.cli", "render", str(bad), "-o",
                             str(tmp_path / "x.png")], capture_output=True, text=True,
                            cwd=ROOT, timeout=120)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert result.stderr.strip().count("\n") == 0 and "broken.marble.json" in result.stderr


def test_rose_demo_renders(tmp_path):
    out = tmp_path / "rose.png"
    assert main(["render", str(ROSE), "-o", str(out), "--size", "200x150"]) == 0
    image = np.asarray(Image.open(out).convert("RGB")).astype(int)
    assert (np.abs(image - image[0, 0]).sum(axis=2) > 60).mean() > 0.05


def test_export_with_opencl_matches_the_reference(small_session, tmp_path, capsys):
    out = tmp_path / "cl.vtp"
    assert main(["export", str(small_session), "-o", str(out), "--backend", "opencl"]) == 0
    mesh, point_arrays, _ = read_vtp_arrays(out)
    scene = Scene.from_session(load_session(small_session))
    # Remeshed on the device: every vertex is still f(rest) by the float64 reference.
    rest = point_arrays["rest_position"]
    births = np.array([o.birth for o in scene.objects])[point_arrays["object_id"]]
    ref = NumpyBackend().deform(scene.tools, rest, births)
    diag = np.linalg.norm(ref.max(0) - ref.min(0))
    assert len(mesh.faces) > len(scene.evaluate().faces)
    assert np.abs(mesh.vertices - ref).max() < 1e-5 * diag


def test_bad_device_selector_is_a_one_line_error(small_session, capsys):
    argv = ["info", str(small_session), "--backend", "opencl", "--device", "no-such-gpu"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "no-such-gpu" in err and "\n" not in err


def test_info_names_the_backend(small_session, capsys):
    assert main(["info", str(small_session), "--json", "--backend", "opencl"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["backend"] == "opencl" and info["device"]
    assert main(["info", str(small_session), "--json", "--backend", "numpy"]) == 0
    assert json.loads(capsys.readouterr().out)["backend"] == "numpy"


def test_devices_lists_the_pocl_device(capsys):
    assert main(["devices"]) == 0
    out = capsys.readouterr().out
    assert "0:0" in out and "Portable Computing Language" in out


def test_outputs_respect_the_umask(small_session, tmp_path):
    import os

    old = os.umask(0o022)
    try:
        png, vtp = tmp_path / "a.png", tmp_path / "a.vtp"
        assert main(["render", str(small_session), "-o", str(png), "--size", "64x48"]) == 0
        assert main(["export", str(small_session), "-o", str(vtp)]) == 0
    finally:
        os.umask(old)
    for path in (png, vtp):
        assert path.stat().st_mode & 0o777 == 0o644
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_remesh_timeout_falls_back_to_the_tessellation(small_session, tmp_path, capsys):
    out = tmp_path / "t.vtp"
    argv = ["export", str(small_session), "-o", str(out), "--backend", "numpy"]
    assert main(argv + ["--remesh-timeout", "1e-9"]) == 0
    err = capsys.readouterr().err
    assert "remeshing" in err and "--remesh-timeout" in err and err.strip().count("\n") == 0
    mesh, _, _ = read_vtp_arrays(out)
    ref = Scene.from_session(load_session(small_session)).evaluate()
    np.testing.assert_array_equal(mesh.faces, ref.faces)  # the unremeshed tessellation
