"""Dependency direction: app -> opencl, marble_core; opencl -> marble_core; the core imports no
Qt, OpenCL or video encoding (the contracts in pyproject.toml); the GUI's model is Qt-free."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_linter_contracts_are_kept():
    exe = Path(sys.executable).with_name("lint-imports")
    result = subprocess.run([str(exe)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "broken" in result.stdout and ", 0 broken" in result.stdout


def test_core_import_is_light():
    """Importing the core must not pull in VTK, Qt or OpenCL (the CLI starts fast)."""
    code = (
        "import sys, marble_core.scene, marble_core.session, marble_core.tools;"
        "bad = [m for m in ('vtk', 'pyvista', 'PySide6', 'pyopencl') if m in sys.modules];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr


def test_ruff_is_clean():
    exe = Path(sys.executable).with_name("ruff")
    result = subprocess.run([str(exe), "check", "."], cwd=ROOT, capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
