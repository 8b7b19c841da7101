"""Evaluation of a tool history over points, behind a small backend interface.

A *history* is the ordered list of enabled tools of a scene. Every point carries a *birth*
index ``b``: it is deformed by ``tools[b:]`` only (the steps after its object's creation), so
all objects of a scene are evaluated in one call. :class:`NumpyBackend` is the float64
reference every other backend (OpenCL) is tested against.

Interactive editing uses an *incremental evaluator* (:class:`IncrementalEvaluator`), created by
``backend.evaluator(rest_points, birth)``: :meth:`IncrementalEvaluator.set_tools` diffs the new
history against the previous one and re-evaluates only from the nearest checkpoint at or before
the first changed step. It keeps the positions before and after the last step (so dragging the
last step evaluates one tool, appending a step evaluates one tool) and every
``checkpoint_every``-th step (bounded: at most ``max_checkpoints`` of those, the spacing doubles
when the history grows). :class:`NumpyEvaluator` is the float64 implementation; the OpenCL
backend (package ``opencl``) keeps its checkpoints on the device.

Examples
--------
>>> import numpy as np
>>> from marble_core.tools import Weld, Line
>>> tools = [Line((0, 0, 0), (0, 0, 1), 1.0, 0.5), Weld((0, 0, 0), (0, 0, 1), 0.5)]
>>> pts = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
>>> out = NumpyBackend().deform(tools, pts, birth=np.array([0, 1]))
>>> bool(np.allclose(out[1], pts[1]))  # born after the line; the weld leaves z=0 fixed
True
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .tools import Tool

__all__ = [
    "DeformBackend",
    "IncrementalEvaluator",
    "NumpyBackend",
    "NumpyEvaluator",
    "UpdateStats",
    "check_birth",
    "check_points",
]


def check_points(points: np.ndarray) -> np.ndarray:
    """Return ``points`` as a float64 ``(N, 3)`` array (a copy), or raise ``ValueError``."""
    p = np.array(points, dtype=np.float64, copy=True)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {p.shape}")
    return p


def check_birth(birth: np.ndarray | None, n_points: int, n_tools: int) -> np.ndarray:
    """Validate a per-point birth index array (``None`` means every point is born at 0)."""
    if birth is None:
        return np.zeros(n_points, dtype=np.int32)
    birth = np.asarray(birth)
    if birth.shape != (n_points,):
        raise ValueError(f"birth must have shape ({n_points},), got {birth.shape}")
    if not np.issubdtype(birth.dtype, np.integer):
        raise ValueError(f"birth must be integer, got {birth.dtype}")
    if n_points and (birth.min() < 0 or birth.max() > n_tools):
        raise ValueError(f"birth indices must be in [0, {n_tools}]")
    return birth


@runtime_checkable
class DeformBackend(Protocol):
    """Anything that maps rest points through a tool history."""

    name: str

    def deform(
        self, tools: Sequence[Tool], points: np.ndarray, birth: np.ndarray | None = None
    ) -> np.ndarray:
        """Return ``tools[birth[i]:]`` applied in order to each ``points[i]`` (float64 (N, 3))."""
        ...

    def evaluator(
        self,
        rest_points: np.ndarray,
        birth: np.ndarray | None = None,
        *,
        checkpoint_every: int = 8,
        max_checkpoints: int = 16,
    ) -> IncrementalEvaluator:
        """An incremental evaluator of ``rest_points`` (see :class:`IncrementalEvaluator`)."""
        ...


def _apply_range(
    tools: Sequence[Tool],
    p: np.ndarray,
    birth: np.ndarray,
    k0: int,
    k1: int,
    enabled: Sequence[bool] | None = None,
) -> np.ndarray:
    """Apply the enabled ``tools[k]``, ``k0 <= k < k1``, to the rows with ``birth <= k``."""
    if len(p) == 0:
        return p
    first = max(k0, int(birth.min()))
    last_birth = int(birth.max())
    for k in range(first, k1):
        if enabled is not None and not enabled[k]:
            continue
        tool = tools[k]
        if k >= last_birth:
            p = tool.forward(p)
        else:
            idx = np.flatnonzero(birth <= k)
            if len(idx):
                p[idx] = tool.forward(p[idx])
    return p


class NumpyBackend:
    """Float64 numpy reference backend."""

    name = "numpy"

    def deform(
        self, tools: Sequence[Tool], points: np.ndarray, birth: np.ndarray | None = None
    ) -> np.ndarray:
        """Apply ``tools[birth[i]:]`` to each point; see :class:`DeformBackend`."""
        p = check_points(points)
        birth = check_birth(birth, len(p), len(tools))
        return _apply_range(tools, p, birth, 0, len(tools))

    def inverse(self, tools: Sequence[Tool], points: np.ndarray) -> np.ndarray:
        """Map deformed points back through the whole history (last tool first)."""
        q = np.array(points, dtype=np.float64, copy=True)
        for tool in reversed(tools):
            q = tool.inverse(q)
        return q

    def evaluator(
        self,
        rest_points: np.ndarray,
        birth: np.ndarray | None = None,
        *,
        checkpoint_every: int = 8,
        max_checkpoints: int = 16,
    ) -> NumpyEvaluator:
        """An incremental evaluator of ``rest_points`` (see :class:`IncrementalEvaluator`)."""
        return NumpyEvaluator(
            rest_points, birth, checkpoint_every=checkpoint_every, max_checkpoints=max_checkpoints
        )


# ---------------------------------------------------------------------------------------------
# incremental evaluation


@dataclass(frozen=True)
class UpdateStats:
    """What the last :meth:`IncrementalEvaluator.set_tools` call evaluated.

    Attributes
    ----------
    first_changed : int
        Index of the first step that differs from the previous history (``len(tools)`` when
        nothing changed or steps were only removed from the end).
    start : int
        Step the re-evaluation started from (a checkpoint at or before ``first_changed``).
    stop : int
        Length of the history.
    tools_evaluated : int
        Enabled steps applied (``start <= k < stop``).
    tool_evals : int
        Tool x vertex evaluations: the sum over applied steps ``k`` of the number of points
        with ``birth <= k``.
    segments : int
        Evaluation passes (kernel launches on OpenCL), one per checkpoint written.
    """

    first_changed: int = 0
    start: int = 0
    stop: int = 0
    tools_evaluated: int = 0
    tool_evals: int = 0
    segments: int = 0


class IncrementalEvaluator:
    """Incremental evaluation of a fixed point set through an editable tool history.

    The backend-independent part: history diffing and checkpoint bookkeeping. A checkpoint
    ``s`` holds the positions after ``tools[:s]`` (checkpoint 0 is the rest positions).
    Subclasses store positions as *handles* (numpy arrays, device buffers) and implement
    :meth:`_store_rest`, :meth:`_load_tools`, :meth:`_advance`, :meth:`_fetch`,
    :meth:`_release` and :meth:`_deform_extra`.

    Parameters
    ----------
    rest_points : numpy.ndarray
        ``(N, 3)`` rest positions (copied).
    birth : numpy.ndarray, optional
        Per-point birth index (default 0): point ``i`` is deformed by ``tools[birth[i]:]``.
    checkpoint_every : int
        Base spacing of the periodic checkpoints (steps).
    max_checkpoints : int
        Most periodic checkpoints kept; when the history outgrows it the spacing doubles.
        The positions before and after the last step are kept in addition, so memory is
        bounded by ``max_checkpoints + 3`` position arrays.

    Examples
    --------
    >>> import numpy as np
    >>> from marble_core.tools import Line, Weld
    >>> ev = NumpyBackend().evaluator(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.5]]))
    >>> tools = [Line((0, 0, 0), (0, 0, 1), 1.0, 0.5), Weld((0, 0, 0), (0, 0, 1), 0.5)]
    >>> out = ev.set_tools(tools)
    >>> out = ev.set_tools([tools[0], Weld((0, 0, 0), (0, 0, 1), 0.7)])  # drag the last step
    >>> ev.last_update.tools_evaluated, ev.last_update.start
    (1, 1)
    """

    def __init__(
        self,
        rest_points: np.ndarray,
        birth: np.ndarray | None = None,
        *,
        checkpoint_every: int = 8,
        max_checkpoints: int = 16,
    ) -> None:
        if checkpoint_every < 1 or max_checkpoints < 1:
            raise ValueError("checkpoint_every and max_checkpoints must be >= 1")
        self._rest = check_points(rest_points)
        self._rest.setflags(write=False)
        n = len(self._rest)
        birth = check_birth(birth, n, np.iinfo(np.int32).max)
        self._birth = np.ascontiguousarray(birth, dtype=np.int32)
        self._birth.setflags(write=False)
        counts = np.bincount(self._birth) if n else np.zeros(1, dtype=np.int64)
        self._born_upto = np.cumsum(counts)  # [k] = number of points with birth <= k
        self.checkpoint_every = int(checkpoint_every)
        self.max_checkpoints = int(max_checkpoints)
        self._tools: tuple[Tool, ...] = ()
        self._enabled: tuple[bool, ...] = ()
        self._checkpoints: dict[int, Any] = {0: self._store_rest()}
        #: Statistics of the last :meth:`set_tools` call.
        self.last_update = UpdateStats()

    # -- public API ---------------------------------------------------------------------------

    @property
    def n_points(self) -> int:
        """Number of points."""
        return len(self._rest)

    @property
    def rest(self) -> np.ndarray:
        """The rest positions (read-only float64 ``(N, 3)``)."""
        return self._rest

    @property
    def birth(self) -> np.ndarray:
        """The birth indices (read-only int32 ``(N,)``)."""
        return self._birth

    @property
    def tools(self) -> tuple[Tool, ...]:
        """The current history."""
        return self._tools

    @property
    def enabled(self) -> tuple[bool, ...]:
        """The current per-step enabled flags."""
        return self._enabled

    @property
    def checkpoint_steps(self) -> list[int]:
        """Steps ``s`` whose positions (after ``tools[:s]``) are stored, ascending."""
        return sorted(self._checkpoints)

    def replay(self) -> None:
        """Re-evaluate the whole history from the rest positions and drop the result, on the
        backend's own storage (nothing is fetched): what a drag's frame costs at most, for
        benchmarks. Asynchronous backends may still be running when this returns."""
        self._release(self._advance(self._checkpoints[0], 0, len(self._tools)))

    def set_tools(
        self, tools: Sequence[Tool], enabled: Sequence[bool] | None = None
    ) -> np.ndarray:
        """Replace the history and return the deformed points (float64 ``(N, 3)``).

        Only steps from the nearest checkpoint at or before the first changed step are
        re-evaluated; :attr:`last_update` says how much was evaluated.

        Parameters
        ----------
        tools : sequence of Tool
            The new history (birth indices refer to its indices).
        enabled : sequence of bool, optional
            Per-step flags (default all enabled); a disabled step is skipped without changing
            the indices, so toggling it keeps every birth index valid.

        Raises
        ------
        ValueError
            A birth index exceeds ``len(tools)``, or ``enabled`` has the wrong length.
        """
        new_tools = tuple(tools)
        k_new = len(new_tools)
        new_enabled = tuple(bool(e) for e in enabled) if enabled is not None else (True,) * k_new
        if len(new_enabled) != k_new:
            raise ValueError(f"enabled has {len(new_enabled)} entries for {k_new} tools")
        if self.n_points and int(self._birth.max()) > k_new:
            raise ValueError(f"birth indices must be in [0, {k_new}]")
        old = tuple(zip(self._tools, self._enabled, strict=True))
        new = tuple(zip(new_tools, new_enabled, strict=True))
        first = 0
        for (tool_a, on_a), (tool_b, on_b) in zip(old, new, strict=False):
            if on_a != on_b or (tool_a is not tool_b and tool_a != tool_b):
                break
            first += 1
        if first == len(old) == k_new:
            self.last_update = UpdateStats(first, k_new, k_new, 0, 0, 0)
            return self._fetch(self._checkpoints[k_new])
        for s in [s for s in self._checkpoints if s > first]:
            self._release(self._checkpoints.pop(s))
        self._tools, self._enabled = new_tools, new_enabled
        self._load_tools(new_tools, new_enabled, first)
        start = max(s for s in self._checkpoints if s <= first)
        plan = self._plan(k_new)
        handle, prev, segments = self._checkpoints[start], start, 0
        for step in sorted(p for p in plan if p > start):
            handle = self._advance(handle, prev, step)
            self._checkpoints[step] = handle
            prev, segments = step, segments + 1
        for s in [s for s in self._checkpoints if s not in plan]:
            self._release(self._checkpoints.pop(s))
        applied = [k for k in range(start, k_new) if new_enabled[k]]
        self.last_update = UpdateStats(
            first_changed=first,
            start=start,
            stop=k_new,
            tools_evaluated=len(applied),
            tool_evals=int(sum(self._count_born(k) for k in applied)),
            segments=segments,
        )
        return self._fetch(self._checkpoints[k_new])

    @property
    def positions(self) -> np.ndarray:
        """The deformed points after the whole current history (float64 ``(N, 3)``)."""
        return self._fetch(self._checkpoints[len(self._tools)])

    def positions_before(self, k: int) -> np.ndarray:
        """Positions after ``tools[:k]``, i.e. the input of step ``k`` (float64 ``(N, 3)``).

        Served from a checkpoint, or evaluated from the nearest one before ``k`` (not stored).
        """
        if not 0 <= k <= len(self._tools):
            raise IndexError(f"step {k} out of range [0, {len(self._tools)}]")
        start = max(s for s in self._checkpoints if s <= k)
        if start == k:
            return self._fetch(self._checkpoints[k])
        handle = self._advance(self._checkpoints[start], start, k)
        try:
            return self._fetch(handle)
        finally:
            self._release(handle)

    def evaluate_points(self, points: np.ndarray, birth: np.ndarray | None = None) -> np.ndarray:
        """Deform other points (e.g. new midpoints) through the current history in one pass.

        Parameters
        ----------
        points : numpy.ndarray
            ``(M, 3)`` rest positions.
        birth : numpy.ndarray, optional
            Their birth indices (default 0).
        """
        p = check_points(points)
        b = check_birth(birth, len(p), len(self._tools))
        if len(p) == 0:
            return p
        return self._deform_extra(p, np.ascontiguousarray(b, dtype=np.int32))

    # -- helpers and backend hooks ------------------------------------------------------------

    def _count_born(self, k: int) -> int:
        if not self.n_points:
            return 0
        return int(self._born_upto[min(k, len(self._born_upto) - 1)])

    def _plan(self, n_tools: int) -> set[int]:
        """Steps to keep checkpoints at for a history of ``n_tools`` steps."""
        every = self.checkpoint_every
        while (n_tools - 1) // every > self.max_checkpoints:
            every *= 2
        plan = {0, n_tools, *range(every, n_tools, every)}
        if n_tools >= 1:
            plan.add(n_tools - 1)
        return plan

    def _store_rest(self) -> Any:  # pragma: no cover - abstract
        """Handle of the rest positions (checkpoint 0)."""
        raise NotImplementedError

    def _load_tools(
        self, tools: tuple[Tool, ...], enabled: tuple[bool, ...], first_changed: int
    ) -> None:
        """The history changed from step ``first_changed`` on (e.g. upload records)."""

    def _advance(self, handle: Any, k0: int, k1: int) -> Any:  # pragma: no cover - abstract
        """New handle: the positions of ``handle`` (after ``tools[:k0]``) after ``tools[k0:k1]``."""
        raise NotImplementedError

    def _fetch(self, handle: Any) -> np.ndarray:  # pragma: no cover - abstract
        """Float64 ``(N, 3)`` copy of the positions of ``handle``."""
        raise NotImplementedError

    def _release(self, handle: Any) -> None:
        """``handle`` is no longer needed (never called for checkpoint 0)."""

    def _deform_extra(
        self, points: np.ndarray, birth: np.ndarray
    ) -> np.ndarray:  # pragma: no cover - abstract
        """Deform other points through the current history."""
        raise NotImplementedError


class NumpyEvaluator(IncrementalEvaluator):
    """Float64 numpy :class:`IncrementalEvaluator` (checkpoints are numpy arrays)."""

    def _store_rest(self) -> np.ndarray:
        return self._rest

    def _advance(self, handle: np.ndarray, k0: int, k1: int) -> np.ndarray:
        return _apply_range(self._tools, handle.copy(), self._birth, k0, k1, self._enabled)

    def _fetch(self, handle: np.ndarray) -> np.ndarray:
        return np.array(handle, dtype=np.float64, copy=True)

    def _deform_extra(self, points: np.ndarray, birth: np.ndarray) -> np.ndarray:
        return _apply_range(self._tools, points, birth, 0, len(self._tools), self._enabled)
