"""Cylindrical (latitude-longitude, equirectangular) environment maps."""

from __future__ import annotations

import math
from typing import ClassVar

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._numerics import safe_sqrt
from . import _solid_angle
from ._base import AbstractEnvMap, TexCoords, _as_image, _as_rotation

__all__ = ["LatLong"]


class LatLong(AbstractEnvMap):
    r"""The whole sphere on a ``[H, W, C]`` image by longitude and latitude.

    For a map-frame direction ``(x, y, z)``: ``s = u = atan2(x, -z) / (2 pi)`` wrapped to
    [0, 1) and ``t = v = acos(y) / pi``, so row 0 is at +Y (the zenith), ``u = 0`` is -Z,
    ``u = 1/4`` is +X, ``u = 1/2`` (the centre column) is +Z and ``u = 3/4`` is -X: the azimuth
    convention Mitsuba 3 and OpenEXR share.  Texel centres sit at half-texel offsets
    (``u = (j + 1/2) / W``, ``v = (i + 1/2) / H``), as in most HDRIs; ``u`` wraps and ``v``
    clamps (no filtering across the poles).

    **Arguments:** ``image`` ``[H, W, C]`` (any real dtype, stored as float32, channels last);
    ``rotation`` (keyword) a 3x3 map-to-world rotation, identity by default.
    """

    levels: tuple[Float[Array, "1 H W C"], ...]
    rotation: Float[Array, "3 3"]
    wrap_s: ClassVar[str] = "repeat"
    kind: ClassVar[str] = "latlong"

    def __init__(self, image: Float[ArrayLike, "H W C"], *, rotation=None):
        self.levels = (_as_image(image, "image", 3)[None],)
        self.rotation = _as_rotation(rotation)

    @property
    def image(self) -> Float[Array, "H W C"]:
        return self.levels[0][0]

    @staticmethod
    def _to_texcoords(d):
        x, y, z = d[..., 0], d[..., 1], d[..., 2]
        # At the poles atan2(x, -z) is 0/0 with a NaN gradient: sanitise its inputs first.
        pole = (x == 0) & (z == 0)
        phi = jnp.arctan2(jnp.where(pole, 0.0, x), jnp.where(pole, -1.0, -z))
        u = jnp.mod(phi / (2 * math.pi), 1.0)
        v = jnp.arctan2(safe_sqrt(x * x + z * z), y) / math.pi
        return TexCoords(u, v, jnp.zeros(u.shape, jnp.int32))

    @staticmethod
    def _from_texcoords(s, t, layer):
        phi, theta = 2 * math.pi * s, math.pi * t
        st = jnp.sin(theta)
        return jnp.stack([st * jnp.sin(phi), jnp.cos(theta), -st * jnp.cos(phi)], axis=-1)

    @classmethod
    def _solid_angles(cls, height, width) -> np.ndarray:
        return _solid_angle.latlong(height, width)[None]

    @classmethod
    def _level_shape(cls, height, width, level):
        return max(1, height >> level), max(1, width >> level)
