"""Sphere maps (OpenGL's GL_SPHERE_MAP)."""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._numerics import safe_sqrt
from . import _solid_angle
from ._base import AbstractEnvMap, TexCoords, _as_rotation, _as_square_image

__all__ = ["SphereMap"]


class SphereMap(AbstractEnvMap):
    r"""The environment as reflected in a mirror ball seen from far along +Z: GL_SPHERE_MAP.

    For a direction ``r`` in the map's eye frame (the viewer looks down -Z):
    ``m = 2 sqrt(rx^2 + ry^2 + (rz + 1)^2)``, ``s = rx / m + 1/2``, ``t = ry / m + 1/2``.
    ``r = +Z`` maps to the centre and ``r = -Z`` to the whole rim (a singular point; its
    lookup uses the rim point at ``s = 1, t = 1/2``).  The map is equal-area: every texel's
    solid angle is 4 times its area in the unit disk of ``(2 s - 1, 2 t - 1)``.  Texels outside
    the disk hold the rim value (radiance from -Z).

    **Arguments:** ``image`` ``[N, N, C]``; ``rotation`` (keyword) eye-frame-to-world.
    """

    levels: tuple[Float[Array, "1 N N C"], ...]
    rotation: Float[Array, "3 3"]
    kind: ClassVar[str] = "sphere"

    def __init__(self, image: Float[ArrayLike, "N N C"], *, rotation=None):
        self.levels = (_as_square_image(image, "image")[None],)
        self.rotation = _as_rotation(rotation)

    @property
    def image(self) -> Float[Array, "N N C"]:
        return self.levels[0][0]

    @staticmethod
    def _to_texcoords(d):
        x, y, z = d[..., 0], d[..., 1], d[..., 2]
        m2 = x * x + y * y + (z + 1) ** 2
        ok = m2 > 1e-12
        inv_m = 0.5 / jnp.sqrt(jnp.where(ok, m2, 1))
        s = jnp.where(ok, x * inv_m + 0.5, 1.0)
        t = jnp.where(ok, y * inv_m + 0.5, 0.5)
        return TexCoords(s, t, jnp.zeros(s.shape, jnp.int32))

    @staticmethod
    def _from_texcoords(s, t, layer):
        x, y = 2 * s - 1, 2 * t - 1
        r2 = x * x + y * y
        outside = r2 > 1
        k = jnp.where(outside, 1 / jnp.sqrt(jnp.where(outside, r2, 1)), 1.0)
        x, y = x * k, y * k
        # The mirror ball's normal is (x, y, nz); outside the disk exactly the rim (nz = 0,
        # direction -Z), not whatever rounding leaves of 1 - (x^2 + y^2) there.
        nz = jnp.where(outside, 0.0, safe_sqrt(1 - (x * x + y * y)))
        return jnp.stack([2 * nz * x, 2 * nz * y, 2 * nz * nz - 1], axis=-1)

    @classmethod
    def _solid_angles(cls, height, width) -> np.ndarray:
        return _solid_angle.disk(height, "sphere")[None]

    @classmethod
    def _level_shape(cls, height, width, level):
        n = max(1, height >> level)
        return n, n
