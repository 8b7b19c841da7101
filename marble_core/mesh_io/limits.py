"""Caps on what a mesh file may hold and how it is read.

Modules read them as ``limits.NAME`` at call time, so lowering one here (a test, an embedding
application) takes effect everywhere."""

from __future__ import annotations

MAX_FACES = 5_000_000
MAX_VERTICES = 3 * MAX_FACES
MAX_FILE_BYTES = 2 * 1024**3
MAX_COMPONENTS = 256
TEXT_BLOCK = 1 << 20  # bytes of text parsed at a time
MAX_TEXT_LINE = 1 << 24
WALK_CHUNK = 1 << 20  # byte positions walked at a time in binary PLY rows of mixed sizes
