"""The wheel: built from this checkout, installed in a fresh environment, it renders its demo.

The fresh virtual environment sees this environment's dependencies through a path file (no
download, no copy of VTK) but not the checkout: the editable install's finder is not loaded
there, and the commands run from an empty folder.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Built from a copy of the sources: setuptools' build/ folder in the checkout would keep
    # files that the sources no longer have.
    src = tmp_path_factory.mktemp("src")
    skip = shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc")
    for name in ("app", "marble_core", "opencl", "assets"):
        shutil.copytree(ROOT / name, src / name, ignore=skip)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", str(src),
                    "-w", str(out)], check=True, capture_output=True, timeout=600)
    (built,) = out.glob("marble-*.whl")
    return built


def test_the_wheel_carries_the_demos_icons_and_kernels(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    sessions = {p.name for p in (ROOT / "assets" / "sessions").glob("*.marble.json")}
    assert {f"app/assets/sessions/{n}" for n in sessions} <= names
    assert {f"app/assets/icons/{p.name}" for p in (ROOT / "assets" / "icons").glob("*.png")} \
        <= names
    assert {"opencl/kernels/marble.cl", "opencl/kernels/section.cl"} <= names
    assert not any(n.startswith(("tests/", "assets/")) for n in names)
    sources = {p.relative_to(ROOT).as_posix() for name in ("app", "marble_core", "opencl")
               for p in (ROOT / name).rglob("*.py") if "__pycache__" not in p.parts}
    assert sources <= names, f"modules missing from the wheel: {sorted(sources - names)}"


def test_an_installed_wheel_renders_its_demo(wheel: Path, tmp_path: Path) -> None:
    env_dir = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env_dir)], check=True,
                   timeout=120)
    python = env_dir / "bin" / "python"
    site = Path(subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True, capture_output=True, text=True).stdout.strip())
    # This environment's packages (numpy, VTK, ...) as a plain path entry: its own .pth files,
    # the editable install of the checkout among them, are not processed there.
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q",
                    "--no-deps", str(wheel)], check=True, capture_output=True, timeout=300)
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    where = subprocess.run(
        [str(python), "-c", "import app.demos as d; print(d.DEMO_SESSION)"],
        cwd=work, env=env, check=True, capture_output=True, text=True).stdout.strip()
    assert Path(where).is_file() and Path(where).is_relative_to(site), where
    out = work / "rose.png"
    done = subprocess.run(
        [str(env_dir / "bin" / "marble"), "render", where, "-o", str(out), "--size", "96x72",
         "--no-remesh", "--backend", "numpy"],
        cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert out.read_bytes().startswith(b"\x89PNG")
