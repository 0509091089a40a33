"""Hemispherical environment maps (azimuthal equidistant projection of the upper hemisphere)."""

from __future__ import annotations

import math
from typing import ClassVar

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._numerics import safe_sqrt
from . import _solid_angle
from ._base import AbstractEnvMap, TexCoords, _as_rotation, _as_square_image

__all__ = ["Hemisphere"]


class Hemisphere(AbstractEnvMap):
    r"""The upper hemisphere (``y >= 0`` of the map frame) in a square image, equidistant.

    The image shows the hemisphere seen from above (from +Y): the disk coordinates
    ``(X, Z) = (2 s - 1, 2 t - 1)`` point along +X (columns) and +Z (rows), and the distance
    from the centre is proportional to the zenith angle: ``rho = theta / (pi / 2)``, so the
    zenith is the centre and the horizon the inscribed circle.  A direction ``(x, y, z)`` with
    zenith angle ``theta = atan2(sqrt(x^2 + z^2), y)`` maps to
    ``(X, Z) = (2 / pi) (theta / sin theta) (x, z)``.

    **Below the horizon** (``y < 0``) a lookup returns the value at the horizon in the same
    azimuth (the direction is clamped to ``y = 0``; straight down uses azimuth +X), like
    clamp-to-edge.  Texels outside the disk hold the field continued below the horizon
    (``theta`` up to ``pi / sqrt(2)`` in the corners) so that bilinear filtering at the rim is
    correct; they have zero solid angle, and the solid angles sum to 2 pi.

    **Arguments:** ``image`` ``[N, N, C]``; ``rotation`` (keyword) map-to-world.
    """

    levels: tuple[Float[Array, "1 N N C"], ...]
    rotation: Float[Array, "3 3"]
    kind: ClassVar[str] = "hemisphere"

    def __init__(self, image: Float[ArrayLike, "N N C"], *, rotation=None):
        self.levels = (_as_square_image(image, "image")[None],)
        self.rotation = _as_rotation(rotation)

    @property
    def image(self) -> Float[Array, "N N C"]:
        return self.levels[0][0]

    @staticmethod
    def _to_texcoords(d):
        x, y, z = d[..., 0], d[..., 1], d[..., 2]
        horiz = safe_sqrt(x * x + z * z)
        theta = jnp.arctan2(horiz, y)
        # Above the horizon: (2/pi) (theta / sin theta) (x, z), smooth at the zenith.
        scale = (2 / math.pi) / jnp.sinc(jnp.minimum(theta, math.pi / 2) / math.pi)
        # Below: the horizon point of the same azimuth (+X straight down).
        ok = horiz > 0
        inv_h = 1 / jnp.where(ok, horiz, 1)
        below = y < 0
        dx = jnp.where(below, jnp.where(ok, x * inv_h, 1.0), scale * x)
        dz = jnp.where(below, jnp.where(ok, z * inv_h, 0.0), scale * z)
        return TexCoords((dx + 1) / 2, (dz + 1) / 2, jnp.zeros(x.shape, jnp.int32))

    @staticmethod
    def _from_texcoords(s, t, layer):
        x, z = 2 * s - 1, 2 * t - 1
        rho = safe_sqrt(x * x + z * z)
        theta = 0.5 * math.pi * rho
        k = 0.5 * math.pi * jnp.sinc(theta / math.pi)  # sin(theta) / rho
        return jnp.stack([k * x, jnp.cos(theta), k * z], axis=-1)

    @classmethod
    def _solid_angles(cls, height, width) -> np.ndarray:
        return _solid_angle.disk(height, "equidistant")[None]

    @classmethod
    def _level_shape(cls, height, width, level):
        n = max(1, height >> level)
        return n, n
