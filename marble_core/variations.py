"""Variations of a session: the last steps' parameters perturbed within their valid ranges.

:func:`make_variations` is a pure function of the input session, the seed and the strength:
the same arguments give equal sessions (and so byte-identical files through
:func:`marble_core.session.dumps_session`). Variant ``i`` draws from its own stream,
``Generator(PCG64(SeedSequence(seed).spawn(n)[i]))``, so it does not depend on ``n``.

What is perturbed, for the last ``last`` enabled tool steps (the last one the most: the
perturbation of the step ``j`` places before the last is scaled by ``0.6 ** j``), with ``σ`` the
strength and ``L`` the diagonal of the scene's rest bounds:

- positions (``point``, ``center``) move by a normal offset of ``0.05 σ L`` per axis;
- directions turn by at most ``15° σ`` about a random axis; ``spine`` and ``axis`` turn with
  them (so a rake or a wave keeps its frame);
- ``alpha``, ``twist`` and ``amplitude`` are scaled by ``exp(0.3 σ z)`` (the sign is kept),
  ``frequency`` by ``exp(0.15 σ z)``, ``phase`` moves by ``0.5 σ z`` radians;
- ``lambda`` of exponential decay moves in logit space (it stays in (0, 1)); of hyperbolic
  decay it is scaled (it stays > 0);
- ``radius`` and ``spacing`` are scaled by ``exp(0.2 σ z)`` (they stay > 0);

where ``z`` is a standard normal draw clipped to [-2.5, 2.5]. Object steps, decay kinds,
layouts, patterns, labels and ``enabled`` flags are kept. With ``append_tool`` every variant
ends with one random tool (line, comb, shell, vortex, wave or weld, labelled ``variation``) placed
inside the scene's bounds, its amount proportional to ``σ``: as ``σ → 0`` every variant tends
to the input. Every perturbed value is rounded to 6 significant digits and every variant is
validated; a step that would not validate keeps its original parameters.

Examples
--------
>>> from marble_core.session import loads_session
>>> s = loads_session('{"format": "marble-session", "version": 1, "steps": ['
...     '{"type": "object", "shape": {"kind": "sphere", "center": [0, 0, 0], "radius": 1}},'
...     '{"type": "line", "point": [0, 0, 0], "direction": [0, 0, 1], "alpha": 0.5,'
...     ' "lambda": 0.2}]}')
>>> a = make_variations(s, 3, seed=7, strength=0.5)
>>> b = make_variations(s, 3, seed=7, strength=0.5)
>>> a == b, len(a), [len(v.steps) for v in a]
(True, 3, [3, 3, 3])
>>> 0 < a[0].steps[1].lam < 1
True
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from pydantic import TypeAdapter, ValidationError

from .session import ObjectStep, Session, Step

__all__ = [
    "APPENDED_LABEL",
    "APPENDED_TYPES",
    "make_variations",
    "perturb_step",
    "random_tool",
    "scene_extent",
]

#: Label of the tool :func:`make_variations` appends.
APPENDED_LABEL = "variation"
#: Tool types the appended tool is drawn from.
APPENDED_TYPES = ("line", "comb", "shell", "vortex", "wave", "weld")

_POSITION_SIGMA = 0.05  # x scene diagonal
_MAX_TURN = math.radians(15.0)
_AMOUNT_SIGMA = 0.3
_FREQUENCY_SIGMA = 0.15
_PHASE_SIGMA = 0.5
_LOGIT_SIGMA = 0.4
_LENGTH_SIGMA = 0.2
_Z_CLIP = 2.5
_LOGIT_CLIP = 12.0  # lambda stays within [6.1e-6, 1 - 6.1e-6]
_RECENCY = 0.6
_DIGITS = 6
_TRIES = 5

_STEP: TypeAdapter[Any] = TypeAdapter(Step)


def _round(x: float) -> float:
    """``x`` to 6 significant digits (a nonzero value stays nonzero, the sign is kept)."""
    return float(f"{float(x):.{_DIGITS}g}")


def _vec(v: Any) -> list[float]:
    return [_round(x) for x in np.asarray(v, dtype=np.float64)]


def _z(rng: np.random.Generator, size: int | None = None) -> Any:
    return np.clip(rng.standard_normal(size), -_Z_CLIP, _Z_CLIP)


def _rotation(rng: np.random.Generator, max_angle: float) -> np.ndarray:
    """A rotation matrix by an angle in [-max_angle, max_angle] about a random axis."""
    axis = rng.standard_normal(3)
    axis /= max(float(np.linalg.norm(axis)), 1e-300)
    angle = max_angle * rng.uniform(-1.0, 1.0)
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def scene_extent(session: Session) -> tuple[np.ndarray, float]:
    """Centre and diagonal of the rest bounds of the session's objects.

    Returns ``(origin, 1.0)`` for a session without objects. Mesh files are read (relative
    paths against ``session.base_dir``); primitives are measured analytically.
    """
    from .scene import Scene

    if not any(isinstance(s, ObjectStep) or s.type == "sphere" for s in session.steps):
        return np.zeros(3), 1.0
    # A huge max_edge keeps the tessellation minimal: only the bounds are needed.
    bounds = Scene.from_session(session, max_edge=1e30).bounds
    diag = float(np.linalg.norm(bounds[1] - bounds[0]))
    return (bounds[0] + bounds[1]) / 2, diag if diag > 0 else 1.0


def perturb_step(
    step: Mapping[str, Any], rng: np.random.Generator, sigma: float, scale: float
) -> dict[str, Any]:
    """A perturbed copy of a tool step's JSON-style dict (see the module docstring).

    Parameters
    ----------
    step : mapping
        ``step.model_dump(by_alias=True, exclude_none=True)`` of a tool step.
    rng : numpy.random.Generator
        The random stream (advanced).
    sigma : float
        Perturbation strength, >= 0 (0: only rounding).
    scale : float
        Scene size (the rest bounds' diagonal): positions move relative to it.
    """
    out = dict(step)
    for key in ("point", "center"):
        if key in out:
            p = np.asarray(out[key], dtype=np.float64)
            out[key] = _vec(p + _z(rng, 3) * (_POSITION_SIGMA * sigma * scale))
    if "direction" in out:
        rot = _rotation(rng, _MAX_TURN * min(sigma, 1.0))
        d = np.asarray(out["direction"], dtype=np.float64)
        d = rot @ (d / np.linalg.norm(d))
        out["direction"] = _vec(d / np.linalg.norm(d))
        for key in ("spine", "axis"):
            if key in out:
                out[key] = _vec(rot @ np.asarray(out[key], dtype=np.float64))
    for key in ("alpha", "twist"):
        if key in out:
            out[key] = _round(out[key] * math.exp(_AMOUNT_SIGMA * sigma * _z(rng)))
    if "amplitude" in out:
        out["amplitude"] = [
            _round(a * math.exp(_AMOUNT_SIGMA * sigma * _z(rng))) for a in out["amplitude"]
        ]
    if "frequency" in out:
        out["frequency"] = [
            _round(w * math.exp(_FREQUENCY_SIGMA * sigma * _z(rng))) for w in out["frequency"]
        ]
    if "phase" in out:
        out["phase"] = [_round(ph + _PHASE_SIGMA * sigma * _z(rng)) for ph in out["phase"]]
    if "lambda" in out:
        lam = float(out["lambda"])
        if out.get("decay", "exponential") == "exponential":
            logit = math.log(lam / (1.0 - lam)) + _LOGIT_SIGMA * sigma * _z(rng)
            logit = min(max(logit, -_LOGIT_CLIP), _LOGIT_CLIP)
            out["lambda"] = _round(1.0 / (1.0 + math.exp(-logit)))
        else:
            out["lambda"] = _round(lam * math.exp(_LENGTH_SIGMA * sigma * _z(rng)))
    for key in ("radius", "spacing"):
        if key in out:
            out[key] = _round(out[key] * math.exp(_LENGTH_SIGMA * sigma * _z(rng)))
    return out


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / max(float(np.linalg.norm(v)), 1e-300)


def random_tool(
    rng: np.random.Generator, sigma: float, center: np.ndarray, scale: float
) -> dict[str, Any]:
    """A random tool step (JSON-style dict) inside a scene of ``center`` and diagonal ``scale``.

    Its amount (``alpha``, ``twist``, ``amplitude``) is proportional to ``sigma``; the decay is
    exponential with a decay length relative to the scene's size.
    """
    kind = APPENDED_TYPES[int(rng.integers(len(APPENDED_TYPES)))]
    r = scale / 2  # the scene's "radius"
    point = _vec(center + rng.uniform(-0.25, 0.25, 3) * scale)
    direction = _unit(rng)
    sign = 1.0 if rng.uniform() < 0.5 else -1.0
    # lambda ** (distance) with lambda = lambda0 ** (1 / r): decays to lambda0 at distance r.
    lam = _round(min(max(rng.uniform(0.01, 0.3) ** (1.0 / r), 1e-6), 0.999))
    step: dict[str, Any] = {"type": kind, "point": point, "direction": _vec(direction)}
    if kind in ("line", "comb"):
        step["alpha"] = _round(sign * sigma * rng.uniform(0.15, 0.4) * r)
        step["lambda"] = lam
        if kind == "comb":
            step["spacing"] = _round(rng.uniform(0.2, 0.5) * r)
            if rng.uniform() < 0.5:
                step["layout"] = "rake"
                spine = np.cross(direction, _unit(rng))
                step["spine"] = _vec(spine / max(float(np.linalg.norm(spine)), 1e-300))
    elif kind in ("shell", "vortex"):
        radius = rng.uniform(0.3, 0.8) * r
        step["shape"] = "spherical" if rng.uniform() < 0.5 else "cylindrical"
        step["radius"] = _round(radius)
        step["alpha"] = _round(sign * sigma * rng.uniform(0.5, 1.5) * radius)
        step["lambda"] = lam
    elif kind == "wave":
        pattern = "eggcrate" if rng.uniform() < 0.5 else "rings"
        count = 2 if pattern == "eggcrate" else 1
        step["pattern"] = pattern
        step["amplitude"] = [_round(sigma * rng.uniform(0.02, 0.08) * r) for _ in range(count)]
        step["frequency"] = [
            _round(2 * math.pi / (rng.uniform(0.3, 0.8) * r)) for _ in range(count)
        ]
        step["phase"] = [_round(rng.uniform(0.0, 2 * math.pi)) for _ in range(count)]
    else:  # weld
        step["twist"] = _round(sign * sigma * rng.uniform(0.5, 2.0) / r)
    step["label"] = APPENDED_LABEL
    return step


def _validated(candidate: Mapping[str, Any]) -> Any | None:
    try:
        return _STEP.validate_python(dict(candidate))
    except ValidationError:
        return None


def make_variations(
    session: Session,
    n: int,
    seed: int,
    strength: float,
    *,
    append_tool: bool = True,
    last: int = 3,
    scale: float | None = None,
) -> list[Session]:
    """``n`` sessions derived from ``session`` by perturbing the parameters of its last steps.

    Parameters
    ----------
    session : Session
        The input (not modified).
    n : int
        Number of variants (>= 0).
    seed : int
        Seed (>= 0) of the random streams; the same seed gives equal variants.
    strength : float
        Perturbation strength in (0, 1]; everything scales with it (see the module docstring).
    append_tool : bool
        End every variant with one random tool (labelled :data:`APPENDED_LABEL`).
    last : int
        Number of trailing enabled tool steps to perturb.
    scale : float, optional
        Scene size that positions are jittered relative to (default: the diagonal of the rest
        bounds, :func:`scene_extent`).

    Returns
    -------
    list of Session
        Validated sessions; ``metadata`` gains ``variation_of`` (the input's file name or
        title), ``variation`` (its number from 1), ``variation_seed`` and ``variation_strength``
        (so a variant does not depend on ``n`` either).

    Raises
    ------
    ValueError
        ``n`` or ``seed`` negative, or ``strength`` outside (0, 1].
    """
    if isinstance(n, bool) or int(n) != n or n < 0:
        raise ValueError(f"n must be an integer >= 0, got {n!r}")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    strength = float(strength)
    if not (math.isfinite(strength) and 0.0 < strength <= 1.0):
        raise ValueError(f"strength must be in (0, 1], got {strength!r}")
    n, seed = int(n), int(seed)
    center, diag = scene_extent(session)
    if scale is not None:
        diag = float(scale)
    tool_idx = [
        i for i, s in enumerate(session.steps) if s.enabled and not isinstance(s, ObjectStep)
    ]
    targets = tool_idx[-last:] if last > 0 else []
    source = session.source_name if session.source_name != "<session>" else None
    origin = source or session.metadata.get("title") or "session"
    variants: list[Session] = []
    for i, child in enumerate(np.random.SeedSequence(seed).spawn(n)):
        rng = np.random.Generator(np.random.PCG64(child))
        steps: list[Any] = list(session.steps)
        for rank, index in enumerate(reversed(targets)):
            original = steps[index].model_dump(by_alias=True, exclude_none=True)
            sigma = strength * _RECENCY**rank
            for _ in range(_TRIES):
                step = _validated(perturb_step(original, rng, sigma, diag))
                if step is not None:
                    steps[index] = step
                    break
        if append_tool:
            for _ in range(_TRIES):
                step = _validated(random_tool(rng, strength, center, diag))
                if step is not None:
                    steps.append(step)
                    break
        metadata = dict(session.metadata)
        metadata.update(
            variation_of=origin,
            variation=str(i + 1),
            variation_seed=str(seed),
            variation_strength=repr(strength),
        )
        variant = session.with_steps(steps).model_copy(update={"metadata": metadata})
        variants.append(variant.located(session.base_dir, source_name=session.source_name))
    return variants
