"""The demo room: a scene of coloured boxes and emissive panels whose radiance is known exactly.

:func:`room` builds a :class:`fresnelfit.render.Scene`: the inside of an axis-aligned box, each
wall a constant colour, with boxes on the floor and two emissive panels on the ceiling.  Every
surface is a constant colour (per-vertex attributes, returned unchanged by the scene's default
shader), so maps baked from it with :func:`fresnelfit.render.render_cube` or
:func:`~fresnelfit.render.render_dual_paraboloid` can be checked against ray casting, and its
reflections have a known answer.  The notebooks, the GL cross-check
(:mod:`fresnelfit.gl.crosscheck`) and the test data (``data_synth``, which re-exports it) draw
it.

    room = fresnelfit.scenes.room(tessellation=8)  # a Room: .scene, .boxes, .panels, ...
    cube = fresnelfit.render.render_cube(room.scene, (0.5, -0.5, 0.3), 64)

The boxes' sizes, places and colours are drawn by NumPy from the words of a JAX PRNG key, so one
key gives the same room on every backend.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np

from . import mesh as _mesh
from . import render

__all__ = ["Room", "room"]


def _rng(key) -> np.random.Generator:
    """A NumPy generator seeded with the words of ``key`` (a JAX PRNG key, typed or raw)."""
    try:
        words = np.asarray(jax.random.key_data(key))
    except (TypeError, ValueError) as err:
        raise TypeError(
            "key must be a JAX PRNG key (jax.random.key(...) or jax.random.PRNGKey(...)); got "
            f"{type(key).__name__}"
        ) from err
    return np.random.default_rng(words.ravel().tolist())


class Room(NamedTuple):
    """The scene and what made it: ``boxes`` as ``(centre, half_size, colour)`` and
    ``panels`` as ``(centre, half_size, radiance)`` (axis-aligned boxes), ``half`` the room's
    half extents and ``wall_colours`` per wall (+X, -X, +Y, -Y, +Z, -Z)."""

    scene: render.Scene
    half: np.ndarray
    wall_colours: np.ndarray
    boxes: list
    panels: list


def _box(centre, half, n):
    """An axis-aligned box, each face an n x n grid (for the paraboloid transform)."""
    verts, faces, offset = [], [], 0
    rots = [
        np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]]),  # +X
        np.array([[0.0, -1, 0], [-1, 0, 0], [0, 0, -1]]),  # -X
        np.diag([1.0, 1, 1]),  # +Y
        np.diag([1.0, -1, -1]),  # -Y
        np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),  # +Z: (x, 1, z) -> (x, -z, 1)
        np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),  # -Z: (x, 1, z) -> (x, z, -1)
    ]
    grid = _mesh.plane((2, 2), (n, n))
    p0 = np.asarray(grid.vertices, np.float64) + np.array([0.0, 1.0, 0.0])
    f0 = np.asarray(grid.faces)
    for r in rots:
        verts.append((p0 @ r.T) * half + centre)
        faces.append(f0 + offset)
        offset += len(p0)
    return np.concatenate(verts), np.concatenate(faces)


def room(
    key: jax.Array | None = None,
    *,
    half=(4.0, 3.0, 5.0),
    n_boxes: int = 3,
    tessellation: int = 8,
) -> Room:
    """A room (the inside of an axis-aligned box, walls of different colours) with ``n_boxes``
    coloured boxes on the floor and two emissive panels on the ceiling (radiance 20).

    ``key`` (a JAX PRNG key; default ``PRNGKey(0)``) draws the boxes' sizes, places and colours.
    Every face is an ``tessellation x tessellation`` grid, fine enough for the dual-paraboloid
    vertex transform.  Per-vertex attributes are the RGB radiance; the scene's shader returns
    them unchanged.
    """
    if not isinstance(n_boxes, int) or n_boxes < 0:
        raise ValueError(f"n_boxes must be a non-negative int; got {n_boxes!r}")
    if not isinstance(tessellation, int) or tessellation < 1:
        raise ValueError(f"tessellation must be a positive int; got {tessellation!r}")
    h = np.asarray(half, np.float64)
    if h.shape != (3,) or not np.all(h > 0):
        raise ValueError(f"half must be three positive extents; got {half!r}")
    rng = _rng(jax.random.PRNGKey(0) if key is None else key)
    walls = np.array(
        [
            [0.7, 0.2, 0.2],
            [0.2, 0.6, 0.2],
            [0.8, 0.8, 0.8],
            [0.4, 0.3, 0.2],
            [0.2, 0.3, 0.7],
            [0.7, 0.7, 0.3],
        ]
    )
    v, f = _box(np.zeros(3), h, tessellation)
    per_face = len(v) // 6
    colours = [np.repeat(walls, per_face, axis=0)]
    verts, faces, offset = [v], [f], len(v)
    boxes, panels = [], []
    for _ in range(n_boxes):
        size = rng.uniform(0.3, 0.9, 3) * np.minimum(h, 1.5)
        centre = np.array(
            [
                rng.uniform(-h[0] + size[0], h[0] - size[0]),
                -h[1] + size[1],
                rng.uniform(-h[2] + size[2], h[2] - size[2]),
            ]
        )
        colour = rng.uniform(0.1, 0.9, 3)
        boxes.append((centre, size, colour))
    for sx in (-0.45, 0.45):
        size = np.array([0.25 * h[0], 0.02, 0.2 * h[2]])
        centre = np.array([sx * h[0], h[1] - 0.05, 0.0])
        panels.append((centre, size, np.full(3, 20.0)))
    for centre, size, colour in boxes + panels:
        bv, bf = _box(centre, size, max(1, tessellation // 2))
        verts.append(bv)
        faces.append(bf + offset)
        colours.append(np.tile(colour, (len(bv), 1)))
        offset += len(bv)
    m = _mesh.Mesh(np.concatenate(verts).astype(np.float32), np.concatenate(faces))
    scene = render.Scene(m, attributes=np.concatenate(colours).astype(np.float32))
    return Room(scene, h, walls, boxes, panels)
