"""Marble core: volume-preserving marbling tools, scenes, sessions and mesh I/O (pure numpy)."""

__version__ = "0.1.0"
