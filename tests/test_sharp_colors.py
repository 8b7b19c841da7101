"""Sharp colour boundaries: colour indices through a nearest-neighbour texture, not blends.

``render_png`` draws a pattern's boundaries as sharp lines through the middle of the edges they
cross. Plain vertex-colour interpolation blends neighbouring colours over whole triangles; on a
coarse striped sphere that turns about a quarter of the pixels into in-between hues, which the
hue test below rejects.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from marble_core.pattern import hex_to_rgb
from marble_core.render import (
    COLOR_TABLE,
    COLOR_TCOORDS,
    colored_polydata,
    render_png,
    sharp_colors,
    to_polydata,
)
from marble_core.scene import Scene
from marble_core.session import ObjectStep, Pattern, Remesh, Session, SphereShape, View

COLORS = ["#d94f70", "#2f6690", "#f2c14e"]
VIEW = View(position=(3.5, 1.0, 2.0), focal_point=(0, 0, 0), up=(0, 0, 1))


@pytest.fixture(autouse=True)
def _headless(monkeypatch: pytest.MonkeyPatch) -> None:
    # as ``marble render`` on a server: EGL, no X server (also under pytest-xvfb)
    if os.environ.get("DISPLAY"):
        monkeypatch.delenv("DISPLAY")


def striped_mesh(max_edge: float = 0.2):
    """A unit sphere, coarsely tessellated, with 8 tilted stripes in three colours."""
    session = Session.new(
        [ObjectStep(shape=SphereShape(center=(0, 0, 0), radius=1.0),
                    pattern=Pattern(kind="stripes", axis=(0.3, 0.2, 1.0), period=0.25,
                                    colors=COLORS))],
        remesh=Remesh(max_edge=max_edge),
    )
    return Scene.from_session(session).evaluate()


def hue(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """HSV hue in degrees and chroma (max - min) of uint8 RGB pixels.

    Hue is invariant to shading (a scale) and to a white specular highlight (an offset), so a
    lit pattern colour keeps the hue of the pattern colour.
    """
    c = np.asarray(rgb, dtype=np.float64)
    mx, mn = c.max(-1), c.min(-1)
    d = np.maximum(mx - mn, 1e-9)
    r, g, b = c[..., 0], c[..., 1], c[..., 2]
    h = np.where(mx == r, ((g - b) / d) % 6, np.where(mx == g, (b - r) / d + 2, (r - g) / d + 4))
    return h * 60.0, mx - mn


def hue_classes(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Per object pixel: the nearest pattern colour by hue, and the hue distance (degrees)."""
    from scipy.ndimage import binary_erosion

    img = np.asarray(Image.open(path))
    inside = binary_erosion(img[..., 3] == 255, iterations=2)  # no silhouette antialiasing
    h, chroma = hue(img[..., :3])
    pattern_hue, _ = hue(np.array([hex_to_rgb(c) for c in COLORS]))
    sel = inside & (chroma > 12)
    assert sel.sum() > 0.9 * inside.sum() > 20000, "the sphere fills the picture, coloured"
    dist = np.abs((h[sel][:, None] - pattern_hue[None, :] + 180.0) % 360.0 - 180.0)
    return dist.argmin(axis=1), dist.min(axis=1)


def test_render_has_only_the_pattern_colours(tmp_path: Path) -> None:
    mesh = striped_mesh()
    sharp = render_png(mesh, tmp_path / "sharp.png", size=(400, 400), view=VIEW,
                       transparent=True)
    blend = render_png(mesh, tmp_path / "blend.png", size=(400, 400), view=VIEW,
                       transparent=True, sharp=False)
    cls, dist = hue_classes(sharp)
    off = float((dist > 10).mean())
    assert off < 0.02, f"{off:.1%} of the pixels are blends: the transition band is thin"
    share = np.bincount(cls, minlength=3) / len(cls)
    assert share.min() > 0.1, f"every stripe colour shows: {share}"
    _, blend_dist = hue_classes(blend)
    blend_off = float((blend_dist > 10).mean())
    assert blend_off > 0.1, "vertex-colour interpolation blends (the test can tell)"
    assert blend_off > 10 * off


def test_sharp_colors_keeps_consecutive_faces_and_copies_the_others() -> None:
    # one index per distinct colour, in sorted order: 10 -> 0, 20 -> 1, 30 -> 2
    colors = np.array([[10, 0, 0], [20, 0, 0], [30, 0, 0], [10, 0, 0]], np.uint8)
    faces = np.array([[0, 1, 3], [1, 2, 3], [0, 2, 3]])
    sc = sharp_colors(faces, colors)
    assert sc is not None
    assert sc.table[:3].tolist() == [[10, 0, 0], [20, 0, 0], [30, 0, 0]]
    assert np.array_equal(sc.faces[:2], faces[:2]), "consecutive indices: shared vertices"
    # face 2 has colours 10 and 30 (indices 0 and 2): an index ramp 0..2 would show 20
    assert sc.n_copies == 3 and np.array_equal(sc.source[4:], faces[2])
    copied = sc.index[sc.faces[2]]
    assert np.ptp(copied) == 1, "its copies index an adjacent pair"
    assert np.array_equal(sc.table[copied], colors[faces[2]]), "in their own colours"
    tc = sc.tcoords()
    assert np.allclose(tc[:, 0] * len(sc.table) - 0.5, sc.index)


def test_sharp_colors_limits_the_table() -> None:
    rgb = np.arange(30, dtype=np.uint8)[:, None].repeat(3, axis=1)
    faces = np.arange(30).reshape(10, 3)
    assert sharp_colors(faces, rgb, max_colors=16) is None
    poly = colored_polydata(np.zeros((30, 3)), faces, rgb, np.zeros((30, 3)), sharp=True)
    assert COLOR_TABLE in poly.field_data, "30 colours fit the default table"
    assert np.array_equal(poly.field_data[COLOR_TABLE], rgb), "one entry per colour"


def test_polydata_keeps_vertex_colours() -> None:
    mesh = striped_mesh()
    plain = to_polydata(mesh)
    assert plain.n_points == len(mesh.points) and COLOR_TABLE not in plain.field_data
    assert np.array_equal(plain.point_data["color"], mesh.colors)
    poly = to_polydata(mesh, sharp=True)
    n = len(mesh.points)
    assert np.array_equal(poly.point_data["color"][:n], mesh.colors), "colours unchanged"
    assert np.allclose(poly.points[:n], mesh.points)
    assert poly.point_data[COLOR_TCOORDS].shape == (poly.n_points, 2)
    table = np.asarray(poly.field_data[COLOR_TABLE])
    sc = sharp_colors(mesh.faces, mesh.colors)
    assert sc is not None and np.array_equal(table, sc.table)
    # every rendered vertex indexes its own colour
    assert np.array_equal(table[sc.index], poly.point_data["color"])
