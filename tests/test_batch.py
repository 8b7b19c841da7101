"""Batch work on Dask: render/export/info batches, vary and animate split into tasks, faults.

One module-scoped LocalCluster of 2 worker processes (the scheduler gives up on a task after
its retries, as ``marble``'s own local cluster does), and a cluster of their own for the tests
that kill workers; the commands reach them with ``--scheduler``. Tiny sessions with
``--no-remesh`` or small sizes where the point is the plumbing, real demos where remeshing
matters.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import dask
import distributed
import pytest

from app import batch
from app.cli import main

ROOT = Path(__file__).resolve().parents[1]
SESSIONS = ROOT / "assets" / "sessions"
ROSE = SESSIONS / "fig8-rose.marble.json"
WELD = SESSIONS / "fig5-weld.marble.json"
TINY = ["--size", "64x48", "--no-remesh", "--backend", "numpy"]


def _tiny_doc(twist: float) -> dict:
    return {
        "format": "marble-session", "version": 1, "remesh": {"max_edge": 0.3},
        "steps": [
            {"type": "object", "shape": {"kind": "sphere", "center": [0, 0, 0], "radius": 1.0}},
            {"type": "weld", "point": [0.3, 0, 0], "direction": [0, 1, 0], "twist": twist},
        ],
    }


def _local_cluster():
    """2 worker processes importing this checkout's code, with the batch's retry rule."""
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), old) if p)
    with dask.config.set({"distributed.scheduler.allowed-failures": batch.MAX_RETRIES}):
        local = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                         dashboard_address=None, silence_logs=50,
                                         **batch.LOCAL_CLUSTER_QUIET)
    client = distributed.Client(local)
    try:
        yield local, client
    finally:
        client.close()
        local.close()
        if old is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old


@pytest.fixture(scope="module")
def cluster():
    """The module's cluster, for the tests that leave its workers alive."""
    yield from _local_cluster()


@pytest.fixture
def own_cluster():
    """A cluster of one test's own, for the tests that kill workers: a later test never waits
    on a nanny's restarts (on a busy host they took minutes)."""
    yield from _local_cluster()


@pytest.fixture(scope="module")
def address(cluster) -> str:
    return cluster[0].scheduler_address


@pytest.fixture
def tiny(tmp_path: Path) -> list[Path]:
    folder = tmp_path / "in"
    folder.mkdir()
    paths = []
    for i, twist in enumerate((0.5, 1.5)):
        path = folder / f"tiny{i}.marble.json"
        path.write_text(json.dumps(_tiny_doc(twist)))
        paths.append(path)
    return paths


def _results(out: str) -> list[dict]:
    return [json.loads(line) for line in out.splitlines() if line.startswith("{")]


def test_workers_import_this_checkout(cluster) -> None:
    _, client = cluster

    def where() -> str:
        import app

        return app.__file__

    files = client.run(where)
    assert len(files) == 2
    assert all(Path(f).resolve() == ROOT / "app" / "__init__.py" for f in files.values())


def test_render_batch_is_byte_identical_skips_complete_outputs_and_force_redoes(
    tmp_path: Path, tiny: list[Path], cluster, address: str,
    capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    argv = ["render", str(tiny[0].parent), str(ROSE), "-o", f"{out}/", "--size", "96x64",
            "--backend", "numpy", "--scheduler", address, "--json"]
    assert main(argv) == 0  # a folder of two tiny sessions and a remeshed demo
    results = _results(capsys.readouterr().out)
    assert sorted(Path(r["output"]).name for r in results) == [
        "fig8-rose.png", "tiny0.png", "tiny1.png"]
    assert all(r["error"] is None and not r["skipped"] and r["seconds"] > 0 for r in results)
    assert sorted(p.name for p in out.iterdir()) == ["fig8-rose.png", "tiny0.png", "tiny1.png"]
    for session in (*tiny, ROSE):  # each alone, no Dask: the same bytes
        alone = tmp_path / f"alone-{batch.session_stem(session)}.png"
        assert main(["render", str(session), "-o", str(alone), "--size", "96x64",
                     "--backend", "numpy"]) == 0
        assert alone.read_bytes() == (out / f"{batch.session_stem(session)}.png").read_bytes()
    capsys.readouterr()

    def qt_loaded() -> bool:
        import sys

        return any(name.split(".")[0] in ("PySide6", "pyvistaqt") for name in sys.modules)

    assert not any(cluster[1].run(qt_loaded).values())  # tasks never import Qt

    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    assert main(argv) == 0
    assert all(r["skipped"] for r in _results(capsys.readouterr().out))
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before

    later = time.time() + 5  # the session edited after its output: redone, the others skipped
    os.utime(tiny[1], (later, later))
    assert main(argv) == 0
    redone = {Path(r["output"]).name for r in _results(capsys.readouterr().out)
              if not r["skipped"]}
    assert redone == {"tiny1.png"}
    assert main([*argv, "--force"]) == 0
    assert not any(r["skipped"] for r in _results(capsys.readouterr().out))


def test_a_bad_session_among_good_ones_fails_alone(
    tmp_path: Path, tiny: list[Path], address: str, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tiny[0].parent / "bad.marble.json"
    bad.write_text('{"format": "marble-session", "version": 1, "steps": [{"type": "line"}]}')
    missing = tiny[0].parent / "missing.marble.json"
    out = tmp_path / "out"
    code = main(["export", str(tiny[0]), str(bad), str(missing), str(tiny[1]), "-o", str(out),
                 "--format", "ply", "--no-remesh", "--backend", "numpy",
                 "--scheduler", address])
    assert code == 1
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 3, lines  # one line per failure and a summary, no traceback
    assert any(line.startswith("marble: bad.marble.json: steps[0]") for line in lines)
    assert any("missing.marble.json" in line for line in lines)
    assert lines[-1].startswith("marble: export: 4 sessions to ")
    assert "2 written, 0 skipped, 2 failed" in lines[-1]
    assert sorted(p.name for p in out.iterdir()) == ["tiny0.ply", "tiny1.ply"]
    alone = tmp_path / "alone.ply"
    assert main(["export", str(tiny[1]), "-o", str(alone), "--no-remesh",
                 "--backend", "numpy"]) == 0
    assert alone.read_bytes() == (out / "tiny1.ply").read_bytes()


def test_info_batch_writes_one_json_document_per_session(
    tmp_path: Path, tiny: list[Path], address: str, capsys: pytest.CaptureFixture[str]
) -> None:
    pattern = str(tiny[0].parent / "tiny*.marble.json")  # a quoted glob
    out = tmp_path / "info"
    assert main(["info", pattern, "-o", str(out), "--no-remesh", "--backend", "numpy",
                 "--scheduler", address]) == 0
    docs = {p.name: json.loads(p.read_text()) for p in out.iterdir()}
    assert sorted(docs) == ["tiny0.info.json", "tiny1.info.json"]
    assert all(d["steps"] == 2 and d["remesh"] is None for d in docs.values())
    assert "2 written, 0 skipped, 0 failed" in capsys.readouterr().out


def test_shared_dir_stages_sessions_and_their_meshes_and_brings_outputs_back(
    tmp_path: Path, tiny: list[Path], address: str
) -> None:
    mesh = tmp_path / "spot.obj"  # named by a relative path that leaves the session's folder
    mesh.write_bytes((ROOT / "tests" / "data" / "models" / "spot.obj").read_bytes())
    spot = tiny[0].parent / "spot.marble.json"
    spot.write_text(json.dumps({
        "format": "marble-session", "version": 1,
        "steps": [{"type": "object", "shape": {"kind": "mesh", "path": "../spot.obj"}},
                  {"type": "weld", "point": [0, 0, 0], "direction": [0, 1, 0], "twist": 1.0}],
    }))
    shared, out = tmp_path / "shared", tmp_path / "out"
    shared.mkdir()
    assert main(["render", str(spot), str(tiny[0]), "-o", str(out), *TINY,
                 "--scheduler", address, "--shared-dir", str(shared)]) == 1, \
        "a mesh outside the session's folder needs --allow-outside, in a batch too"
    assert not (out / "spot.png").exists()
    assert main(["render", str(spot), str(tiny[0]), "-o", str(out), *TINY, "--allow-outside",
                 "--scheduler", address, "--shared-dir", str(shared)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["spot.png", "tiny0.png"]
    assert list(shared.iterdir()) == []  # the staging folder is removed
    alone = tmp_path / "alone.png"
    assert main(["render", str(spot), "-o", str(alone), *TINY, "--allow-outside"]) == 0
    assert alone.read_bytes() == (out / "spot.png").read_bytes()


def test_batch_usage_errors_are_one_line(tmp_path: Path, tiny: list[Path],
                                         capsys: pytest.CaptureFixture[str]) -> None:
    afile = tmp_path / "file.png"
    afile.write_bytes(b"x")
    assert main(["render", str(tiny[0]), str(tiny[1]), "-o", str(afile)]) == 2
    assert main(["render", str(tmp_path / "none*.marble.json"), "-o", str(tmp_path)]) == 2
    assert main(["info", str(tiny[0]), str(tiny[1])]) == 2
    same = tmp_path / "other"
    same.mkdir()
    (same / tiny[0].name).write_text(tiny[0].read_text())
    assert main(["render", str(tiny[0]), str(same / tiny[0].name), "-o", str(tmp_path / "o")]) == 2
    assert main(["render", str(tiny[0]), str(tiny[1]), "-o", str(tmp_path / "new.png")]) == 2
    assert main(["export", str(tiny[0]), "-o", str(tmp_path / "x.ply"), "--format", "stl"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 6 and all(line.startswith("marble: ") for line in lines)
    assert "names a .png file" in lines[4]
    assert lines[5] == ("marble: export: --format is only for several sessions, a glob or "
                        "a folder with -o DIR")
    assert not any((tmp_path / name).exists() for name in ("o", "new.png", "x.ply"))
    assert "no file matches" in lines[1] and "need -o DIR" in lines[2]
    assert "same output name" in lines[3]


def test_vary_is_byte_identical_whatever_the_number_of_workers(
    tmp_path: Path, address: str
) -> None:
    args = ["vary", str(ROSE), "-n", "3", "--seed", "7", "--thumb-size", "64x48",
            "--max-edge", "0.15", "--backend", "numpy"]
    assert main([*args, "-o", str(tmp_path / "alone")]) == 0  # one process, no Dask
    assert main([*args, "-o", str(tmp_path / "two"), "--scheduler", address]) == 0
    assert main([*args, "-o", str(tmp_path / "one"), "--workers", "1"]) == 0

    def files(name: str) -> dict[str, bytes]:
        return {p.name: p.read_bytes() for p in sorted((tmp_path / name).iterdir())}

    alone = files("alone")
    assert len(alone) == 4 and "contact-sheet.png" in alone  # no work folder left
    assert files("two") == alone
    assert files("one") == alone


def test_animate_frame_ranges_give_the_whole_films_frames(
    tmp_path: Path, address: str
) -> None:
    # Remeshed frames: each range replays the incremental remesh from frame 0 undrawn.
    args = ["animate", str(ROSE), "--size", "96x64", "--fps", "2", "--seconds-per-step",
            "0.5", "--max-edge", "0.3", "--turntable", "1", "--backend", "numpy"]
    alone = tmp_path / "alone.gif"
    assert main([*args, "-o", str(alone)]) == 0
    split = tmp_path / "split.gif"
    assert main([*args, "-o", str(split), "--scheduler", address,
                 "--frames-per-task", "2"]) == 0  # 7 frames: 4 ranges, the last one short
    assert split.read_bytes() == alone.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["alone.gif", "split.gif"]


def _kill_first_worker_with_a_task(client, killed: list[int], stop: threading.Event) -> None:
    """Poll the scheduler; SIGKILL the first worker that holds a task (once)."""
    while not stop.is_set():
        busy = [w for w, keys in client.processing().items() if keys]
        if busy:
            pid = client.run(os.getpid, workers=busy[:1])[busy[0]]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)
            return
        time.sleep(0.01)


def test_a_worker_killed_while_it_holds_a_task_is_replaced_and_the_batch_completes(
    tmp_path: Path, own_cluster, capsys: pytest.CaptureFixture[str]
) -> None:
    local, client = own_cluster
    address = local.scheduler_address
    out = tmp_path / "out"
    killed: list[int] = []
    stop = threading.Event()
    killer = threading.Thread(target=_kill_first_worker_with_a_task,
                              args=(client, killed, stop))
    killer.start()
    try:  # fig5-weld remeshes for seconds: the kill lands while it runs
        code = main(["render", str(WELD), str(ROSE), "-o", str(out), "--size", "64x48",
                     "--backend", "numpy", "--scheduler", address, "--json"])
    finally:
        stop.set()
        killer.join()
    assert code == 0
    assert len(killed) == 1
    results = _results(capsys.readouterr().out)
    assert all(r["error"] is None for r in results)
    alone = tmp_path / "alone.png"
    assert main(["render", str(WELD), "-o", str(alone), "--size", "64x48",
                 "--backend", "numpy"]) == 0
    assert (out / "fig5-weld.png").read_bytes() == alone.read_bytes()


def test_a_task_that_keeps_killing_workers_is_reported_failed(own_cluster) -> None:
    _, client = own_cluster

    def crash(_x: int) -> dict:
        os.kill(os.getpid(), signal.SIGKILL)
        return {"error": None}

    def fine(x: int) -> dict:
        return {"error": None, "value": x}

    results = batch.run_calls(client, crash, [(1,)])
    assert "died 3 times" in results[0]["error"] and "\n" not in results[0]["error"]
    assert batch.run_calls(client, fine, [(2,), (3,)]) == [
        {"error": None, "value": 2}, {"error": None, "value": 3}]


def test_temporaries_of_dead_writers_are_swept_and_live_ones_kept(tmp_path: Path) -> None:
    from marble_core.fileutil import temporary_glob

    out = tmp_path / "a.png"
    dead = tmp_path / temporary_glob(out, 2**22 + 12345).replace("*", "deadbeef")  # no such pid
    live = tmp_path / temporary_glob(out, os.getpid()).replace("*", "cafecafe")
    other = tmp_path / temporary_glob(tmp_path / "b.png", 2**22 + 12345).replace("*", "deadbeef")
    for path in (dead, live, other):
        path.write_bytes(b"partial")
    assert batch.sweep_temporaries([out]) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live.name, other.name])


def test_progress_line_counts_and_rate() -> None:
    bar = batch.BatchProgress(4, enabled=False)
    bar.result()
    bar.result(failed=True)
    bar.result(skipped=True)
    text = bar.text(running=1)
    assert text.startswith("[" + "#" * 18 + "......] 2/4 done, 1 failed, 1 running, 1 skipped")
    assert text.endswith("items/min")


def test_local_workers_share_the_cores_out(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in batch.THREAD_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    env = batch.worker_environment(2, cores=8)
    assert set(env) == set(batch.THREAD_VARIABLES) and set(env.values()) == {"4"}
    assert set(batch.worker_environment(4, cores=2).values()) == {"1"}
    monkeypatch.setenv("LP_NUM_THREADS", "3")  # the user's choice stays
    assert "LP_NUM_THREADS" not in batch.worker_environment(2, cores=8)
    monkeypatch.delenv("LP_NUM_THREADS")
    with batch.dask_client(None, 2) as client:  # the local cluster's workers get them
        seen = client.run(lambda: os.environ.get("LP_NUM_THREADS"))
    share = str(max(1, (os.cpu_count() or 1) // 2))
    assert sorted(seen.values()) == [share, share]


def test_bench_batch_reports_speedup_and_scaling() -> None:
    from app.bench import run_batch_bench
    from app.cli import build_parser

    report = run_batch_bench(build_parser(), quick=True)
    rows = report["rows"]
    assert [r["workers"] for r in rows] == [1, 1, 2]
    cores = os.cpu_count() or 1
    assert [r["threads_each"] for r in rows] == [cores, 1, max(1, cores // 2)]
    assert all(not r["failed"] for r in rows) and report["items"] == 9
    assert set(report["speedup"]) == set(report["scaling"]) == {"1", "2"}
    assert report["speedup"]["1"] == 1.0
    assert report["scaling"]["2"] == pytest.approx(rows[2]["items_per_s"] / rows[1]["items_per_s"],
                                                   abs=0.01)
