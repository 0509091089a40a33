"""Cube maps with OpenGL's face conventions and seamless filtering."""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from . import _solid_angle
from ._base import AbstractEnvMap, TexCoords, _as_image, _as_rotation
from ._sampling import CUBE_MA, CUBE_SC, CUBE_TC

__all__ = ["FACE_NAMES", "CubeMap"]

#: Face names in GL order (GL_TEXTURE_CUBE_MAP_POSITIVE_X + i).
FACE_NAMES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")


class CubeMap(AbstractEnvMap):
    r"""Six ``N x N`` faces in GL order +X, -X, +Y, -Y, +Z, -Z.

    A direction's face is the axis of its largest-magnitude component (exact ties: z, then y,
    as Mesa's llvmpipe), and
    within the face ``(sc, tc, ma)`` follow the OpenGL specification's table (+X: -z, -y, x;
    -X: +z, -y, x; +Y: +x, +z, y; -Y: +x, -z, y; +Z: +x, -y, z; -Z: -x, -y, z), with
    ``s = (sc / |ma| + 1) / 2`` and ``t = (tc / |ma| + 1) / 2``.  Texel ``(row i, column j)`` of
    ``faces[k]`` has its centre at ``t = (i + 1/2) / N``, ``s = (j + 1/2) / N``, so ``faces[k]``
    uploads to a GL cube face with no flip.  Bilinear filtering is seamless across face edges
    and corners, as with GL_TEXTURE_CUBE_MAP_SEAMLESS (at a cube corner, where a 2x2 footprint
    has only three texels, the fourth is their average).

    **Arguments:** ``faces`` ``[6, N, N, C]``; ``rotation`` (keyword) map-to-world, identity by
    default.
    """

    levels: tuple[Float[Array, "6 N N C"], ...]
    rotation: Float[Array, "3 3"]
    border: ClassVar[int] = 1
    kind: ClassVar[str] = "cube"

    def __init__(self, faces: Float[ArrayLike, "6 N N C"], *, rotation=None):
        f = _as_image(faces, "faces", 4)
        if f.shape[0] != 6 or f.shape[1] != f.shape[2]:
            raise ValueError(f"faces must have shape [6, N, N, C]; got {tuple(f.shape)}")
        self.levels = (f,)
        self.rotation = _as_rotation(rotation)

    @property
    def faces(self) -> Float[Array, "6 N N C"]:
        return self.levels[0]

    @staticmethod
    def _to_texcoords(d):
        # The GL table as arithmetic selects (no gathers: this is the hot path of every
        # lookup).  Face by largest |component|, ties z then y (cube_face_select's order).
        x, y, z = d[..., 0], d[..., 1], d[..., 2]
        ax, ay, az = jnp.abs(x), jnp.abs(y), jnp.abs(z)
        is_z = (az >= ax) & (az >= ay)
        is_y = ~is_z & (ay >= ax)
        is_x = ~is_z & ~is_y
        ma = jnp.where(is_x, ax, jnp.where(is_y, ay, az))
        neg = jnp.where(is_x, x < 0, jnp.where(is_y, y < 0, z < 0))
        face = jnp.where(is_x, 0, jnp.where(is_y, 2, 4)).astype(jnp.int32) + neg
        sc = jnp.where(is_x, jnp.where(neg, z, -z), jnp.where(is_y | ~neg, x, -x))
        tc = jnp.where(is_y, jnp.where(neg, -z, z), -y)
        half_inv = 0.5 / jnp.where(ma > 0, ma, 1)
        return TexCoords(sc * half_inv + 0.5, tc * half_inv + 0.5, face)

    @staticmethod
    def _from_texcoords(s, t, layer):
        ma, sc, tc = (jnp.asarray(b, jnp.float32)[layer] for b in (CUBE_MA, CUBE_SC, CUBE_TC))
        d = ma + (2 * s - 1)[..., None] * sc + (2 * t - 1)[..., None] * tc
        return d / jnp.linalg.norm(d, axis=-1, keepdims=True)

    @classmethod
    def _solid_angles(cls, height, width) -> np.ndarray:
        return np.broadcast_to(_solid_angle.cube_face(height), (6, height, width)).copy()

    @classmethod
    def _level_shape(cls, height, width, level):
        n = max(1, height >> level)
        return n, n
