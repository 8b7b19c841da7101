"""Helpers of the GUI tests (simulated drags; the small session is the suite's own)."""

from __future__ import annotations

import numpy as np
from testhelpers import small_session  # noqa: F401 - re-exported for the GUI tests


class Drag:
    """Simulated mouse drags on a window's viewport, through VTK's interactor."""

    def __init__(self, window) -> None:
        self.window = window
        self.iren = window.plotter.iren.interactor

    def center(self) -> tuple[int, int]:
        w, h = self.window.plotter.window_size
        return w // 2, h // 2

    def event(self, name: str, x: float, y: float) -> None:
        self.iren.SetEventPosition(int(x), int(y))
        self.iren.InvokeEvent(name)

    def press(self, x: float, y: float) -> None:
        self.event("LeftButtonPressEvent", x, y)

    def move(self, x: float, y: float) -> None:
        self.event("MouseMoveEvent", x, y)

    def release(self, x: float, y: float) -> None:
        self.event("LeftButtonReleaseEvent", x, y)

    def drag(self, dx: float, dy: float, steps: int = 3, release: bool = True) -> None:
        x0, y0 = self.center()
        self.press(x0, y0)
        for i in range(1, steps + 1):
            self.move(x0 + dx * i / steps, y0 + dy * i / steps)
        if release:
            self.release(x0 + dx, y0 + dy)


def points_of(window) -> np.ndarray:
    """The points the viewport shows (float32 VTK array)."""
    return np.array(window.view.poly.points, dtype=np.float64)
