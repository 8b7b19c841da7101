"""Marble application layer: the ``marble`` command line (and, later, the Qt GUI)."""
