"""Issue 4 acceptance on a real scan: the closed bunny after a cylindrical vortex through its body.

The cases are the ones ``marble bench`` times (:func:`app.bench.remesh_bunny_case`): the vortex
alone, then a weld through the body, or after a line across it. The vortex axis pierces the
surface twice, where the swirl is unbounded, which is what makes them hard.
"""

from __future__ import annotations

import numpy as np
import pytest
from intersect import self_intersections
from test_remesh import _edges_len, _min_angles_deg

from app.bench import BUNNY_CASES, remesh_bunny_case
from marble_core import meshutil as mu
from marble_core.evaluate import NumpyBackend


@pytest.fixture(scope="module", params=BUNNY_CASES)
def bunny(request):
    return remesh_bunny_case(NumpyBackend(), case=request.param)


def test_converges_closed_and_within_the_edge_bound(bunny):
    mesh, _, settings, res = bunny
    assert res.converged and res.long_edges == 0
    assert res.splits > 0 and res.collapses > 0 and res.flips > 0
    assert mu.is_closed(res.faces) and mu.is_manifold_oriented(res.faces)
    assert mu.euler_characteristic(len(res.rest), res.faces) == mu.euler_characteristic(
        len(mesh.vertices), mesh.faces)
    assert _edges_len(res.deformed, res.faces).max() <= settings.max_edge * (1 + 1e-12)


def test_deformed_is_f_of_rest(bunny):
    _, tools, _, res = bunny
    np.testing.assert_allclose(res.deformed, NumpyBackend().deform(tools, res.rest), atol=1e-9)


def test_volume_and_quality(bunny):
    mesh, _, _, res = bunny
    # The tools preserve volume: the remeshed surface keeps the rest mesh's volume.
    rest_volume = mu.signed_volume(mesh.vertices, mesh.faces)
    assert abs(mu.signed_volume(res.deformed, res.faces) / rest_volume - 1) < 5e-3
    q = _min_angles_deg(res.deformed, res.faces)
    assert q.min() > 0 and np.mean(q >= 15) >= 0.95


def test_no_self_intersections(bunny):
    """Where the vortex axis pierces the surface the swirl turns faster than any finite mesh
    resolves; the remesher retriangulates those two cores (and nothing else crosses). After
    the weld one of them needs a wider disk than the others (10 rings of faces)."""
    _, _, _, res = bunny
    assert res.cores == 2 and res.tangled == 0
    assert len(self_intersections(res.deformed, res.faces)) == 0
