"""From a mouse drag to a session step (Qt-free), and the gizmo of every step.

A drag gives a press point ``P`` on the model (or on the plane through the scene centre facing
the camera), a drag vector ``d`` in the view plane (world units, length ``L``) and the viewing
direction ``v`` (camera to focal point). :func:`build_step` maps them to a step:

========== =================================================================================
tool       mapping
========== =================================================================================
drop       ``center = P``, ``radius = L``, colour: the next colour of the marbling palette
line       ``point = P``, ``direction = d``, ``alpha = L``
comb       as line; ``layout = rake``, ``spine = v × d`` (in the view plane, across the drag)
shell      ``point = P``, ``direction = v``, ``radius = L``
vortex     as shell
wave       ``point = P``, ``direction = v``, ``amplitude = L / 4`` (every entry)
weld       ``point = P``, ``direction = d``, ``twist = π L / R²`` (R: scene radius)
primitive  ``center = P``; sphere radius ``L``, torus ``L`` and ``L / 3`` about ``v``, box of
           side ``1.2 L``, cylinder of radius ``L / 2`` and height ``2 L`` along ``d``
========== =================================================================================

Everything else (``lambda``, ``decay``, ``spacing``, ``shape``, ``pattern``, ``frequency``,
``alpha`` of shell and vortex, the primitive's kind) comes from :data:`DEFAULTS`, which the
properties panel edits while a tool is chosen. Those are given for a scene of radius
:data:`REFERENCE_RADIUS` (the unit sphere's) and scaled to the scene the drag is made in
(:func:`scaled_settings`): an imported mesh in millimetres (the armadillo's radius is 114)
gets a line whose decay spans the same share of the model as on the unit sphere, not a
razor cut 1 mm wide, and a wave of the same number of bumps across it.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from marble_core.pattern import MARBLING_PALETTE
from marble_core.session import (
    CombStep,
    LineStep,
    ObjectStep,
    ShellStep,
    SphereStep,
    Step,
    VortexStep,
    WaveStep,
    WeldStep,
)
from marble_core.tools import MAX_LENGTH, MAX_RATE, MAX_SWIRL, MIN_LENGTH, frame_from_normal

__all__ = [
    "DEFAULTS",
    "TOOLS",
    "Gizmo",
    "ToolInfo",
    "REFERENCE_RADIUS",
    "build_step",
    "centre_depth",
    "centres_swirl",
    "scaled_settings",
    "surface_clearance",
    "step_dict",
    "default_settings",
    "gizmos_of",
    "step_title",
]


@dataclass(frozen=True)
class ToolInfo:
    """A palette entry: ``kind`` (``"navigate"`` or a step type), label, hotkey, tooltip."""

    kind: str
    label: str
    key: str
    tip: str


#: The tool palette, in toolbar order.
TOOLS: tuple[ToolInfo, ...] = (
    ToolInfo("navigate", "Navigate", "N", "Orbit, pan and zoom the camera (no tool)"),
    ToolInfo("sphere", "Drop", "D", "Drop a sphere of paint: press at the centre, drag the radius"),
    ToolInfo("line", "Line", "L", "Drag space along a line: press, drag direction and strength"),
    ToolInfo("comb", "Comb", "C", "Rake of parallel tines: press, drag direction and strength"),
    ToolInfo("shell", "Shell", "S", "Swirl on a shell about the view axis: drag the radius"),
    ToolInfo("vortex", "Vortex", "V", "Vortex about the view axis: drag the radius"),
    ToolInfo("wave", "Wave", "W", "Egg-crate or ring waves pushed along the drag: drag amplitude"),
    ToolInfo("weld", "Weld", "T", "Pattern-welding twist: drag the axis; length sets the twist"),
    ToolInfo("object", "Add primitive", "P", "Add a sphere, torus, box or cylinder: drag size"),
)
TOOL_BY_KIND: dict[str, ToolInfo] = {t.kind: t for t in TOOLS}

#: Parameters that the gesture does not set, per tool (edited in the properties panel).
DEFAULTS: dict[str, dict[str, Any]] = {
    "sphere": {"pattern": None},
    "line": {"lambda": 0.1, "decay": "exponential"},
    "comb": {"lambda": 0.1, "decay": "exponential", "spacing": 0.35, "layout": "rake"},
    "shell": {"shape": "spherical", "alpha": 1.0, "lambda": 0.3, "decay": "exponential"},
    "vortex": {"shape": "spherical", "alpha": 1.2, "lambda": 0.3},
    "wave": {"pattern": "eggcrate", "frequency": 6.0, "phase": 0.0},
    "weld": {},
    "object": {"kind": "sphere"},
}


#: The scene radius (half the bounding box's diagonal) that :data:`DEFAULTS` are given for:
#: the unit sphere's.
REFERENCE_RADIUS = math.sqrt(3.0)


def scaled_settings(kind: str, settings: dict[str, Any], scene_radius: float) -> dict[str, Any]:
    """Tool ``kind``'s defaults for a scene of radius ``scene_radius``.

    With ``k = scene_radius / REFERENCE_RADIUS`` every length scales by ``k``: an exponential
    ``lambda`` (the decay per unit length, ``lambda ** x``) becomes ``lambda ** (1 / k)``, a
    hyperbolic ``lambda``, the comb's ``spacing`` and the shell's and vortex's ``alpha`` (an
    angle times a length) are multiplied by ``k``, the wave's ``frequency`` divided by it.
    Each stays within the session's bounds (:mod:`marble_core.tools`), which only very small
    scenes (radius under about 0.1: a wave's rate) or very large ones (over about 140: a
    vortex's swirl) reach. A scene of the reference radius keeps the defaults as they are.

    Examples
    --------
    >>> scaled_settings("line", {"lambda": 0.1, "decay": "exponential"}, REFERENCE_RADIUS)
    {'lambda': 0.1, 'decay': 'exponential'}
    >>> scaled_settings("wave", {"frequency": 6.0}, 10 * REFERENCE_RADIUS)["frequency"]
    0.6
    """
    out = dict(settings)
    k = max(float(scene_radius), MIN_LENGTH) / REFERENCE_RADIUS
    if k == 1.0:
        return out
    def length(x: Any) -> float:
        return min(max(_round(float(x) * k), MIN_LENGTH), MAX_LENGTH)

    if "lambda" in out:
        lam = float(out["lambda"])
        if out.get("decay", "exponential") == "exponential":
            # Inside (0, 1) after the rounding that saves it, and a normal float32.
            out["lambda"] = min(max(_round(lam ** (1.0 / k)), 1e-30), 0.999999)
        else:
            out["lambda"] = length(lam)
    if "spacing" in out:
        out["spacing"] = length(out["spacing"])
    if kind in ("shell", "vortex") and "alpha" in out:
        alpha = _round(float(out["alpha"]) * k)
        out["alpha"] = math.copysign(min(abs(alpha), MAX_SWIRL), alpha)
    if "frequency" in out:
        out["frequency"] = min(_round(float(out["frequency"]) / k), MAX_RATE)
    return out


def centres_swirl(kind: str, settings: dict[str, Any]) -> bool:
    """Whether a drag of ``kind`` with per-tool ``settings`` places a spherical swirl's centre
    (:func:`centre_depth`: the caller then passes :func:`build_step` a ``clearance``)."""
    return kind in ("shell", "vortex") and settings.get("shape", "spherical") == "spherical"


#: A spherical swirl's centre one radius behind the press is kept while it is at least this
#: share of the radius away from the surface.
CENTRE_CLEARANCE = 0.5


def centre_depth(press: np.ndarray, view_dir: np.ndarray, radius: float,
                 clearance: Callable[[np.ndarray], np.ndarray] | None) -> float:
    """How far behind ``press``, along ``view_dir``, a spherical shell or vortex is centred.

    One ``radius`` behind (the strongest swirl, the sphere of that radius, passes through the
    pressed point), unless that lies within ``CENTRE_CLEARANCE * radius`` of the surface
    (``clearance``: distances to it), as it does under a thin part of a model (a rose's petal):
    the swirl ``theta = D(d - r) / d`` winds the surface near its centre without bound, a
    tangle no mesh resolves. Then the depth in ``[radius / 4, 2 radius]`` farthest from the
    surface (the first of equals). Seen from the press, the centre is where the user pressed.

    Examples
    --------
    >>> slab = lambda q: np.minimum(np.abs(q[:, 2]), np.abs(q[:, 2] + 1.0))  # z = 0 and -1
    >>> centre_depth(np.zeros(3), np.array([0, 0, -1.0]), 0.4, slab)  # mid-slab is clear
    0.4
    >>> centre_depth(np.zeros(3), np.array([0, 0, -1.0]), 1.0, slab)  # not on its far side
    2.0
    """
    if clearance is None:
        return radius
    p = np.asarray(press, dtype=np.float64)
    v = np.asarray(view_dir, dtype=np.float64)
    if float(clearance((p + radius * v)[None])[0]) >= CENTRE_CLEARANCE * radius:
        return radius
    depths = np.linspace(0.25, 2.0, 36) * radius
    room = np.asarray(clearance(p[None] + depths[:, None] * v[None]), dtype=np.float64)
    return float(depths[int(np.argmax(room))])


def surface_clearance(points: np.ndarray, faces: np.ndarray, *, max_points: int = 20_000
                      ) -> Callable[[np.ndarray], np.ndarray] | None:
    """Distances to the surface ``(points, faces)`` as :func:`centre_depth` takes them: to the
    nearest used vertex, of at most ``max_points`` sampled ones (built at a press: about
    20 ms for 300k faces; their spacing, a few hundredths of the rose, is far below the half
    radius the clearance is compared with); ``None`` for an empty mesh."""
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    used = np.zeros(len(points), dtype=bool)
    used[np.asarray(faces).ravel()] = True
    idx = np.flatnonzero(used)
    if idx.size == 0:
        return None
    if idx.size > max_points:  # a random sample: a stride aliases with a structured mesh
        idx = idx[np.random.default_rng(0).random(idx.size) < max_points / idx.size]
    tree = cKDTree(points[idx], balanced_tree=False)
    return lambda q: tree.query(np.asarray(q, dtype=np.float64))[0]


def default_settings() -> dict[str, dict[str, Any]]:
    """A fresh, independent copy of :data:`DEFAULTS` (one per window)."""
    return copy.deepcopy(DEFAULTS)


def _unit(v: Any) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    n = float(np.linalg.norm(a))
    return a / n if n > 0 else a


def _vec(v: Any) -> list[float]:
    return [round(float(x), 6) for x in np.asarray(v, dtype=np.float64)]


def _round(x: float) -> float:
    return float(f"{float(x):.6g}")


def build_step(
    kind: str,
    press: Sequence[float],
    drag: Sequence[float],
    view_dir: Sequence[float],
    *,
    scene_radius: float = REFERENCE_RADIUS,
    settings: dict[str, dict[str, Any]] | None = None,
    drop_index: int = 0,
    clearance: Callable[[np.ndarray], np.ndarray] | None = None,
) -> Step | None:
    """The step a drag of tool ``kind`` defines (``None`` for a drag too short to mean one).

    Parameters
    ----------
    kind : str
        A palette kind other than ``"navigate"`` (``"sphere"`` is the drop).
    press : (3,) floats
        World point under the cursor at the press.
    drag : (3,) floats
        World drag vector in the view plane.
    view_dir : (3,) floats
        Viewing direction, from the camera towards the focal point.
    scene_radius : float
        Half the scene's bounding-box diagonal: scales the defaults (:func:`scaled_settings`),
        the weld's twist and the tiny-drag cut-off.
    settings : dict, optional
        Per-tool defaults (:data:`DEFAULTS` when omitted), for a scene of radius
        :data:`REFERENCE_RADIUS`.
    drop_index : int
        Number of objects so far: picks the drop's colour from the marbling palette.
    clearance : callable, optional
        ``clearance(points (K, 3)) -> (K,)`` distances to the model's surface: places the
        centre of a spherical shell or vortex (:func:`centre_depth`).
    """
    s = scaled_settings(kind, (settings or DEFAULTS).get(kind, {}), scene_radius)
    p = np.asarray(press, dtype=np.float64)
    d = np.asarray(drag, dtype=np.float64)
    v = _unit(view_dir)
    length = float(np.linalg.norm(d))
    # the session's bounds (tools.py): a torus's minor radius is length / 3
    if not length > max(1e-4 * max(scene_radius, 1e-9), 3 * MIN_LENGTH):
        return None
    m = d / length
    length = min(length, MAX_LENGTH)
    point = _vec(p)
    if kind == "sphere":
        color = MARBLING_PALETTE[drop_index % len(MARBLING_PALETTE)]
        return SphereStep(center=point, radius=_round(length), color=color)
    if kind == "line":
        return LineStep(point=point, direction=_vec(m), alpha=_round(length),
                        lam=s.get("lambda", 0.1), decay=s.get("decay", "exponential"))
    if kind == "comb":
        spine = np.cross(v, m)
        if not np.linalg.norm(spine) > 1e-9:
            spine = frame_from_normal(m)[1]
        return CombStep(point=point, direction=_vec(m), alpha=_round(length),
                        lam=s.get("lambda", 0.1), decay=s.get("decay", "exponential"),
                        spacing=s.get("spacing", 0.35), layout=s.get("layout", "rake"),
                        spine=_vec(_unit(spine)))
    if kind in ("shell", "vortex"):
        cls = ShellStep if kind == "shell" else VortexStep
        extra = {"decay": s.get("decay", "exponential")} if kind == "shell" else {}
        shape = s.get("shape", "spherical")
        radius = _round(length)
        if centres_swirl(kind, s):
            # On the view ray through the press (the swirl is centred where the user pressed,
            # whatever the depth), away from the surface: there the swirl is unbounded.
            point = _vec(p + centre_depth(p, v, radius, clearance) * v)
        return cls(shape=shape, point=point, direction=_vec(v), radius=radius,
                   alpha=s.get("alpha", 1.0), lam=s.get("lambda", 0.3), **extra)
    if kind == "wave":
        pattern = s.get("pattern", "eggcrate")
        count = 2 if pattern == "eggcrate" else 1
        amp = _round(length / 4.0)
        freq = float(s.get("frequency", 6.0))
        # The surface moves along the drag, in the view plane, and the pattern runs across the
        # drag on screen: the silhouette shows the waves (pushing along the view showed nothing).
        axis = np.cross(v, m)
        if not np.linalg.norm(axis) > 1e-9:
            axis = frame_from_normal(m)[1]
        return WaveStep(pattern=pattern, point=point, direction=_vec(m),
                        axis=_vec(_unit(axis)), amplitude=[amp] * count,
                        frequency=[freq] * count, phase=[float(s.get("phase", 0.0))] * count)
    if kind == "weld":
        r = max(scene_radius, 1e-9)
        twist = min(math.pi * length / r**2, MAX_RATE)
        return WeldStep(point=point, direction=_vec(m), twist=_round(twist))
    if kind == "object":
        shape_kind = s.get("kind", "sphere")
        color = MARBLING_PALETTE[drop_index % len(MARBLING_PALETTE)]
        if shape_kind == "sphere":
            shape: dict[str, Any] = {"kind": "sphere", "center": point, "radius": _round(length)}
        elif shape_kind == "torus":
            shape = {"kind": "torus", "center": point, "axis": _vec(v),
                     "major_radius": _round(length), "minor_radius": _round(length / 3)}
        elif shape_kind == "box":
            side = _round(1.2 * length)
            shape = {"kind": "box", "center": point, "size": [side, side, side]}
        elif shape_kind == "cylinder":
            shape = {"kind": "cylinder", "center": point, "axis": _vec(m),
                     "radius": _round(length / 2), "height": _round(2 * length)}
        else:
            raise ValueError(f"unknown primitive {shape_kind!r}")
        return ObjectStep(shape=shape, color=color)
    raise ValueError(f"unknown tool {kind!r}")


# ---------------------------------------------------------------------------------------------
# gizmos


@dataclass(frozen=True)
class Gizmo:
    """One piece of a tool's gizmo, in world coordinates.

    ``kind`` is ``"line"`` (``a`` to ``b``), ``"polyline"`` (``points``), ``"circle"``
    (``center``, ``normal``, ``radius``), ``"sphere"`` (``center``, ``radius``) or ``"point"``
    (``center``).
    """

    kind: str
    a: tuple[float, float, float] = (0.0, 0.0, 0.0)
    b: tuple[float, float, float] = (0.0, 0.0, 0.0)
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    radius: float = 0.0
    points: tuple[tuple[float, float, float], ...] = ()


def _t(v: Any) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=np.float64)
    return (float(a[0]), float(a[1]), float(a[2]))


#: A tool's reach: where its decay has fallen to this share of its strength.
REACH_SHARE = 0.1


def reach(lam: float, decay: str = "exponential", cap: float = math.inf) -> float:
    """Distance at which ``D(x)`` falls to :data:`REACH_SHARE` of ``alpha`` (at most ``cap``):
    ``log(share) / log(lambda)`` for the exponential decay, ``lambda (1/share - 1)`` for the
    hyperbolic one. The gizmos draw it as the tool's extent."""
    lam = float(lam)
    if decay == "hyperbolic":
        x = lam * (1.0 / REACH_SHARE - 1.0)
    elif 0.0 < lam < 1.0:
        x = math.log(REACH_SHARE) / math.log(lam)
    else:
        x = math.inf
    return float(min(x, cap))


def hover_radius(kind: str, settings: dict[str, dict[str, Any]] | None, scale: float) -> float:
    """Radius of the brush circle shown under the cursor before a press: how far the chosen
    tool reaches with its current defaults, at most half the scene radius ``scale`` (a drop
    or primitive: a small marker)."""
    s = scaled_settings(kind, (settings or DEFAULTS).get(kind, {}), scale)
    if kind in ("line", "shell", "vortex"):
        return reach(s.get("lambda", 0.1 if kind == "line" else 0.3),
                     s.get("decay", "exponential"), cap=0.5 * scale)
    if kind == "comb":
        return min(float(s.get("spacing", 0.35)) / 2, 0.5 * scale)
    if kind == "wave":
        return min(math.pi / max(float(s.get("frequency", 6.0)), 1e-9), 0.5 * scale)
    if kind == "weld":
        return 0.25 * scale
    return 0.08 * scale


def _span(p: np.ndarray, m: np.ndarray, bounds: np.ndarray | None, scale: float
          ) -> tuple[float, float]:
    """Parameter range along ``p + t m`` that covers ``bounds`` (2, 3), with a margin: a tool's
    line is drawn where the model is, not across the whole viewport."""
    if bounds is None:
        return -1.5 * scale, 1.5 * scale
    b = np.asarray(bounds, dtype=np.float64)
    corners = np.array([[b[i, 0], b[j, 1], b[k, 2]] for i in (0, 1) for j in (0, 1)
                        for k in (0, 1)])
    t = (corners - p) @ m
    margin = 0.1 * scale
    return float(min(t.min(), 0.0)) - margin, float(max(t.max(), 0.0)) + margin


def _wave_sheet(step: WaveStep, scale: float) -> list[Gizmo]:
    """A small wavy sheet: lines across the wave's plane lifted by ``g(x, y)`` along ``n``, so
    the gizmo shows the amplitude and the wavelength the step really has."""
    tool = step.tool()
    p = np.asarray(step.point, dtype=np.float64)
    half = 0.8 * scale
    s = np.linspace(-half, half, 97)
    _n, u, _v = tool.frame()  # type: ignore[attr-defined]
    # One section across the drag (u lies in the view plane when the gesture made the step).
    return [Gizmo("polyline", points=tuple(map(_t, tool.forward(p + np.outer(s, u)))))]


def gizmos_of(step: Step, scale: float = 1.0, bounds: np.ndarray | None = None,
              view: Any = None) -> list[Gizmo]:
    """The gizmo of ``step``: its line, axis, circle or sphere and its reach (``scale``: scene
    radius; ``bounds`` (2, 3): the model's, which the tool's lines are drawn across; ``view``:
    the viewing direction, across which a line's reach is drawn)."""
    if isinstance(step, SphereStep):
        return [Gizmo("sphere", center=_t(step.center), radius=float(step.radius)),
                Gizmo("point", center=_t(step.center))]
    if isinstance(step, ObjectStep):
        shape = step.shape
        c = getattr(shape, "center", None)
        return [Gizmo("point", center=_t(c))] if c is not None else []
    p = np.asarray(step.point, dtype=np.float64)  # type: ignore[union-attr]
    m = _unit(step.direction)  # type: ignore[union-attr]
    if isinstance(step, LineStep | CombStep):
        length = max(abs(float(step.alpha)), 0.2 * scale)
        t0, t1 = _span(p, m, bounds, scale)
        out = [Gizmo("line", a=_t(p + m * t0), b=_t(p + m * t1)),
               Gizmo("line", a=_t(p), b=_t(p + m * length)), Gizmo("point", center=_t(p))]
        if isinstance(step, CombStep):
            if step.layout == "rake":
                n_prime, _ = step.tool().rake_frame()  # type: ignore[attr-defined]
                for j in (-2, -1, 1, 2):
                    q = p + j * float(step.spacing) * n_prime
                    out.append(Gizmo("line", a=_t(q + m * t0), b=_t(q + m * t1)))
            else:  # concentric tubes: their rings about the line
                out.extend(Gizmo("circle", center=_t(p), normal=_t(m),
                                 radius=j * float(step.spacing)) for j in (1, 2))
        else:  # the band the line reaches, across the view: two lines beside the axis
            r = reach(step.lam, step.decay, cap=scale)
            w = np.cross(m, _unit(view)) if view is not None else np.zeros(3)
            if not np.linalg.norm(w) > 1e-9:
                w = frame_from_normal(m)[1]
            w = _unit(w)
            out.extend(Gizmo("line", a=_t(p + w * k * r + m * t0), b=_t(p + w * k * r + m * t1))
                       for k in (-1, 1))
        return out
    if isinstance(step, ShellStep):  # (and VortexStep)
        r = float(step.radius)
        out = [Gizmo("point", center=_t(p))]
        width = reach(step.lam, getattr(step, "decay", "exponential"), cap=scale)
        # A shell acts within |d - r| < reach; a vortex swirls everything inside, fading out
        # past r + reach.
        radii = [r + width] + ([max(r - width, 0.0)] if not isinstance(step, VortexStep) else [])
        if step.shape == "spherical":
            out.append(Gizmo("sphere", center=_t(p), radius=r))
            out.append(Gizmo("circle", center=_t(p), normal=_t(m), radius=r))
            out.extend(Gizmo("circle", center=_t(p), normal=_t(m), radius=x) for x in radii)
            out.append(Gizmo("line", a=_t(p - m * (r + width)), b=_t(p + m * (r + width))))
        else:
            t0, t1 = _span(p, m, bounds, scale)
            out.append(Gizmo("line", a=_t(p + m * t0), b=_t(p + m * t1)))
            for z in (t0, 0.0, t1):
                out.append(Gizmo("circle", center=_t(p + m * z), normal=_t(m), radius=r))
            out.extend(Gizmo("circle", center=_t(p), normal=_t(m), radius=x) for x in radii)
        return out
    if isinstance(step, WaveStep):
        amp = max(abs(float(a)) for a in step.amplitude)
        return [Gizmo("line", a=_t(p - m * amp), b=_t(p + m * amp)),
                Gizmo("point", center=_t(p)), *_wave_sheet(step, scale)]
    if isinstance(step, WeldStep):
        return [Gizmo("line", a=_t(p - m * 1.5 * scale), b=_t(p + m * 1.5 * scale)),
                Gizmo("circle", center=_t(p + m * 0.7 * scale), normal=_t(m), radius=0.25 * scale),
                Gizmo("circle", center=_t(p - m * 0.7 * scale), normal=_t(m), radius=0.25 * scale),
                Gizmo("point", center=_t(p))]
    return []


def step_dict(step: Any, **kw: Any) -> dict[str, Any]:
    """``step.model_dump(by_alias=True, **kw)`` without pydantic's serializer warnings."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return step.model_dump(by_alias=True, **kw)


def step_title(step: Step) -> str:
    """A short description of a step for the history list, e.g. ``"vortex (cylindrical)"``."""
    kind = step.type
    if isinstance(step, ObjectStep):
        base = f"{step.shape.kind}" + (f" {step.name!r}" if step.name else "")
        return f"object: {base}"
    if isinstance(step, SphereStep):
        return f"drop r={step.radius:.3g}"
    if isinstance(step, ShellStep):
        return f"{kind} ({step.shape})"
    if isinstance(step, CombStep):
        return f"comb ({step.layout})"
    if isinstance(step, WaveStep):
        return f"wave ({step.pattern})"
    return kind
