"""Play, as a state machine (Qt-free): each step of the history grows from zero to full strength.

:class:`Playback` is stopped or playing step ``s`` at frame ``f``; the window's timer calls
:meth:`Playback.tick` every frame and shows what it returns.

>>> play = Playback(frames_per_step=2)
>>> play.start(2)
True
>>> [(f.upto, f.grow) if f else None for f in (play.tick(2) for _ in range(5))]
[(1, 0.5), (1, 1.0), (2, 0.5), (2, 1.0), None]
>>> play.playing
False
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Frame", "Playback"]


@dataclass(frozen=True)
class Frame:
    """One frame of Play: the model after ``steps[:upto]``, the last one at ``grow``."""

    upto: int
    grow: float


class Playback:
    """Play's state: stopped (``position is None``) or at ``(step, frame)``."""

    def __init__(self, frames_per_step: int = 14) -> None:
        if frames_per_step < 1:
            raise ValueError("frames_per_step must be at least 1")
        self.frames_per_step = int(frames_per_step)
        self.position: tuple[int, int] | None = None

    @property
    def playing(self) -> bool:
        """Play is running."""
        return self.position is not None

    def start(self, n_steps: int) -> bool:
        """Start from the first step; False (and stopped) when there is nothing to play."""
        self.position = (0, 0) if n_steps > 0 else None
        return self.playing

    def stop(self) -> bool:
        """Stop; True when it was playing."""
        was, self.position = self.playing, None
        return was

    def tick(self, n_steps: int) -> Frame | None:
        """The next frame for a history of ``n_steps`` (it may have changed meanwhile), or
        ``None``: the end was reached (or it was stopped), and Play is stopped."""
        if self.position is None:
            return None
        step, frame = self.position
        if step >= n_steps:
            self.position = None
            return None
        grow = min((frame + 1) / self.frames_per_step, 1.0)
        frame += 1
        self.position = (step + 1, 0) if frame >= self.frames_per_step else (step, frame)
        return Frame(step + 1, grow)
