"""Files and terminals (issue 16): escaped output, mesh paths kept to the session's folder,
outputs that follow symlinks, refuse read-only targets, keep modes and clean up after kills."""

from __future__ import annotations

import json
import os
import re
import signal
import stat
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from marble_core import fileutil
from marble_core.mesh_io import MeshError, write_mesh
from marble_core.scene import Scene
from marble_core.session import (
    MeshShape,
    Session,
    SessionError,
    load_session,
    loads_session,
    save_session,
)

ROOT = Path(__file__).resolve().parents[1]
TET = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
HOSTILE = "\x1b[2J\x1b]0;owned\x07two\nlines\x9b31m<b>bold</b>\u202eevil"
#: Every control character but the newline that ends a line; C1 controls; bidi overrides.
CONTROL = re.compile("[\x00-\x09\x0b-\x1f\x7f-\x9f\u202a-\u202e\u2066-\u2069\u2028\u2029]")
V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def session_doc(*steps: dict, title: str | None = None) -> dict:
    doc: dict = {"format": "marble-session", "version": 1, "remesh": {"max_edge": 0.5},
                 "steps": list(steps)}
    if title is not None:
        doc["metadata"] = {"title": title}
    return doc


def mesh_step(path: str, name: str | None = None) -> dict:
    step: dict = {"type": "object", "shape": {"kind": "mesh", "path": path}}
    if name is not None:
        step["name"] = name
    return step


def ball(name: str | None = None) -> dict:
    step: dict = {"type": "object",
                  "shape": {"kind": "sphere", "center": [0, 0, 0], "radius": 1.0}}
    if name is not None:
        step["name"] = name
    return step


def write(path: Path, doc: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))
    return path


@pytest.fixture
def layout(tmp_path: Path) -> dict[str, Path]:
    """A project folder with a mesh inside, and a private folder beside it."""
    project, private = tmp_path / "project", tmp_path / "private"
    (project / "meshes").mkdir(parents=True)
    private.mkdir()
    (project / "meshes" / "tet.obj").write_text(TET)
    (private / "secret.obj").write_text(TET)
    return {"project": project, "private": private}


def dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


# =============================================================================== terminals


def test_printable_escapes_controls_and_keeps_text() -> None:
    from marble_core.text import printable

    assert printable(HOSTILE) == ("\\x1b[2J\\x1b]0;owned\\x07two\\x0alines\\x9b31m<b>bold</b>"
                                  "\\u202eevil")
    assert printable("Überraschung — 漢字 ✓") == "Überraschung — 漢字 ✓"
    assert printable("bad\udcffname") == "bad\\udcffname"  # undecodable file names print


def test_info_escapes_the_title_and_object_names(tmp_path: Path, capsys) -> None:
    path = write(tmp_path / "s.marble.json", session_doc(ball(HOSTILE), title=HOSTILE))
    assert main(["info", str(path), "--backend", "numpy", "--no-remesh"]) == 0
    out = capsys.readouterr().out
    assert not CONTROL.search(out)
    lines = out.splitlines()
    assert len(lines) == 3  # summary, tessellation, one object: the "\n" faked none
    assert lines[0].startswith("\\x1b[2J\\x1b]0;owned\\x07two\\x0alines\\x9b31m")
    assert "[0] \\x1b[2J" in lines[2]


def test_info_json_escapes_too(tmp_path: Path, capsys) -> None:
    path = write(tmp_path / "s.marble.json", session_doc(ball(HOSTILE), title=HOSTILE))
    assert main(["info", str(path), "--json", "--backend", "numpy", "--no-remesh"]) == 0
    out = capsys.readouterr().out
    assert not CONTROL.search(out)
    assert json.loads(out)["title"] == HOSTILE


def test_validate_and_errors_escape_file_names(tmp_path: Path, capsys) -> None:
    odd = write(tmp_path / "a\x1b]0;x\x07\x9bb.marble.json", session_doc(ball()))
    assert main(["validate", str(odd)]) == 0
    out = capsys.readouterr().out
    assert not CONTROL.search(out) and out.count("\n") == 1 and "\\x1b]0;x\\x07" in out
    missing = tmp_path / "m\x1b[2J\nfake line.marble.json"
    for argv in (["validate", str(missing)], ["export", str(missing), "-o", "o.obj"],
                 ["section", str(missing), "--plane", "0,0,0,0,0,1", "-o", "o.png"],
                 ["animate", str(missing), "-o", "o.gif"],
                 ["vary", str(missing), "-n", "1", "-o", str(tmp_path / "v")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and not CONTROL.search(err), argv
        assert "m\\x1b[2J\\x0afake line" in err


def test_export_escapes_the_output_name(tmp_path: Path, capsys) -> None:
    path = write(tmp_path / "s.marble.json", session_doc(ball()))
    out = tmp_path / "o\x1b]0;t\x07.obj"
    assert main(["export", str(path), "-o", str(out), "--backend", "numpy", "--no-remesh"]) == 0
    text = capsys.readouterr().out
    assert out.exists() and not CONTROL.search(text) and "o\\x1b]0;t\\x07.obj" in text


def test_session_errors_escape_values(tmp_path: Path, capsys) -> None:
    doc = session_doc(ball())
    doc["steps"][0]["color"] = "\x1b[31m\x9b"
    path = write(tmp_path / "s.marble.json", doc)
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert "steps[0].color" in err and not CONTROL.search(err) and err.count("\n") == 1


# =============================================================================== mesh paths


def test_inside_paths_load_and_outside_paths_are_refused(layout: dict[str, Path]) -> None:
    project, private = layout["project"], layout["private"]
    inside = write(project / "s.marble.json", session_doc(mesh_step("meshes/tet.obj")))
    assert len(Scene.from_session(load_session(inside)).objects[0].rest_vertices) == 4
    (project / "meshes" / "link.obj").symlink_to(project / "meshes" / "tet.obj")
    assert load_session(write(project / "l.marble.json", session_doc(
        mesh_step("meshes/link.obj"))))  # a link that stays inside is fine
    (project / "out").symlink_to(private)
    (project / "bad.obj").symlink_to(private / "secret.obj")
    for written in ("../private/secret.obj", str(private / "secret.obj"), "out/secret.obj",
                    "bad.obj", "meshes/../../private/secret.obj"):
        path = write(project / "s.marble.json", session_doc(ball(), mesh_step(written)))
        with pytest.raises(SessionError) as info:
            load_session(path)
        message = str(info.value)
        assert message == (f"s.marble.json: steps[1].shape.path: {json.dumps(written)} leaves "
                           "the session's folder (use --allow-outside)")
        if not Path(written).is_absolute():
            assert str(private) not in message and str(project) not in message
        session = load_session(path, allow_outside=True)
        assert session.allow_outside
        assert len(Scene.from_session(session).objects[1].rest_vertices) == 4


def test_outside_errors_do_not_tell_whether_the_file_exists(layout: dict[str, Path]) -> None:
    project = layout["project"]
    messages = []
    for written in ("../private/secret.obj", "../private/nothing.obj"):
        path = write(project / "s.marble.json", session_doc(mesh_step(written)))
        with pytest.raises(SessionError) as info:
            load_session(path)
        messages.append(str(info.value).replace(written, "X"))
    assert messages[0] == messages[1]


def test_not_found_shows_the_path_as_written(layout: dict[str, Path]) -> None:
    project = layout["project"]
    path = write(project / "s.marble.json", session_doc(mesh_step("meshes/gone.obj")))
    with pytest.raises(SessionError) as info:
        load_session(path)
    assert str(info.value) == 's.marble.json: steps[0].shape.path: mesh file not found: ' \
        '"meshes/gone.obj"'
    path = write(project / "s.marble.json", session_doc(mesh_step("../private/gone.obj")))
    with pytest.raises(SessionError, match='not found: "../private/gone.obj"$'):
        load_session(path, allow_outside=True)


def test_the_scene_refuses_outside_paths_of_any_session(layout: dict[str, Path]) -> None:
    project = layout["project"]
    text = json.dumps(session_doc(mesh_step("../private/secret.obj")))
    session = loads_session(text, source="s.json")  # no folder: nothing checked yet
    with pytest.raises(SessionError, match=r"^s\.json: steps\[0\]\.shape\.path: .* leaves"):
        Scene.from_session(session, base_dir=project)
    assert Scene.from_session(session, base_dir=project, allow_outside=True).objects
    with pytest.raises(SessionError, match="leaves the session's folder"):
        loads_session(text, base_dir=project)


CLI_READERS = [
    ["render", "{s}", "-o", "{o}/x.png"],
    ["export", "{s}", "-o", "{o}/x.obj"],
    ["info", "{s}"],
    ["validate", "{s}"],
    ["section", "{s}", "--plane", "0,0,0,0,0,1", "-o", "{o}/x.png"],
    ["animate", "{s}", "-o", "{o}/x.gif"],
    ["vary", "{s}", "-n", "1", "-o", "{o}/v"],
]


@pytest.mark.parametrize("argv", CLI_READERS, ids=lambda a: a[0])
def test_every_command_needs_allow_outside(argv: list[str], layout: dict[str, Path],
                                           tmp_path: Path, capsys) -> None:
    session = write(layout["project"] / "s.marble.json",
                    session_doc(mesh_step("../private/secret.obj")))
    args = [a.format(s=session, o=tmp_path) for a in argv]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err == ('marble: s.marble.json: steps[0].shape.path: "../private/secret.obj" '
                   "leaves the session's folder (use --allow-outside)\n")
    assert not (tmp_path / "x.png").exists() and not (tmp_path / "v").exists()
    parser_help = subprocess.run(
        [sys.executable, "-m", "app.cli", argv[0], "--help"], capture_output=True, text=True,
        cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, check=True).stdout
    assert "--allow-outside" in parser_help


def test_allow_outside_lets_the_commands_read_them(layout: dict[str, Path], tmp_path: Path,
                                                   capsys) -> None:
    session = write(layout["project"] / "s.marble.json",
                    session_doc(mesh_step("../private/secret.obj")))
    assert main(["validate", str(session), "--allow-outside"]) == 0
    out = tmp_path / "x.ply"
    assert main(["export", str(session), "-o", str(out), "--allow-outside", "--no-remesh",
                 "--backend", "numpy"]) == 0
    assert out.stat().st_size > 0
    capsys.readouterr()


def test_gui_command_has_the_flag() -> None:
    from app.cli import build_parser

    args = build_parser().parse_args(["gui", "s.marble.json", "--allow-outside"])
    assert args.allow_outside


def test_rebase_for_another_folder(layout: dict[str, Path], tmp_path: Path) -> None:
    from marble_core.session import rebase_mesh_paths

    project = layout["project"]
    session = load_session(write(project / "s.marble.json",
                                 session_doc(mesh_step("meshes/tet.obj"))))
    moved = rebase_mesh_paths(session, project / "meshes")
    assert moved.steps[0].shape.path == "tet.obj" and moved.base_dir == project / "meshes"
    away = rebase_mesh_paths(session, tmp_path / "elsewhere")
    assert away.steps[0].shape.path == "../project/meshes/tet.obj"
    # An absolute path into the new folder becomes relative: the file then loads plainly.
    absolute = Session.new([{"type": "object", "shape": {
        "kind": "mesh", "path": str(project / "meshes" / "tet.obj")}}]).located(tmp_path)
    assert rebase_mesh_paths(absolute, project).steps[0].shape.path == "meshes/tet.obj"
    assert isinstance(absolute.steps[0].shape, MeshShape)


# =============================================================================== outputs


def plant(target: Path, pid: int) -> Path:
    """A temporary file of ``target`` as a writer process ``pid`` leaves it when killed."""
    tmp = target.parent / f".{target.name}.{pid}-0123abcd.tmp{target.suffix}"
    tmp.write_bytes(b"x" * 1000)
    return tmp


@pytest.fixture
def live_pid():
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    yield proc.pid
    proc.kill()
    proc.wait()


def test_sigkill_during_an_export_leaves_a_temporary_the_next_export_removes(
        tmp_path: Path) -> None:
    session = write(tmp_path / "s.marble.json", session_doc(ball()))
    target = tmp_path / "out.obj"
    # A real `marble export` whose fsync hangs: it is killed with its temporary file written.
    code = textwrap.dedent(f"""
        import os, time
        os.fsync = lambda fd: time.sleep(60)
        from app.cli import main
        main(["export", {str(session)!r}, "-o", {str(target)!r}, "--no-remesh",
              "--backend", "numpy"])
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        deadline = time.monotonic() + 120
        while not (left := [p for p in tmp_path.iterdir() if p.name.startswith(".")]):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(0.5)  # let it finish writing and reach fsync
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert len(left) == 1 and left[0].stat().st_size > 1000 and not target.exists()
    write_mesh(target, V, F)  # the next export
    assert not left[0].exists() and target.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.obj", "s.marble.json"]


@pytest.mark.parametrize("kind", ["mesh", "png", "session", "film"])
def test_stale_temporaries_of_dead_writers_are_removed(kind: str, tmp_path: Path,
                                                       live_pid: int) -> None:
    target = tmp_path / {"mesh": "out.obj", "png": "out.png", "session": "s.marble.json",
                         "film": "out.gif"}[kind]
    stale, busy = plant(target, dead_pid()), plant(target, live_pid)
    other = plant(tmp_path / "other.obj", dead_pid())  # another target's: not ours to judge
    write_output(kind, target)
    assert not stale.exists() and busy.exists() and other.exists()


def write_output(kind: str, target: Path) -> None:
    if kind == "mesh":
        write_mesh(target, V, F)
    elif kind == "png":
        from marble_core.render import write_png_atomic

        write_png_atomic(np.zeros((4, 4, 3), np.uint8), target)
    elif kind == "session":
        save_session(loads_session(json.dumps(session_doc(ball()))), target)
    else:
        from app.animate_cmd import write_frames

        write_frames([np.zeros((16, 16, 3), np.uint8)] * 2, target, fps=10, size=(16, 16))


def test_temporaries_of_earlier_versions_are_removed_too(tmp_path: Path, live_pid: int) -> None:
    target = tmp_path / "out.obj"
    old_mesh = tmp_path / ".out.obj.tmp-0123abcd.obj"  # pid-less: judged by its age
    fresh_mesh = tmp_path / ".out.obj.tmp-4567abcd.obj"
    old_style = tmp_path / f".out.{dead_pid()}-0123abcd.tmp.obj"  # films and images
    busy_style = tmp_path / f".out.{live_pid}-0123abcd.tmp.obj"
    for p in (old_mesh, fresh_mesh, old_style, busy_style):
        p.write_bytes(b"x")
    two_days_ago = time.time() - 2 * 86400
    os.utime(old_mesh, (two_days_ago, two_days_ago))
    write_mesh(target, V, F)
    assert not old_mesh.exists() and not old_style.exists()
    assert fresh_mesh.exists() and busy_style.exists()


@pytest.mark.parametrize("kind", ["mesh", "png", "session", "film"])
def test_read_only_targets_are_refused(kind: str, tmp_path: Path) -> None:
    target = tmp_path / {"mesh": "out.obj", "png": "out.png", "session": "s.marble.json",
                         "film": "out.gif"}[kind]
    target.write_bytes(b"keep me")
    target.chmod(0o444)
    with pytest.raises((OSError, MeshError), match="is read-only \\(refusing to replace it\\)"):
        write_output(kind, target)
    assert target.read_bytes() == b"keep me" and stat.S_IMODE(target.stat().st_mode) == 0o444
    assert sorted(p.name for p in tmp_path.iterdir()) == [target.name]


@pytest.mark.parametrize("command", ["export", "render"])
def test_cli_refuses_a_read_only_output(command: str, tmp_path: Path, capsys) -> None:
    session = write(tmp_path / "s.marble.json", session_doc(ball()))
    out = tmp_path / ("o.obj" if command == "export" else "o.png")
    out.write_bytes(b"keep me")
    out.chmod(0o444)
    size = ["--size", "32x32"] if command == "render" else []
    assert main([command, str(session), "-o", str(out), "--no-remesh", "--backend", "numpy",
                 *size]) == 1
    err = capsys.readouterr().err
    assert err == f"marble: {out}: is read-only (refusing to replace it)\n"
    assert out.read_bytes() == b"keep me"


@pytest.mark.parametrize("kind", ["mesh", "png", "session", "film"])
def test_a_replaced_file_keeps_its_mode(kind: str, tmp_path: Path) -> None:
    target = tmp_path / {"mesh": "out.obj", "png": "out.png", "session": "s.marble.json",
                         "film": "out.gif"}[kind]
    target.write_bytes(b"old")
    target.chmod(0o640)
    write_output(kind, target)
    assert target.read_bytes() != b"old"
    assert stat.S_IMODE(target.stat().st_mode) == 0o640


@pytest.mark.parametrize("kind", ["mesh", "png", "session", "film"])
def test_a_symlinked_output_is_followed(kind: str, tmp_path: Path) -> None:
    name = {"mesh": "out.obj", "png": "out.png", "session": "s.marble.json",
            "film": "out.gif"}[kind]
    (tmp_path / "real").mkdir()
    real = tmp_path / "real" / name
    real.write_bytes(b"old")
    link = tmp_path / name
    link.symlink_to(real)
    write_output(kind, link)
    assert link.is_symlink() and os.readlink(link) == str(real)
    assert real.read_bytes() != b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([name, "real"])


def test_outputs_that_are_not_regular_files_are_refused(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe.obj"
    os.mkfifo(fifo)
    with pytest.raises(MeshError, match="pipe.obj: is not a regular file"):
        write_mesh(fifo, V, F)
    assert stat.S_ISFIFO(fifo.lstat().st_mode)


def test_a_failed_write_names_the_target(tmp_path: Path, monkeypatch, capsys) -> None:
    target = tmp_path / "out.png"
    with pytest.raises(OSError) as info:
        fileutil.atomic_write_bytes(tmp_path / "missing" / "out.png", b"x")
    assert info.value.filename == str(tmp_path / "missing" / "out.png")
    real_replace = os.replace

    def full_disk(src, dst) -> None:
        if Path(dst).name.startswith("out."):
            raise OSError(28, "No space left on device", str(src))
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", full_disk)
    with pytest.raises(OSError) as info:
        fileutil.atomic_write_bytes(target, b"x")
    assert info.value.filename == str(target) and info.value.strerror == (
        "No space left on device")
    session = write(tmp_path / "s.marble.json", session_doc(ball()))
    for command, out in (("export", tmp_path / "out.obj"), ("render", target)):
        argv = [command, str(session), "-o", str(out), "--no-remesh", "--backend", "numpy"]
        assert main(argv + (["--size", "32x32"] if command == "render" else [])) == 1
        err = capsys.readouterr().err
        assert out.name in err and "No space left" in err and ".tmp" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.marble.json"]


def test_read_only_session_is_refused_by_save(tmp_path: Path) -> None:
    path = tmp_path / "s.marble.json"
    save_session(Session.new(), path)
    path.chmod(0o444)
    with pytest.raises(OSError, match="cannot save .*s.marble.json.*is read-only"):
        save_session(loads_session(json.dumps(session_doc(ball()))), path)
    assert load_session(path) == Session.new()
    assert not (tmp_path / "s.marble.json.bak").exists()


def test_the_animation_dialog_glob_finds_the_temporaries(tmp_path: Path) -> None:
    from marble_core.fileutil import atomic_path, temporary_glob

    out = tmp_path / "film [1].mp4"
    with atomic_path(out) as tmp:
        found = list(tmp_path.glob(temporary_glob(out, os.getpid())))
        assert found == [tmp]
        tmp.write_bytes(b"frames")
    assert out.read_bytes() == b"frames"
    assert time.time() - out.stat().st_mtime < 60
