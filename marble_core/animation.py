"""Animation planning: a session's history as a film, each step growing to its full strength.

This module is pure numpy (no VTK, no video I/O). It decides *what* every frame shows; the
``marble animate`` command (``app/animate_cmd.py``) renders and encodes the frames.

The history is cut into *segments*, one per enabled step of the session, each
``frames_per_step = round(fps * seconds_per_step)`` frames long. Frame ``j`` of a segment has time
``t = (j + 1) / frames_per_step`` (so the last frame of every segment is the step at full
strength and no frame repeats the previous segment's last one) and eased strength
``s = ease(t)``:

- a tool step ``k`` shows ``tools[:k]`` at full strength followed by ``tools[k].at_strength(s)``;
- a ``sphere`` step grows its drop: the insertion at ``at_strength(s)`` (a fraction ``s`` of
  its volume) pushes the earlier objects aside while the new drop, scaled to the grown radius,
  fills the hole;
- an ``object`` step shows the new object at rest, fading in (opacity from
  :data:`MIN_OPACITY` to 1 as ``s`` grows), so that the first frame of a session that starts
  with an object is that object at rest.

Objects appear at their creation step: the visible objects are always a prefix of the scene's
objects (creation order), so a frame's points are a prefix of :meth:`Scene.rest_mesh`'s arrays.
An optional turntable follows: the final model seen from a camera orbiting about the view's up
axis. :func:`evaluate_frames` evaluates the frames with the backend's incremental evaluator, so
that each frame re-evaluates only the growing step; :func:`frame_bounds` is the union of all
frames' bounds, which :func:`framing_camera` frames so that the camera never jumps.

:func:`remeshed_frames` adds the adaptive remesh of every frame (what ``marble animate`` shows
by default, as the paper's Fig. 8 sequence does): each frame starts from the previous frame's
remeshed rest mesh (new objects join at their tessellation), so consecutive frames share most
of their triangles and only what the growing step stretches is refined, or coarsened again.

Examples
--------
>>> from marble_core.session import loads_session
>>> from marble_core.scene import Scene
>>> s = loads_session('{"format": "marble-session", "version": 1, "steps": ['
...     '{"type": "object", "shape": {"kind": "sphere", "center": [0, 0, 0], "radius": 1}},'
...     '{"type": "weld", "point": [0, 0, 0], "direction": [0, 0, 1], "twist": 1.0}]}')
>>> scene = Scene.from_session(s, max_edge=0.5)
>>> plan = plan_animation(scene, fps=4, seconds_per_step=0.5, turntable_seconds=1.0)
>>> len(plan.frames), plan.frames_per_step, plan.turntable_frames
(8, 2, 4)
>>> [round(f.strength, 3) for f in plan.frames[:4]]
[0.5, 1.0, 0.5, 1.0]
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from .evaluate import DeformBackend, NumpyBackend
from .scene import Scene
from .session import SphereStep
from .tools import SphereInsertion, Tool

__all__ = [
    "EASINGS",
    "AnimationPlan",
    "Frame",
    "FrameState",
    "MAX_FRAMES",
    "MIN_OPACITY",
    "Segment",
    "evaluate_frames",
    "frame_bounds",
    "frame_radius",
    "framing_camera",
    "linear",
    "orbit_camera",
    "plan_animation",
    "remeshed_frames",
    "smoothstep",
]

#: Opacity of an appearing object at strength 0 (it reaches 1 at full strength).
MIN_OPACITY = 0.15
#: Most frames one animation may have (a guard against ``--fps 1e6``).
MAX_FRAMES = 100_000


def smoothstep(t: float) -> float:
    """Ease in and out: ``3 t^2 - 2 t^3`` on [0, 1] (monotone, 0 at 0, exactly 1 at 1)."""
    t = min(max(float(t), 0.0), 1.0)
    return t * t * (3.0 - 2.0 * t)


def linear(t: float) -> float:
    """No easing: ``t`` clipped to [0, 1]."""
    return min(max(float(t), 0.0), 1.0)


#: Easing functions by name (``--easing``).
EASINGS: dict[str, Callable[[float], float]] = {"smoothstep": smoothstep, "linear": linear}


@dataclass(frozen=True)
class Segment:
    """One enabled step of the history, as animated.

    Attributes
    ----------
    step_index : int
        Index of the step in ``session.steps``.
    kind : {"object", "tool", "drop"}
        ``object``: a new object fades in; ``tool``: a tool grows; ``drop``: a sphere insertion
        grows together with its new drop object.
    tool_index : int or None
        Index into ``scene.tools`` of the growing tool (``tool`` and ``drop``).
    n_full : int
        Number of tools applied at full strength before it (``scene.tools[:n_full]``).
    n_objects : int
        Number of visible objects (a prefix of ``scene.objects``), the new one included.
    new_object : int or None
        Id of the object this step creates (``object`` and ``drop``).
    label : str
        A short description (``"2: comb"``, or the step's label).
    """

    step_index: int
    kind: Literal["object", "tool", "drop"]
    tool_index: int | None
    n_full: int
    n_objects: int
    new_object: int | None
    label: str


@dataclass(frozen=True)
class Frame:
    """One frame of an animation.

    Attributes
    ----------
    index : int
        Frame number from 0.
    segment : int or None
        Index into :attr:`AnimationPlan.segments`; ``None`` for turntable frames.
    t : float
        Time within the segment (or the turntable), in (0, 1].
    strength : float
        Eased strength of the segment's growing step (``ease(t)``); 1 for turntable frames.
    azimuth : float
        Camera orbit angle in radians about the view's up axis (0 for history frames).
    """

    index: int
    segment: int | None
    t: float
    strength: float
    azimuth: float = 0.0


@dataclass(frozen=True)
class AnimationPlan:
    """Which tools at which strength, which objects, and which camera angle for every frame.

    Attributes
    ----------
    segments : tuple of Segment
        One per enabled step, in history order.
    frames : tuple of Frame
        History frames (``len(segments) * frames_per_step``) then turntable frames.
    fps : float
        Frames per second.
    frames_per_step : int
        Frames of each segment.
    turntable_frames : int
        Frames of the final orbit.
    """

    segments: tuple[Segment, ...]
    frames: tuple[Frame, ...]
    fps: float
    frames_per_step: int
    turntable_frames: int

    @property
    def history_frames(self) -> int:
        """Number of frames before the turntable."""
        return len(self.segments) * self.frames_per_step

    @property
    def n_frames(self) -> int:
        """Total number of frames."""
        return len(self.frames)

    @property
    def duration(self) -> float:
        """Length of the film in seconds."""
        return self.n_frames / self.fps

    def tools_at(self, frame: Frame, tools: Sequence[Tool]) -> list[Tool]:
        """The history shown by ``frame``: full tools, then the growing one at its strength.

        Parameters
        ----------
        frame : Frame
            A frame of this plan.
        tools : sequence of Tool
            ``scene.tools`` of the planned scene.
        """
        if frame.segment is None:
            return list(tools)
        seg = self.segments[frame.segment]
        out = list(tools[: seg.n_full])
        if seg.tool_index is not None:
            tool = tools[seg.tool_index]
            out.append(tool if frame.strength >= 1.0 else tool.at_strength(frame.strength))
        return out

    def visible_objects(self, frame: Frame, n_objects: int) -> int:
        """Number of objects (a prefix of ``scene.objects``) that ``frame`` shows."""
        if frame.segment is None:
            return n_objects
        return self.segments[frame.segment].n_objects


def _positive_finite(value: float, name: str, *, allow_zero: bool = False) -> float:
    x = float(value)
    if not math.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")
    return x


def plan_animation(
    scene: Scene,
    *,
    fps: float = 24.0,
    seconds_per_step: float = 1.0,
    turntable_seconds: float = 0.0,
    easing: str | Callable[[float], float] = "smoothstep",
) -> AnimationPlan:
    """Plan the frames of a history animation of ``scene``.

    Parameters
    ----------
    scene : Scene
        The scene (its enabled steps become segments; disabled steps are skipped).
    fps : float
        Frames per second (> 0).
    seconds_per_step : float
        Duration of every step (> 0); each step gets ``max(1, round(fps * seconds_per_step))``
        frames.
    turntable_seconds : float
        Duration of the final orbit (>= 0; 0: none); ``round(fps * turntable_seconds)`` frames,
        the last one back at the starting angle.
    easing : str or callable
        A name of :data:`EASINGS` or a monotone function on [0, 1] with ``f(1) == 1``.

    Returns
    -------
    AnimationPlan

    Raises
    ------
    ValueError
        A non-positive or non-finite duration or rate, an unknown easing, or more than
        :data:`MAX_FRAMES` frames.
    """
    fps = _positive_finite(fps, "fps")
    seconds_per_step = _positive_finite(seconds_per_step, "seconds_per_step")
    turntable_seconds = _positive_finite(turntable_seconds, "turntable_seconds", allow_zero=True)
    if isinstance(easing, str):
        if easing not in EASINGS:
            raise ValueError(f"unknown easing {easing!r}: use one of {', '.join(EASINGS)}")
        ease = EASINGS[easing]
    else:
        ease = easing

    segments = _segments(scene)
    per_step_f = fps * seconds_per_step
    turn_f = fps * turntable_seconds
    if len(segments) * per_step_f + turn_f > MAX_FRAMES:
        raise ValueError(f"the animation would have more than {MAX_FRAMES} frames")
    per_step = max(1, round(per_step_f))
    n_turn = round(turn_f)

    frames: list[Frame] = []
    for s in range(len(segments)):
        for j in range(per_step):
            t = (j + 1) / per_step
            strength = 1.0 if j == per_step - 1 else min(max(float(ease(t)), 0.0), 1.0)
            frames.append(Frame(len(frames), s, t, strength))
    for j in range(n_turn):
        t = (j + 1) / n_turn
        frames.append(Frame(len(frames), None, t, 1.0, 2.0 * math.pi * t))
    return AnimationPlan(tuple(segments), tuple(frames), fps, per_step, n_turn)


def _segments(scene: Scene) -> list[Segment]:
    steps = scene.session.steps
    tool_of_step = {step: k for k, step in enumerate(scene.tool_steps)}
    object_of_step = {obj.step_index: obj.id for obj in scene.objects}
    out: list[Segment] = []
    n_full = 0
    n_objects = 0
    for index in sorted(set(tool_of_step) | set(object_of_step)):
        tool_index = tool_of_step.get(index)
        new_object = object_of_step.get(index)
        if new_object is not None:
            n_objects = new_object + 1
        if tool_index is None:
            kind: Literal["object", "tool", "drop"] = "object"
        elif new_object is not None and isinstance(steps[index], SphereStep):
            kind = "drop"
        else:
            kind = "tool"
        step = steps[index]
        label = step.label or f"{index}: {step.type}"
        out.append(Segment(index, kind, tool_index, n_full, n_objects, new_object, label))
        if tool_index is not None:
            n_full = tool_index + 1
    return out


# ---------------------------------------------------------------------------------------------
# evaluation


@dataclass
class FrameState:
    """What one frame shows, evaluated.

    Attributes
    ----------
    frame : Frame
        The planned frame.
    points : numpy.ndarray
        Float64 ``(n_points, 3)`` deformed positions of the visible objects' vertices (the first
        ``n_points`` vertices of :meth:`Scene.rest_mesh`). Do not modify: consecutive states may
        share it.
    n_objects, n_points, n_faces : int
        Visible objects, and their vertices and faces (prefixes of the rest mesh's arrays).
    appearing : int or None
        Id of an object fading in (an ``object`` segment), else ``None``.
    opacity : float
        Opacity of the appearing object (1 when none).
    topology_changed : bool
        The set of visible vertices differs from the previous state's (always True first).
    faces, colors, owner : numpy.ndarray or None
        A remeshed frame's own triangles, RGB colours and object id per vertex (``points``
        are then its vertices); ``None`` for a frame on the rest mesh's prefixes.
    rest : numpy.ndarray or None
        A remeshed frame's rest points (``points`` is the frame's map of them).
    remesh : RemeshResult or None
        The remesh of the frame (statistics), ``None`` unless remeshed.
    """

    frame: Frame
    points: np.ndarray
    n_objects: int
    n_points: int
    n_faces: int
    appearing: int | None = None
    opacity: float = 1.0
    topology_changed: bool = False
    faces: np.ndarray | None = None
    colors: np.ndarray | None = None
    owner: np.ndarray | None = None
    rest: np.ndarray | None = None
    remesh: Any = None


class _PrefixEvaluator:
    """Evaluates a growing prefix of the rest points through a changing history.

    Uses the backend's incremental evaluator when it has one (rebuilt only when more objects
    become visible), else ``backend.deform`` every frame.
    """

    def __init__(self, backend: DeformBackend, rest: np.ndarray, birth: np.ndarray) -> None:
        self.backend = backend
        self.rest = rest
        self.birth = birth
        self.n_points = -1
        self.evaluator: Any = None
        #: Tool x vertex evaluations done so far (the cost of the incremental evaluation).
        self.tool_evals = 0

    def __call__(self, tools: Sequence[Tool], n_points: int) -> np.ndarray:
        if n_points == 0:
            return np.zeros((0, 3))
        rest, birth = self.rest[:n_points], self.birth[:n_points]
        factory = getattr(self.backend, "evaluator", None)
        if factory is None:
            self.tool_evals += sum(int(np.count_nonzero(birth <= k)) for k in range(len(tools)))
            return np.asarray(self.backend.deform(tools, rest, birth), dtype=np.float64)
        if n_points != self.n_points:
            self.evaluator = factory(rest, birth)
            self.n_points = n_points
        out = self.evaluator.set_tools(tools)
        self.tool_evals += int(self.evaluator.last_update.tool_evals)
        return np.asarray(out, dtype=np.float64)


def evaluate_frames(
    scene: Scene,
    plan: AnimationPlan,
    backend: DeformBackend | None = None,
    *,
    mesh: Any = None,
    frames: Iterable[Frame] | None = None,
    stats: dict[str, int] | None = None,
) -> Iterator[FrameState]:
    """Evaluate the frames of ``plan`` in order, incrementally.

    Parameters
    ----------
    scene : Scene
        The planned scene.
    plan : AnimationPlan
        From :func:`plan_animation` on ``scene``.
    backend : DeformBackend, optional
        Default :class:`~marble_core.evaluate.NumpyBackend`. A backend with an ``evaluator``
        factory (numpy, OpenCL) re-evaluates only the growing step of each frame.
    mesh : SceneMesh, optional
        ``scene.rest_mesh()`` if already built.
    frames : iterable of Frame, optional
        A subset of ``plan.frames`` (in order); default all.
    stats : dict, optional
        Filled with ``tool_evals``: tool x vertex evaluations done (for tests and benchmarks).

    Yields
    ------
    FrameState
    """
    backend = backend or NumpyBackend()
    mesh = mesh if mesh is not None else scene.rest_mesh()
    n_vertices = np.cumsum([0] + [len(o.rest_vertices) for o in scene.objects])
    n_faces = np.cumsum([0] + [len(o.faces) for o in scene.objects])
    evaluate = _PrefixEvaluator(backend, mesh.rest, mesh.birth)
    previous_points = -1
    final: np.ndarray | None = None  # the final model's points, reused by the turntable
    for frame in plan.frames if frames is None else frames:
        n_obj = plan.visible_objects(frame, len(scene.objects))
        n_pts = int(n_vertices[n_obj])
        appearing: int | None = None
        opacity = 1.0
        if frame.segment is None and final is not None:
            points = final
        else:
            tools = plan.tools_at(frame, scene.tools)
            points = evaluate(tools, n_pts)
            grow = _drop_growth(plan, frame, scene, tools)
            if grow is not None:
                oid, centre, scale = grow
                lo, hi = int(n_vertices[oid]), int(n_vertices[oid + 1])
                points = points.copy()
                points[lo:hi] = centre + (points[lo:hi] - centre) * scale
            elif frame.segment is not None:
                seg = plan.segments[frame.segment]
                if seg.kind == "object" and frame.strength < 1.0:
                    appearing = seg.new_object
                    opacity = MIN_OPACITY + (1.0 - MIN_OPACITY) * float(frame.strength)
            if frame.segment is None or (
                frame.segment == len(plan.segments) - 1 and frame.strength >= 1.0
            ):
                final = points
        state = FrameState(
            frame=frame,
            points=points,
            n_objects=n_obj,
            n_points=n_pts,
            n_faces=int(n_faces[n_obj]),
            appearing=appearing,
            opacity=opacity,
            topology_changed=n_pts != previous_points,
        )
        previous_points = n_pts
        yield state
    if stats is not None:
        stats["tool_evals"] = evaluate.tool_evals


def remeshed_frames(
    scene: Scene,
    plan: AnimationPlan,
    backend: DeformBackend | None = None,
    *,
    settings: Any = None,
    frames: Iterable[Frame] | None = None,
    cancel: Callable[[], bool] | None = None,
) -> Iterator[FrameState]:
    """:func:`evaluate_frames`, each frame adaptively remeshed.

    A frame's surface is the remesh of the visible objects under that frame's history (the
    growing step at its strength, a growing drop at its radius), started from the previous
    frame's remeshed rest mesh: the remesher splits where the frame stretches more and
    collapses where it stretches less, so a frame costs what changed since the last one. The
    turntable reuses the final model's remesh.

    Parameters
    ----------
    scene, plan, backend, frames
        As for :func:`evaluate_frames`.
    settings : RemeshSettings, optional
        Default: the session's ``remesh`` table with the scene's edge bounds.
    cancel : callable, optional
        Polled by the remesher; returning True raises
        :class:`~marble_core.remesh.RemeshCancelled`.

    Yields
    ------
    FrameState
        With ``faces``, ``colors``, ``owner``, ``rest`` and ``remesh`` set; ``points`` are the
        remeshed vertices of the frame (``n_points``/``n_faces`` their counts).
    """
    from .remesh import RemeshSettings, remesh
    from .scene_remesh import pattern_label, project_callback

    backend = backend or NumpyBackend()
    if settings is None:
        settings = RemeshSettings.from_session(
            getattr(scene.session, "remesh", None), scene.max_edge, scene.min_edge
        )
    project = project_callback([o.shape for o in scene.objects])
    label = pattern_label([o.pattern for o in scene.objects])
    births = np.array([o.birth for o in scene.objects], dtype=np.int32)
    rest = np.zeros((0, 3))
    faces = np.zeros((0, 3), dtype=np.int64)
    owner = np.zeros(0, dtype=np.int32)
    joined = 0  # objects whose tessellation is in (rest, faces, owner)
    final: FrameState | None = None
    previous_faces: np.ndarray | None = None
    for state in evaluate_frames(scene, plan, backend, frames=frames):
        if state.frame.segment is None and final is not None:
            yield FrameState(frame=state.frame, points=final.points, n_objects=final.n_objects,
                             n_points=final.n_points, n_faces=final.n_faces,
                             faces=final.faces, colors=final.colors, owner=final.owner,
                             rest=final.rest, remesh=final.remesh, topology_changed=False)
            continue
        while joined < state.n_objects:
            obj = scene.objects[joined]
            faces = np.concatenate([faces, obj.faces + len(rest)])
            rest = np.concatenate([rest, obj.rest_vertices])
            owner = np.concatenate([owner, np.full(len(obj.rest_vertices), joined, np.int32)])
            joined += 1
        tools = plan.tools_at(state.frame, scene.tools)
        grow = _drop_growth(plan, state.frame, scene, tools)

        def evaluate(points: np.ndarray, who: np.ndarray, tools: list[Tool] = tools,
                     grow: tuple[int, np.ndarray, float] | None = grow) -> np.ndarray:
            out = np.asarray(backend.deform(tools, points, births[who]), dtype=np.float64)
            if grow is not None:  # the new drop at the grown insertion's radius
                oid, centre, scale = grow
                sel = who == oid
                out[sel] = centre + (out[sel] - centre) * scale
            return out

        res = remesh(rest, evaluate(rest, owner), faces, owner, evaluate, settings,
                     project=project, label=label, cancel=cancel)
        rest, faces, owner = res.rest, res.faces, res.owner.astype(np.int32)
        colors = scene.mesh_from_arrays(rest, res.deformed, faces, owner).colors
        out = FrameState(
            frame=state.frame, points=res.deformed, n_objects=state.n_objects,
            n_points=len(rest), n_faces=len(faces), appearing=state.appearing,
            opacity=state.opacity, faces=faces, colors=colors, owner=owner, rest=rest,
            remesh=res,
            topology_changed=previous_faces is None or previous_faces.shape != faces.shape
            or not np.array_equal(previous_faces, faces),
        )
        previous_faces = faces
        if state.frame.segment is None or (
            state.frame.segment == len(plan.segments) - 1 and state.frame.strength >= 1.0
        ):
            final = out
        yield out


def _drop_growth(plan: AnimationPlan, frame: Frame, scene: Scene, tools: Sequence[Tool]
                 ) -> tuple[int, np.ndarray, float] | None:
    """(object id, centre, scale) of a drop growing in ``frame``, else None."""
    if frame.segment is None or frame.strength >= 1.0:
        return None
    seg = plan.segments[frame.segment]
    if seg.kind != "drop" or seg.new_object is None or seg.tool_index is None:
        return None
    full = scene.tools[seg.tool_index]
    grown = tools[-1]
    assert isinstance(full, SphereInsertion) and isinstance(grown, SphereInsertion)
    return seg.new_object, np.asarray(full.center, dtype=np.float64), grown.radius / full.radius


def frame_bounds(states: Iterable[FrameState]) -> np.ndarray:
    """Axis-aligned ``(2, 3)`` bounds of the union of all frames' points.

    Raises
    ------
    ValueError
        No frame has any point.
    """
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for state in states:
        if state.n_points:
            lo = np.minimum(lo, state.points.min(axis=0))
            hi = np.maximum(hi, state.points.max(axis=0))
    if not np.all(lo <= hi):
        raise ValueError("no frame shows any object")
    return np.array([lo, hi])


def frame_radius(states: Iterable[FrameState], center: Sequence[float]) -> float:
    """Largest distance from ``center`` to any frame's point (0 when there is none).

    With ``center`` the centre of :func:`frame_bounds`, the sphere of this radius holds every
    frame from every direction: the turntable can orbit it without leaving the frame.
    """
    c = np.asarray(center, dtype=np.float64)
    radius = 0.0
    for state in states:
        if state.n_points:
            d = state.points - c
            radius = max(radius, float(np.sqrt(np.einsum("ij,ij->i", d, d).max())))
    return radius


# ---------------------------------------------------------------------------------------------
# camera

_DEFAULT_DIRECTION = (1.0, 0.75, 1.3)


def framing_camera(
    bounds: np.ndarray,
    view: Any | None = None,
    *,
    aspect: float = 4.0 / 3.0,
    margin: float = 1.05,
    radius: float | None = None,
) -> dict[str, Any]:
    """A camera that frames the whole of ``bounds`` from the direction of ``view``.

    The camera looks at the centre of ``bounds`` from the direction of the session's ``view``
    (``position - focal_point``; default the three-quarter view of
    :func:`marble_core.render.default_camera`) with its ``up`` and ``view_angle``, at the
    distance where the bounding sphere of ``bounds`` fits the narrower of the vertical and
    horizontal fields of view, so an orbit about the centre never leaves the frame. A tighter
    ``radius`` (e.g. :func:`frame_radius`) may replace that sphere's.

    Parameters
    ----------
    bounds : numpy.ndarray
        ``(2, 3)`` axis-aligned bounds to frame.
    view : View, optional
        A session view (``position``, ``focal_point``, ``up``, optional ``view_angle``,
        ``parallel``).
    aspect : float
        Image width / height.
    margin : float
        Extra room (1 = the sphere touches the frame).
    radius : float, optional
        Radius of the sphere about the centre of ``bounds`` to fit (default: half the diagonal
        of ``bounds``, which holds the whole box).

    Returns
    -------
    dict
        ``position``, ``focal_point``, ``up``, ``view_angle`` (degrees), ``parallel`` and
        ``parallel_scale`` (half the height of a parallel view).
    """
    lo, hi = np.asarray(bounds[0], float), np.asarray(bounds[1], float)
    center = (lo + hi) / 2
    if radius is None:
        radius = float(np.linalg.norm(hi - lo)) / 2
    radius = max(float(radius), 1e-6) * margin
    direction = np.asarray(_DEFAULT_DIRECTION)
    up = np.array([0.0, 1.0, 0.0])
    view_angle = 30.0
    parallel = False
    if view is not None:
        d = np.asarray(view.position, float) - np.asarray(view.focal_point, float)
        if np.linalg.norm(d) > 0:
            direction = d
        up = np.asarray(view.up, float)
        if getattr(view, "view_angle", None) is not None:
            view_angle = float(view.view_angle)
        parallel = bool(getattr(view, "parallel", False))
    direction = direction / np.linalg.norm(direction)
    up = up / np.linalg.norm(up)
    half_v = math.radians(view_angle) / 2
    half = min(half_v, math.atan(math.tan(half_v) * aspect))
    distance = radius / math.sin(half)
    return {
        "position": tuple(float(x) for x in center + direction * distance),
        "focal_point": tuple(float(x) for x in center),
        "up": tuple(float(x) for x in up),
        "view_angle": view_angle,
        "parallel": parallel,
        "parallel_scale": radius / min(1.0, aspect),
    }


def orbit_camera(camera: Mapping[str, Any], azimuth: float) -> dict[str, Any]:
    """``camera`` orbited by ``azimuth`` radians about its up axis through its focal point.

    The rotation is right-handed about ``up``; the distance to the focal point is kept.
    """
    focal = np.asarray(camera["focal_point"], float)
    up = np.asarray(camera["up"], float)
    up = up / np.linalg.norm(up)
    v = np.asarray(camera["position"], float) - focal
    c, s = math.cos(azimuth), math.sin(azimuth)
    rotated = v * c + np.cross(up, v) * s + up * (up @ v) * (1.0 - c)
    out = dict(camera)
    out["position"] = tuple(float(x) for x in focal + rotated)
    return out
