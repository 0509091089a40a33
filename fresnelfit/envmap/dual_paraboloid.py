"""Dual-paraboloid environment maps, in the lecture's matrix formulation."""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._validate import check_directions
from . import _solid_angle
from ._base import AbstractEnvMap, TexCoords, _as_image, _as_rotation

__all__ = ["DualParaboloid", "paraboloid_matrices"]


def paraboloid_matrices(d) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""The lecture's ``(A, P, S)`` for view direction ``d`` = (0, 0, 1) (front) or (0, 0, -1).

    ``d`` must be a unit 3-vector (``ValueError`` otherwise); the maps use the two above.

    ``(s, t, 1, 1)^T = A P S M_n^T r^T`` after the homogeneous divide, for the world direction
    ``r`` (as ``(r, 1)``) toward the environment and ``M_n`` the map's rotation:

    ``A = [[1/2, 0, 0, 1/2], [0, 1/2, 0, 1/2], [0, 0, 1, 0], [0, 0, 0, 1]]``,
    ``P = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 0]]`` and
    ``S = [[-1, 0, 0, dx], [0, -1, 0, dy], [0, 0, 1, dz], [0, 0, 0, 1]]``.
    """
    check_directions(d, "d", unit_tol=1e-6)
    d = np.asarray(d, dtype=np.float64)
    if d.shape != (3,):
        raise ValueError(f"d must be one 3-vector; got shape {d.shape}")
    a = np.array([[0.5, 0, 0, 0.5], [0, 0.5, 0, 0.5], [0, 0, 1, 0], [0, 0, 0, 1]])
    p = np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 0]])
    s = np.array([[-1.0, 0, 0, d[0]], [0, -1, 0, d[1]], [0, 0, 1, d[2]], [0, 0, 0, 1]])
    return a, p, s


# A P S for the front (layer 0, d = +z) and back (layer 1, d = -z) maps.
_APS = np.stack([np.linalg.multi_dot(paraboloid_matrices(d)) for d in ((0, 0, 1), (0, 0, -1))])


class DualParaboloid(AbstractEnvMap):
    r"""Two ``N x N`` paraboloid maps: ``front`` (directions with z >= 0) and ``back`` (z <= 0).

    The lookup is the lecture's ``(s, t, 1, 1)^T = A P S M_n^T r^T`` (see
    :func:`paraboloid_matrices`), which multiplies out to
    ``s = 1/2 - x / (2 (1 + z))``, ``t = 1/2 - y / (2 (1 + z))`` on the front map and
    ``s = 1/2 + x / (2 (1 - z))``, ``t = 1/2 + y / (2 (1 - z))`` on the back map, where
    ``(x, y, z) = M_n^T r`` and ``M_n`` is the map's ``rotation``.  The two halves meet on the
    rim ``z = 0`` mirrored (``s -> 1 - s``, ``t -> 1 - t``).  Each half covers the unit disk of
    ``(2 s - 1, 2 t - 1)``; texels outside it hold the field continued past the rim (the
    paraboloid's formula extends to the other hemisphere), so bilinear filtering at the rim is
    correct.  Such texels have zero solid angle.

    **Arguments:** ``front``, ``back`` ``[N, N, C]``; ``rotation`` (keyword) map-to-world.
    """

    levels: tuple[Float[Array, "2 N N C"], ...]
    rotation: Float[Array, "3 3"]
    kind: ClassVar[str] = "dual_paraboloid"

    def __init__(
        self,
        front: Float[ArrayLike, "N N C"],
        back: Float[ArrayLike, "N N C"],
        *,
        rotation=None,
    ):
        f, b = _as_image(front, "front", 3), _as_image(back, "back", 3)
        if f.shape != b.shape or f.shape[0] != f.shape[1]:
            raise ValueError(
                "front and back must be square images of the same shape [N, N, C]; got "
                f"{tuple(f.shape)} and {tuple(b.shape)}"
            )
        self.levels = (jnp.stack([f, b]),)
        self.rotation = _as_rotation(rotation)

    @property
    def front(self) -> Float[Array, "N N C"]:
        return self.levels[0][0]

    @property
    def back(self) -> Float[Array, "N N C"]:
        return self.levels[0][1]

    @staticmethod
    def _to_texcoords(d):
        back = d[..., 2] < 0
        h = jnp.concatenate([d, jnp.ones_like(d[..., :1])], axis=-1)
        # Both halves' A P S (r, 1)^T with constant matrices, then the right one per direction.
        q = jnp.where(
            back[..., None],
            h @ jnp.asarray(_APS[1].T, d.dtype),
            h @ jnp.asarray(_APS[0].T, d.dtype),
        )
        # q[3] = z + 1 >= 1 (front) or z - 1 <= -1 (back): never near zero.
        inv_w = 1 / q[..., 3]
        return TexCoords(q[..., 0] * inv_w, q[..., 1] * inv_w, back.astype(jnp.int32))

    @staticmethod
    def _from_texcoords(s, t, layer):
        sign = jnp.where(layer == 0, 1.0, -1.0)  # front: x = 1 - 2 s; back: x = 2 s - 1
        x, y = sign * (1 - 2 * s), sign * (1 - 2 * t)
        r2 = x * x + y * y
        z = jnp.where(layer == 0, 1.0, -1.0) * (1 - r2)
        return jnp.stack([2 * x, 2 * y, z], axis=-1) / (1 + r2)[..., None]

    @classmethod
    def _solid_angles(cls, height, width) -> np.ndarray:
        return np.broadcast_to(_solid_angle.disk(height, "paraboloid"), (2, height, width)).copy()

    @classmethod
    def _level_shape(cls, height, width, level):
        n = max(1, height >> level)
        return n, n
