"""Animations: frame planning, incremental evaluation, camera framing, MP4/GIF output, CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import imageio.v2 as imageio_v2
import imageio.v3 as iio
import numpy as np
import pytest

from app import animate_cmd
from app.animate_cmd import ProgressBar
from marble_core.animation import (
    MIN_OPACITY,
    evaluate_frames,
    frame_bounds,
    frame_radius,
    framing_camera,
    orbit_camera,
    plan_animation,
    remeshed_frames,
    smoothstep,
)
from marble_core.evaluate import NumpyBackend
from marble_core.meshutil import is_closed, is_manifold_oriented, signed_volume
from marble_core.remesh import RemeshSettings, remesh
from marble_core.render import RenderError
from marble_core.scene import Scene
from marble_core.session import load_session, loads_session
from marble_core.tools import SphereInsertion

ROOT = Path(__file__).resolve().parents[1]
ROSE = ROOT / "assets" / "sessions" / "fig8-rose.marble.json"
DROPS = ROOT / "assets" / "sessions" / "fig2-drops.marble.json"
#: Coarse tessellation: the tests check logic, not looks.
COARSE = 0.12


@pytest.fixture(scope="module")
def rose() -> Scene:
    return Scene.from_session(load_session(ROSE), max_edge=COARSE)


@pytest.fixture(scope="module")
def drops() -> Scene:
    return Scene.from_session(load_session(DROPS), max_edge=COARSE)


def _cli(argv: list[str]) -> int:
    return animate_cmd.main(argv)


# ---------------------------------------------------------------------------------------------
# planning


def test_frame_count_is_steps_times_fps_times_seconds_plus_turntable(rose: Scene) -> None:
    plan = plan_animation(rose, fps=4, seconds_per_step=0.5, turntable_seconds=1.5)
    steps = len(rose.session.steps)  # all fifteen steps of the rose are enabled
    assert len(plan.segments) == steps == 15
    assert plan.frames_per_step == 2 and plan.turntable_frames == 6
    assert plan.n_frames == steps * 4 * 0.5 + 4 * 1.5 == 36
    assert [f.index for f in plan.frames] == list(range(36))
    assert plan.duration == pytest.approx(9.0)


def test_segments_follow_the_history(rose: Scene, drops: Scene) -> None:
    plan = plan_animation(rose, fps=2)
    assert [s.kind for s in plan.segments] == ["object"] + ["tool"] * 14
    assert [s.n_full for s in plan.segments] == [0, *range(14)]
    assert [s.tool_index for s in plan.segments] == [None, *range(14)]
    assert [s.label for s in plan.segments][1:] == [
        "petal layers", "swirl", *(f"petal tip {i}" for i in range(1, 6)),
        *(f"sepal {i}" for i in range(1, 6)), "stem", "bloom",
    ]
    plan = plan_animation(drops, fps=2)
    assert [s.kind for s in plan.segments] == ["drop"] * 6
    assert [s.n_objects for s in plan.segments] == [1, 2, 3, 4, 5, 6]


def test_disabled_steps_get_no_frames() -> None:
    doc = json.loads(ROSE.read_text())
    doc["steps"][2]["enabled"] = False
    scene = Scene.from_session(loads_session(json.dumps(doc)), max_edge=0.3)
    plan = plan_animation(scene, fps=3, seconds_per_step=1)
    assert [s.step_index for s in plan.segments] == [0, 1, *range(3, 15)]
    assert plan.n_frames == 14 * 3


def test_strengths_are_monotone_within_each_step_and_end_at_full(rose: Scene) -> None:
    for easing in ("smoothstep", "linear"):
        plan = plan_animation(rose, fps=7, seconds_per_step=1.0, easing=easing)
        for s in range(len(plan.segments)):
            strengths = [f.strength for f in plan.frames if f.segment == s]
            assert len(strengths) == 7
            assert all(0 < a < b for a, b in zip(strengths, strengths[1:], strict=False))
            assert strengths[-1] == 1.0


def test_tools_at_grows_only_the_current_tool(rose: Scene) -> None:
    plan = plan_animation(rose, fps=4, seconds_per_step=1.0)
    frame = next(f for f in plan.frames if f.segment == 3 and f.strength < 1)
    tools = plan.tools_at(frame, rose.tools)
    assert len(tools) == 3
    assert tools[:2] == rose.tools[:2]
    assert tools[2] == rose.tools[2].at_strength(frame.strength)
    assert tools[2].alpha == pytest.approx(rose.tools[2].alpha * frame.strength)
    last = plan.frames[plan.history_frames - 1]
    assert plan.tools_at(last, rose.tools) == rose.tools


def test_bad_plans_are_refused(rose: Scene) -> None:
    for kwargs in ({"fps": 0}, {"fps": math.nan}, {"seconds_per_step": -1.0},
                   {"turntable_seconds": -0.5}, {"easing": "bounce"}, {"fps": 1e9}):
        with pytest.raises(ValueError):
            plan_animation(rose, **kwargs)


def test_smoothstep_is_an_easing() -> None:
    ts = np.linspace(0, 1, 101)
    ys = [smoothstep(t) for t in ts]
    assert ys[0] == 0.0 and ys[-1] == 1.0
    assert all(a < b for a, b in zip(ys, ys[1:], strict=False))


# ---------------------------------------------------------------------------------------------
# evaluation


def test_first_frame_is_the_first_object_at_rest(rose: Scene) -> None:
    plan = plan_animation(rose, fps=4, seconds_per_step=1.0)
    first = next(evaluate_frames(rose, plan))
    rest = rose.objects[0].rest_vertices
    assert first.n_objects == 1 and first.n_points == len(rest)
    np.testing.assert_array_equal(first.points, rest)
    assert first.appearing == 0 and MIN_OPACITY <= first.opacity < 1
    assert first.topology_changed


def test_last_history_frame_equals_the_full_model(rose: Scene, drops: Scene) -> None:
    for scene in (rose, drops):
        plan = plan_animation(scene, fps=3, seconds_per_step=1.0, turntable_seconds=1.0)
        states = list(evaluate_frames(scene, plan, NumpyBackend()))
        full = scene.evaluate(NumpyBackend())
        last = states[plan.history_frames - 1]
        assert last.n_points == len(full.points) and last.n_faces == len(full.faces)
        np.testing.assert_allclose(last.points, full.points, rtol=0, atol=1e-9)
        for state in states[plan.history_frames:]:  # the turntable shows the final model
            np.testing.assert_allclose(state.points, full.points, rtol=0, atol=1e-9)
            assert state.frame.strength == 1.0 and not state.topology_changed


def test_each_frame_evaluates_only_the_growing_step(rose: Scene) -> None:
    plan = plan_animation(rose, fps=5, seconds_per_step=1.0, turntable_seconds=1.0)
    stats: dict[str, int] = {}
    n_states = sum(1 for _ in evaluate_frames(rose, plan, stats=stats))
    assert n_states == plan.n_frames
    n = len(rose.objects[0].rest_vertices)
    tool_frames = sum(1 for f in plan.frames if f.segment is not None and f.segment > 0)
    assert stats["tool_evals"] == tool_frames * n  # one tool per frame, none for the turntable


def test_objects_appear_at_their_creation_step_and_drops_grow(drops: Scene) -> None:
    plan = plan_animation(drops, fps=4, seconds_per_step=1.0)
    offsets = np.cumsum([0] + [len(o.rest_vertices) for o in drops.objects])
    states = list(evaluate_frames(drops, plan))
    for state in states:
        seg = plan.segments[state.frame.segment]
        assert state.n_objects == seg.n_objects
        assert state.n_points == offsets[seg.n_objects]
        assert np.all(np.isfinite(state.points))
        # the new drop is a sphere of the grown insertion's radius around its centre
        tool = plan.tools_at(state.frame, drops.tools)[-1]
        assert isinstance(tool, SphereInsertion)
        drop = state.points[offsets[seg.new_object]:offsets[seg.new_object + 1]]
        r = np.linalg.norm(drop - np.asarray(tool.center), axis=1)
        full = drops.tools[seg.tool_index].radius
        assert r.max() <= tool.radius * (1 + 1e-9)
        assert r.max() >= tool.radius * 0.95
        assert tool.radius == pytest.approx(full * state.frame.strength ** (1 / 3))
    radii = [np.ptp(s.points[: offsets[1]], axis=0).max() for s in states[:4]]
    assert all(a < b for a, b in zip(radii, radii[1:], strict=False))  # the first drop grows


def _object_volumes(points: np.ndarray, faces: np.ndarray, owner: np.ndarray,
                    n: int) -> np.ndarray:
    face_owner = owner[faces[:, 0]]
    return np.array([signed_volume(points, faces[face_owner == o]) for o in range(n)])


def test_remeshed_frames_hold_the_remesher_guarantees(drops: Scene) -> None:
    plan = plan_animation(drops, fps=2, seconds_per_step=1.0, turntable_seconds=1.0)
    births = np.array([o.birth for o in drops.objects], dtype=np.int32)
    states = list(remeshed_frames(drops, plan, NumpyBackend()))
    assert len(states) == plan.n_frames
    for state in states:
        faces, owner = state.faces, state.owner
        assert faces is not None and owner is not None and state.rest is not None
        assert state.n_points == len(state.points) == len(state.rest) == len(owner)
        assert state.n_faces == len(faces) and state.colors.shape == (state.n_points, 3)
        assert is_closed(faces) and is_manifold_oriented(faces)
        assert set(np.unique(owner)) == set(range(state.n_objects))
        # f-consistent: every vertex is the frame's map of its rest point (float64 reference)
        tools = plan.tools_at(state.frame, drops.tools)
        expected = NumpyBackend().deform(tools, state.rest, births[owner])
        seg = plan.segments[state.frame.segment] if state.frame.segment is not None else None
        grown = None
        if seg is not None and state.frame.strength < 1.0:
            grown = tools[-1]
            full = drops.tools[seg.tool_index]
            sel = owner == seg.new_object
            centre = np.asarray(full.center)
            expected[sel] = centre + (expected[sel] - centre) * (grown.radius / full.radius)
        np.testing.assert_allclose(state.points, expected, rtol=0, atol=1e-9)
        # converged: every edge of the frame within max_edge
        assert state.remesh.converged
        e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        lengths = np.linalg.norm(state.points[e[:, 0]] - state.points[e[:, 1]], axis=1)
        assert lengths.max() <= drops.max_edge * (1 + 1e-9)
        if grown is not None:  # the growing drop holds the grown insertion's volume
            vol = _object_volumes(state.points, faces, owner, state.n_objects)[seg.new_object]
            assert vol == pytest.approx(4 / 3 * math.pi * grown.radius ** 3, rel=0.03)
    # The last history frame is the still that `marble render` remeshes, up to sampling.
    last = states[plan.history_frames - 1]
    still, _ = drops.remeshed(NumpyBackend())
    np.testing.assert_allclose(
        _object_volumes(last.points, last.faces, last.owner, last.n_objects),
        _object_volumes(still.points, still.faces, still.object_id, len(drops.objects)),
        rtol=5e-3)
    for state in states[plan.history_frames:]:  # the turntable shows the final remesh
        assert state.faces is last.faces and not state.topology_changed


def test_remeshed_frames_start_from_the_previous_frame(rose: Scene) -> None:
    plan = plan_animation(rose, fps=4, seconds_per_step=1.0)
    settings = RemeshSettings.from_session(rose.session.remesh, rose.max_edge, rose.min_edge)
    rest = rose.objects[0].rest_vertices
    faces = rose.objects[0].faces
    owner = np.zeros(len(rest), np.int32)
    fewer = 0
    for state in remeshed_frames(rose, plan, NumpyBackend()):
        if state.frame.segment in (None, 0):
            continue
        tools = plan.tools_at(state.frame, rose.tools)

        def evaluate(p: np.ndarray, o: np.ndarray, tools: list = tools) -> np.ndarray:
            return NumpyBackend().deform(tools, p)

        fresh = remesh(rest, evaluate(rest, owner), faces, owner, evaluate, settings)
        # each frame refines only what its step changed since the previous frame
        assert state.remesh.splits <= fresh.splits
        fewer += state.remesh.splits < 0.5 * fresh.splits
    assert fewer >= 10  # most of the 16 tool frames


def test_camera_frames_the_union_of_all_frames(rose: Scene) -> None:
    plan = plan_animation(rose, fps=4, seconds_per_step=1.0, turntable_seconds=1.0)
    bounds = frame_bounds(evaluate_frames(rose, plan))
    center = bounds.mean(axis=0)
    radius = frame_radius(evaluate_frames(rose, plan), center)
    assert radius <= np.linalg.norm(bounds[1] - bounds[0]) / 2 + 1e-12
    aspect = 96 / 64
    camera = framing_camera(bounds, rose.session.view, aspect=aspect, radius=radius)
    half_v = math.radians(camera["view_angle"]) / 2
    half_h = math.atan(math.tan(half_v) * aspect)
    for state in evaluate_frames(rose, plan):
        assert np.all(state.points >= bounds[0]) and np.all(state.points <= bounds[1])
        cam = orbit_camera(camera, state.frame.azimuth)
        pos = np.asarray(cam["position"])
        forward = np.asarray(cam["focal_point"]) - pos
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, cam["up"])
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        rel = state.points - pos
        depth = rel @ forward
        assert np.all(depth > 0)
        assert np.all(np.abs(rel @ right) / depth <= math.tan(half_h))
        assert np.all(np.abs(rel @ up) / depth <= math.tan(half_v))


def test_orbit_camera_keeps_distance_and_returns_after_a_full_turn() -> None:
    cam = framing_camera(np.array([[-1.0, -1, -1], [1, 2, 1]]))
    d0 = np.linalg.norm(np.subtract(cam["position"], cam["focal_point"]))
    half = orbit_camera(cam, math.pi)
    assert np.linalg.norm(np.subtract(half["position"], half["focal_point"])) == pytest.approx(d0)
    assert half["position"][1] == pytest.approx(cam["position"][1])  # about the up (y) axis
    np.testing.assert_allclose(orbit_camera(cam, 2 * math.pi)["position"], cam["position"],
                               atol=1e-12)


# ---------------------------------------------------------------------------------------------
# files


def _read_gif(path: Path) -> np.ndarray:
    return np.asarray(iio.imread(path, index=None))[..., :3]


def _read_mp4(path: Path) -> tuple[list[np.ndarray], dict]:
    reader = imageio_v2.get_reader(str(path), format="FFMPEG")
    try:
        return [np.asarray(f) for f in reader], reader.get_meta_data()
    finally:
        reader.close()


def _check_frames(frames: np.ndarray, count: int, size: tuple[int, int]) -> None:
    assert len(frames) == count
    assert frames.shape[1:3] == (size[1], size[0])
    for frame in frames:  # not blank: the model is there, not only the background
        assert frame.astype(float).std() > 5
        assert np.abs(frame.astype(int) - frame[0, 0].astype(int)).max() > 60
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 1


ANIM_ARGS = ["--size", "96x64", "--fps", "2", "--seconds-per-step", "0.5", "--turntable", "1",
             "--max-edge", str(COARSE), "--backend", "numpy"]


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_tiny_film_is_written_atomically_and_reads_back(
    tmp_path: Path, suffix: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / f"rose{suffix}"
    assert _cli([str(ROSE), "-o", str(out), *ANIM_ARGS]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""  # not a terminal: no progress bar
    assert f"wrote {out} (17 frames, 96x64" in captured.out
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]  # no temporary file left
    if suffix == ".gif":
        frames = _read_gif(out)
    else:
        mp4, meta = _read_mp4(out)
        frames = np.stack(mp4)
        assert meta["fps"] == 2 and meta["codec"] == "h264"
    _check_frames(frames, 15 * 1 + 2, (96, 64))


def test_films_are_remeshed_per_frame_unless_told_not_to(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["--size", "96x64", "--fps", "2", "--seconds-per-step", "0.5", "--max-edge", "0.3",
            "--backend", "numpy"]
    remeshed, fixed, off = tmp_path / "r.gif", tmp_path / "f.gif", tmp_path / "off.gif"
    assert _cli([str(ROSE), "-o", str(remeshed), *args]) == 0
    assert _cli([str(ROSE), "-o", str(fixed), *args, "--no-remesh"]) == 0
    doc = json.loads(ROSE.read_text())
    doc["remesh"]["enabled"] = False
    session = tmp_path / "rose-off.marble.json"
    session.write_text(json.dumps(doc))
    assert _cli([str(session), "-o", str(off), *args]) == 0
    assert off.read_bytes() == fixed.read_bytes()  # the session's choice is --no-remesh's
    a, b = _read_gif(remeshed), _read_gif(fixed)
    assert a.shape == b.shape
    assert np.abs(a.astype(int) - b.astype(int)).max() > 60  # the remeshed surface differs
    capsys.readouterr()
    late = tmp_path / "late.gif"
    assert _cli([str(ROSE), "-o", str(late), *args, "--remesh-timeout", "1e-6"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--remesh-timeout" in err and "frame 1 " in err
    assert not late.exists() and sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["r.gif", "f.gif", "off.gif", "rose-off.marble.json"])


def test_failure_leaves_no_partial_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "rose.mp4"
    out.write_bytes(b"previous film")
    calls = {"n": 0}
    original = animate_cmd.OffscreenRenderer.snapshot

    def failing(self: animate_cmd.OffscreenRenderer) -> np.ndarray:
        calls["n"] += 1
        if calls["n"] == 3:
            raise RenderError("rendering failed: simulated")
        return original(self)

    monkeypatch.setattr(animate_cmd.OffscreenRenderer, "snapshot", failing)
    assert _cli([str(ROSE), "-o", str(out), *ANIM_ARGS]) == 1
    assert out.read_bytes() == b"previous film"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rose.mp4"]
    new = tmp_path / "new.gif"
    calls["n"] = 0
    assert _cli([str(ROSE), "-o", str(new), *ANIM_ARGS]) == 1
    assert not new.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rose.mp4"]


# ---------------------------------------------------------------------------------------------
# command line


@pytest.mark.parametrize(
    "extra",
    [
        ["--fps", "0"], ["--fps", "-2"], ["--fps", "abc"], ["--fps", "nan"], ["--fps", "1000"],
        ["--seconds-per-step", "0"], ["--turntable", "-1"], ["--size", "10x10"],
        ["--size", "95x64"],  # MP4 needs even sizes
        ["--max-edge", "0"], ["--max-edge", "1e-5"],  # too fine to tessellate
        ["--easing", "bounce"], ["--backend", "cuda"],
    ],
)
def test_bad_options_exit_2(tmp_path: Path, extra: list[str],
                            capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "a.mp4"
    assert _cli([str(ROSE), "-o", str(out), "--backend", "numpy", *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("marble: ") and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


def test_bad_suffix_missing_session_and_missing_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _cli([str(ROSE), "-o", str(tmp_path / "a.avi")]) == 2
    assert "unsupported format '.avi'" in capsys.readouterr().err
    assert _cli([str(tmp_path / "missing.marble.json"), "-o", str(tmp_path / "a.gif")]) == 2
    assert "file not found" in capsys.readouterr().err
    bad = tmp_path / "bad.marble.json"
    bad.write_text('{"format": "marble-session", "version": 1, "steps": [{"type": "nope"}]}')
    assert _cli([str(bad), "-o", str(tmp_path / "a.gif")]) == 2
    empty = tmp_path / "empty.marble.json"
    empty.write_text('{"format": "marble-session", "version": 1, "steps": []}')
    assert _cli([str(empty), "-o", str(tmp_path / "a.gif")]) == 2
    assert "no objects" in capsys.readouterr().err
    assert _cli([str(ROSE), "-o", str(tmp_path / "nowhere" / "a.gif")]) == 1
    assert list(tmp_path.glob("*.gif")) == []


def test_cli_wiring(tmp_path: Path) -> None:
    from app import cli

    assert "animate" in cli.COMMANDS
    assert cli.main(["animate", str(ROSE), "-o", str(tmp_path / "a.avi")]) == 2
    assert cli.main(["animate", str(ROSE), "-o", str(tmp_path / "a.gif"), "--fps", "0"]) == 2


def test_progress_bar_text_and_tty_detection() -> None:
    import io

    assert ProgressBar.format(30, 60, width=10) == "[#####.....]  50% frame 30/60"
    assert ProgressBar.format(60, 60, width=10) == "[##########] 100% frame 60/60"
    quiet = io.StringIO()
    bar = ProgressBar(3, quiet)  # a StringIO is not a terminal
    bar.update(1)
    bar.close()
    assert quiet.getvalue() == ""
    loud = io.StringIO()
    bar = ProgressBar(2, loud, enabled=True, width=4)
    bar.update(1)
    bar.update(2)
    bar.close()
    assert loud.getvalue() == "\r[##..]  50% frame 1/2\r[####] 100% frame 2/2\n"
