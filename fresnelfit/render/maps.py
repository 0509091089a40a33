"""Rendering into reflection maps: a scene seen from a reflector's centre as a
:class:`~fresnelfit.envmap.CubeMap` (six 90-degree views) or a
:class:`~fresnelfit.envmap.DualParaboloid` (the lecture's per-vertex paraboloid transform),
through the same stages as a camera view."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float

from .. import camera as _camera
from .. import raster
from ..envmap import CubeMap, DualParaboloid
from .image import image_program, render
from .samples import shared_capacities
from .scene import (
    Scene,
    as_background,
    check_center,
    check_near_far,
    check_scene,
    check_size,
    check_supersample,
)


def render_cube(
    scene: Scene,
    center: Float[ArrayLike, " 3"],
    size: int,
    *,
    near: float = 0.01,
    far: float = 100.0,
    supersample: int = 1,
    background=0.0,
    **kw,
) -> CubeMap:
    """Six 90-degree views of the scene from ``center`` as a :class:`CubeMap` (GL faces) of
    ``size`` x ``size`` texels, world-aligned (its ``sample(d)`` returns what a ray from
    ``center`` in direction ``d`` sees).  ``supersample`` and ``background`` as in
    :func:`~fresnelfit.render.render` (a background map is looked up along each sample's ray
    from ``center``); shaders see ``view`` pointing toward ``center``."""
    check_scene(scene)
    c = check_center(center)
    check_near_far(near, far)
    size = check_size(size)
    proj = np.asarray(_camera.perspective(np.pi / 2, 1.0, near, far), np.float64)
    cams = [
        _camera.Camera(
            jnp.asarray(_camera.cube_face_view(k, c), jnp.float32), jnp.asarray(proj, jnp.float32)
        )
        for k in range(6)
    ]
    fine = size * check_supersample(supersample)
    clips = [cam.project(scene.mesh.vertices) for cam in cams]
    kw = shared_capacities(clips, scene.mesh.faces, (fine, fine), kw)
    faces = [
        render(scene, cam, (size, size), supersample=supersample, background=background, **kw)
        for cam in cams
    ]
    return CubeMap(jnp.stack(faces))


def _paraboloid_clip(vertices, center, half: int, near, far):
    """The lecture's per-vertex paraboloid transform (map frame = world axes at ``center``):
    clip coordinates ``[V, 4]`` (``w = 1``) and the rim clip distance ``[V]``."""
    p = vertices - jnp.asarray(center, vertices.dtype)
    length = jnp.linalg.norm(p, axis=-1)
    d = p / jnp.where(length > 0, length, 1.0)[..., None]
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    sign = 1.0 if half == 0 else -1.0  # front z >= 0: s = 1/2 - x / (2 (1 + z)); back mirrored
    denom = 1 + sign * z
    safe = jnp.where(denom > 0, denom, 1.0)
    xn, yn, rim = -sign * x / safe, sign * y / safe, sign * z
    depth = (length - near) / (far - near)
    clip = jnp.stack([xn, yn, 2 * depth - 1, jnp.ones_like(xn)], -1)
    return clip, rim


def _paraboloid_rays(n: int) -> jax.Array:
    """``[2, n, n, 3]`` world directions of a world-aligned dual paraboloid's texel centres
    (the map's own inverse lookup, continued outside the disk)."""
    zeros = jnp.zeros((n, n, 1), jnp.float32)
    return DualParaboloid(zeros, zeros).texel_directions()


def render_dual_paraboloid(
    scene: Scene,
    center: Float[ArrayLike, " 3"],
    size: int,
    *,
    near: float = 0.01,
    far: float = 100.0,
    supersample: int = 1,
    background=0.0,
    **kw,
) -> DualParaboloid:
    """The scene seen from ``center`` as a world-aligned :class:`DualParaboloid` of two
    ``size`` x ``size`` halves, by the lecture's per-vertex paraboloid transform (package
    docstring; tessellate the scene finely).  ``supersample`` and ``background`` as in
    :func:`~fresnelfit.render.render` (a background map is looked up along each sample's
    direction, the map's own ``texel_directions``); shaders see ``view`` pointing toward
    ``center``."""
    check_scene(scene)
    c = check_center(center)
    check_near_far(near, far)
    n = check_size(size)
    k = check_supersample(supersample)
    fine = check_size(k * n, "size x supersample")
    bg = as_background(background)
    rays = _paraboloid_rays(fine)
    parts = [_paraboloid_clip(scene.mesh.vertices, c, half, near, far) for half in (0, 1)]
    clips, rims = [p[0] for p in parts], [p[1] for p in parts]
    kw = shared_capacities(clips, scene.mesh.faces, (fine, fine), kw, rims)
    centre = jnp.asarray(c, jnp.float32)
    halves = []
    for half, clip, rim in zip((0, 1), clips, rims, strict=True):
        fragments = raster.rasterize(clip, scene.mesh.faces, (fine, fine), clip_distance=rim, **kw)
        halves.append(image_program(scene, fragments, centre, rays[half], bg, k, False))
    return DualParaboloid(halves[0], halves[1])
