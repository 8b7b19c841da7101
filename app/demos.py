"""Where the bundled demo sessions are: one place for the command line, the GUI and benchmarks."""

from __future__ import annotations

from pathlib import Path

__all__ = ["ASSETS", "DEMO_SESSION", "SESSIONS"]

#: The bundled ``assets/`` folder (demo sessions, gallery, icons): the checkout's top-level
#: folder, or ``app/assets`` in an installed wheel.
_INSTALLED = Path(__file__).resolve().parent / "assets"
ASSETS = _INSTALLED if _INSTALLED.is_dir() else Path(__file__).resolve().parents[1] / "assets"
#: The demo sessions.
SESSIONS = ASSETS / "sessions"
#: The session ``marble`` opens with no arguments.
DEMO_SESSION = SESSIONS / "fig8-rose.marble.json"
