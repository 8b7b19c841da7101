"""Hostile mesh files (issue 16): counts that disagree with the data, headers that promise
more rows than the file holds, huge text files, and paths that are not regular files."""

from __future__ import annotations

import json
import os
import socket
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from marble_core import mesh_io as mio
from marble_core.session import SessionError, loads_session

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = Path(__file__).resolve().parent / "data" / "sessions" / "rose.marble.json"
TRI = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float32)


def read_error(path: Path) -> str:
    with pytest.raises(mio.MeshError) as exc:
        mio.read_mesh(path)
    return str(exc.value)


# =========================================================================== not regular files


def not_regular(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """name -> (path, expected message after 'NAME: ')."""
    cases = {}
    (tmp_path / "dir.obj").mkdir()
    cases["directory"] = (tmp_path / "dir.obj", "is a directory, not a mesh file")
    os.mkfifo(tmp_path / "pipe.obj")
    cases["fifo"] = (tmp_path / "pipe.obj", "is a FIFO (named pipe), not a regular file")
    (tmp_path / "zero.stl").symlink_to("/dev/zero")
    cases["device"] = (tmp_path / "zero.stl", "is a character device, not a regular file")
    (tmp_path / "broken.ply").symlink_to(tmp_path / "gone.ply")
    cases["broken-link"] = (
        tmp_path / "broken.ply", "is a broken symbolic link (its target does not exist)"
    )
    sock = tmp_path / "s.vtp"
    with socket.socket(socket.AF_UNIX) as s:
        s.bind(str(sock))
    cases["socket"] = (sock, "is a socket, not a regular file")
    cases["missing"] = (tmp_path / "nothere.obj", "file not found")
    return cases


def test_paths_that_are_not_regular_files_say_what_they_are(tmp_path: Path) -> None:
    for path, expected in not_regular(tmp_path).values():
        assert read_error(path) == f"{path.name}: {expected}"
        assert mio.mesh_path_problem(path) == expected
    with pytest.raises(mio.MeshError, match=r"^x: is a FIFO"):
        mio.check_regular_file(tmp_path / "pipe.obj", "x")
    assert mio.mesh_path_problem(EXAMPLE) is None


def test_a_fifo_is_never_opened(tmp_path: Path) -> None:
    """Opening a FIFO with no writer blocks: the read must refuse it from stat alone."""
    os.mkfifo(tmp_path / "pipe.obj")
    code = ("import sys\nfrom marble_core import mesh_io\n"
            "try:\n    mesh_io.read_mesh(sys.argv[1])\n"
            "except mesh_io.MeshError as e:\n    print(e)\n")
    res = subprocess.run([sys.executable, "-c", code, str(tmp_path / "pipe.obj")], cwd=ROOT,
                         capture_output=True, text=True, timeout=60,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert res.stdout.strip() == "pipe.obj: is a FIFO (named pipe), not a regular file"


def test_session_mesh_path_says_what_it_is(tmp_path: Path) -> None:
    cases = not_regular(tmp_path)
    for name, (path, expected) in cases.items():
        doc = json.loads(EXAMPLE.read_text(encoding="utf-8"))
        doc["steps"] = [{"type": "object", "shape": {"kind": "mesh", "path": path.name}}]
        with pytest.raises(SessionError) as exc:
            loads_session(json.dumps(doc), source="s.marble.json", base_dir=tmp_path)
        text = str(exc.value)
        assert "steps[0].shape.path" in text, name
        if name == "missing":
            assert f"mesh file not found: {str(path)!r}" in text
        else:
            assert f"mesh file {str(path)!r} {expected}" in text, text


# =========================================================================== counts vs data


def stl(n_declared: int, n_written: int) -> bytes:
    tri = np.zeros(n_written, dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    tri["v"] = TRI
    tri["v"][:, :, 2] = np.arange(n_written)[:, None]  # distinct triangles
    return b"\0" * 80 + struct.pack("<I", n_declared) + tri.tobytes()


def test_binary_stl_count_must_match_the_file_size(tmp_path: Path) -> None:
    path = tmp_path / "more.stl"
    path.write_bytes(stl(2, 4))
    assert read_error(path) == (
        "more.stl: binary STL does not match its size: the header announces 2 triangles "
        "(184 bytes) but the file has 284 bytes"
    )
    path.write_bytes(stl(4, 2))
    assert "binary STL is truncated: the header announces 4 triangles (284 bytes) but the " \
        "file has 184 bytes" in read_error(path)
    path.write_bytes(b"solid binary header".ljust(80) + stl(2, 2)[80:])
    assert mio.read_mesh(path).faces.shape == (2, 3)  # 'solid' header, exact size: binary
