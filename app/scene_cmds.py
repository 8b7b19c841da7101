"""``marble render``, ``export``, ``info`` and ``validate``: the commands over one session's scene
(also the tasks of their Dask batches, :mod:`app.batch`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import numpy as np

from marble_core.text import printable

from .common import (
    EXIT_FAILURE,
    EXIT_OK,
    EXPORT_SUFFIXES,
    CliError,
    backend_of,
    budget_of,
    check_output_path,
    remeshing,
)

__all__ = ["SCENE_COMMANDS", "cmd_export", "cmd_info", "cmd_render", "cmd_validate",
           "deformed", "load_scene", "remesh_info", "scene_info", "scene_mesh"]


def scene_mesh(args: argparse.Namespace, scene: Any, backend: Any) -> tuple[Any, Any]:
    """The deformed scene mesh, remeshed unless asked not to; and the remesh result or None.

    A remesh that runs past ``--remesh-timeout`` is cancelled: the tessellation is used, with a
    one-line notice (a tool whose singular set lies on the surface can refine for very long).
    """
    from marble_core.remesh import RemeshCancelled

    remesh = remeshing(args, scene.session)
    if not remesh:
        return scene.evaluate(backend), None
    deadline = time.monotonic() + args.remesh_timeout
    try:
        return scene.remeshed(backend, cancel=lambda: time.monotonic() > deadline)
    except RemeshCancelled:
        print(f"marble: remeshing {printable(args.session.name)} stopped after "
              f"{args.remesh_timeout:g} s (--remesh-timeout); using the tessellation",
              file=sys.stderr)
        return scene.evaluate(backend), None


def load_scene(args: argparse.Namespace):
    """Load, check (:func:`~marble_core.scene.check_scene`, as ``validate`` does) and build
    the scene of ``args.session``."""
    from marble_core.scene import Scene, check_scene
    from marble_core.session import load_session

    session = load_session(args.session, allow_outside=getattr(args, "allow_outside", False))
    remesh = remeshing(args, session)
    checked = check_scene(session, budget=budget_of(args), remesh=remesh)
    try:
        return session, Scene.from_session(session, mesh_cache=checked.meshes)
    except ValueError as exc:  # a tessellation past its limit that the estimate missed
        raise CliError(f"{args.session.name}: {exc}") from None


def deformed(args: argparse.Namespace, scene: Any, backend: Any) -> tuple[Any, Any]:
    """:func:`scene_mesh`, refused unless its points and volumes are finite."""
    from marble_core.scene import check_deformed

    mesh, result = scene_mesh(args, scene, backend)
    check_deformed(scene, mesh)
    return mesh, result


def cmd_render(args: argparse.Namespace) -> int:
    from marble_core.render import render_png

    if args.output.suffix.lower() != ".png":
        raise CliError(f"{args.output}: output must be a .png file")
    check_output_path(args.output)
    session, scene = load_scene(args)
    mesh, _ = deformed(args, scene, backend_of(args))
    render_png(mesh, args.output, size=args.size, view=session.view,
               transparent=args.transparent)
    print(f"wrote {printable(args.output)} ({args.size[0]}x{args.size[1]}, "
          f"{len(mesh.faces)} triangles)")
    return EXIT_OK


def cmd_export(args: argparse.Namespace) -> int:
    from marble_core.export import export_scene_mesh

    if args.output.suffix.lower() not in EXPORT_SUFFIXES:
        raise CliError(
            f"{args.output}: unsupported format {args.output.suffix!r}; "
            f"use one of {', '.join(EXPORT_SUFFIXES)}"
        )
    check_output_path(args.output)
    _, scene = load_scene(args)
    mesh, _ = deformed(args, scene, backend_of(args))
    from marble_core.mesh_io import MeshError

    try:
        export_scene_mesh(mesh, args.output)
    except MeshError as exc:  # the input was fine: writing failed
        raise CliError(str(exc), EXIT_FAILURE) from exc
    print(f"wrote {printable(args.output)} ({len(mesh.points)} vertices, {len(mesh.faces)} "
          f"faces, "
          f"{len(scene.objects)} objects)")
    return EXIT_OK


def scene_info(scene: Any, mesh: Any) -> dict[str, Any]:
    """The ``info`` document of an evaluated scene."""
    from marble_core.meshutil import signed_volume

    objects = []
    for obj in scene.objects:
        pts, faces = mesh.object_slice(obj.id)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        objects.append({
            "id": obj.id,
            "name": obj.name,
            "kind": obj.shape.kind,
            "step": obj.step_index,
            "vertices": int(len(pts)),
            "faces": int(len(faces)),
            "closed": obj.closed,
            "volume": float(signed_volume(pts, faces)) if obj.closed else None,
            "rest_volume": obj.rest_volume,
            "exact_rest_volume": obj.exact_rest_volume(),
            "bounds": [lo.tolist(), hi.tolist()],
        })
    return {
        "title": scene.session.metadata.get("title"),
        "steps": len(scene.session.steps),
        "tools": len(scene.tools),
        "max_edge": scene.max_edge,
        "min_edge": scene.min_edge,
        "vertices": int(len(mesh.points)),
        "faces": int(len(mesh.faces)),
        "evaluation_seconds": mesh.seconds,
        "objects": objects,
    }


def remesh_info(scene: Any, mesh: Any, result: Any) -> dict[str, Any]:
    """Statistics of an adaptive remesh for ``info``."""
    from marble_core.meshutil import signed_volume

    p, f = mesh.points, mesh.faces
    a, b, c = p[f[:, 0]], p[f[:, 1]], p[f[:, 2]]
    edges = np.stack([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1),
                      np.linalg.norm(a - c, axis=1)], axis=1)

    def corner(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        cos = np.einsum("ij,ij->i", u, v) / np.maximum(
            np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1), 1e-300)
        return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))

    min_angle = np.minimum.reduce([corner(b - a, c - a), corner(a - b, c - b),
                                   corner(a - c, b - c)])
    errors = []
    for obj in scene.objects:
        exact = obj.exact_rest_volume() or obj.rest_volume
        if not obj.closed or not exact:
            continue
        pts, faces = mesh.object_slice(obj.id)
        volume = float(signed_volume(pts, faces))
        errors.append({"id": obj.id, "volume": volume, "exact": float(exact),
                       "relative_error": volume / float(exact) - 1.0})
    q = np.quantile(min_angle, [0.0, 0.01, 0.05, 0.5]) if len(min_angle) else np.zeros(4)
    return {
        "splits": result.splits, "collapses": result.collapses, "flips": result.flips,
        "cores": result.cores, "tangled": result.tangled,
        "passes": result.passes, "seconds": result.seconds, "converged": result.converged,
        "stopped_by_max_vertices": result.stopped_by_max_vertices,
        "max_edge": float(edges.max()) if len(edges) else 0.0,
        "max_edge_limit": scene.max_edge,
        "min_angle_quantiles": {"min": q[0], "q01": q[1], "q05": q[2], "median": q[3]},
        "volume_error": errors,
    }


def cmd_info(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    _, scene = load_scene(args)
    build_s = time.perf_counter() - t0
    backend = backend_of(args)
    mesh, result = deformed(args, scene, backend)
    info = scene_info(scene, mesh)
    info["remesh"] = remesh_info(scene, mesh, result) if result is not None else None
    info["build_seconds"] = build_s
    info["backend"] = backend.name
    info["device"] = getattr(backend, "device_name", None)
    info["kernel_build_seconds"] = getattr(backend, "build_seconds", None)
    if args.json:
        print(json.dumps(info, indent=2))
        return EXIT_OK
    # Titles and names come from the session file: escaped, they cannot drive the terminal.
    title = printable(info["title"] or args.session.name)
    print(f"{title}: {info['steps']} steps ({info['tools']} tools), {len(info['objects'])} "
          f"objects, {info['vertices']} vertices, {info['faces']} faces")
    device = f" on {printable(info['device'])}" if info["device"] else ""
    print(f"tessellation max_edge {info['max_edge']:.4g}, build {build_s * 1e3:.1f} ms, "
          f"evaluation {mesh.seconds * 1e3:.1f} ms ({info['backend']}{device})")
    rm = info["remesh"]
    if rm is not None:
        stop = "converged" if rm["converged"] else (
            "stopped at max_vertices" if rm["stopped_by_max_vertices"] else "not converged")
        angles = rm["min_angle_quantiles"]
        from marble_core.remesh import cores_note

        cores = cores_note(rm["cores"], rm["tangled"])
        print(f"remesh: {rm['splits']} splits, {rm['collapses']} collapses, {rm['flips']} "
              f"flips{cores}, {rm['passes']} passes, {rm['seconds']:.2f} s, {stop}; max edge "
              f"{rm['max_edge']:.4g} (limit {rm['max_edge_limit']:.4g}); min angle "
              f"q01 {angles['q01']:.1f}°, median {angles['median']:.1f}°")
        for e in rm["volume_error"]:
            print(f"  volume of [{e['id']}] {e['volume']:.6g} vs exact {e['exact']:.6g} "
                  f"({e['relative_error'] * 100:+.3f}%)")
    for o in info["objects"]:
        if o["closed"]:
            vol = f"volume {o['volume']:.6g} (rest {o['rest_volume']:.6g})"
        else:
            vol = "open (volume undefined)"
        lo, hi = np.round(o["bounds"][0], 4).tolist(), np.round(o["bounds"][1], 4).tolist()
        print(f"  [{o['id']}] {printable(o['name'])} ({o['kind']}, step {o['step']}): "
              f"{o['vertices']} vertices, {o['faces']} faces, {vol}, bounds {lo} .. {hi}")
    return EXIT_OK


def cmd_validate(args: argparse.Namespace) -> int:
    from marble_core.scene import check_scene
    from marble_core.session import load_session

    session = load_session(args.session, allow_outside=args.allow_outside)
    checked = check_scene(session, budget=budget_of(args))
    print(f"{printable(args.session.name)}: valid ({len(session.steps)} steps, about "
          f"{checked.faces:,} faces at max_edge {checked.max_edge:.4g})")
    return EXIT_OK

#: The commands a batch runs per session (:mod:`app.batch`).
SCENE_COMMANDS = {"render": cmd_render, "export": cmd_export, "info": cmd_info}
