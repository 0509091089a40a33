"""The abstract environment map: storage, frames, texel grids, sampling and mip chains.

A concrete map defines only its parameterization: direction -> (layer, s, t) and back, its wrap
mode, and its exact texel solid angles.  Everything else lives here and is shared.
"""

from __future__ import annotations

import abc
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from .. import _programs
from .._numerics import safe_normalize
from .._validate import check_directions, check_finite_array, check_range, is_traced
from . import _sampling

__all__ = ["AbstractEnvMap", "TexCoords"]

_FILTERS = ("linear", "nearest")


class TexCoords(NamedTuple):
    """Texture coordinates of directions: ``s``, ``t`` in [0, 1] and the ``layer`` index."""

    s: Float[Array, "*batch"]
    t: Float[Array, "*batch"]
    layer: Int[Array, "*batch"]


class gridclassmethod:
    """A classmethod whose ``convention`` keyword is the instance's when called on a map.

    ``cls._solid_angles(h, w)`` gives the class's default texel grid (or the one passed as
    ``convention=``); ``m._solid_angles(h, w)`` on a map gives that map's grid (e.g. a
    ``LatLong`` in Mitsuba's convention).  Used for the grid-dependent classmethods.
    """

    def __init__(self, fn):
        self.__func__ = fn
        self.__doc__ = fn.__doc__
        self.__name__ = fn.__name__

    def __get__(self, obj, cls=None):
        cls = type(obj) if cls is None else cls
        fn = self.__func__
        if obj is None:
            return fn.__get__(cls, type(cls))

        def bound(*args, **kwargs):
            kwargs.setdefault("convention", obj.convention)
            return fn(cls, *args, **kwargs)

        return bound


def _as_rotation(rotation) -> jax.Array:
    if rotation is None:
        return jnp.eye(3, dtype=jnp.float32)
    r = jnp.asarray(rotation, dtype=jnp.float32)
    if r.shape != (3, 3):
        raise ValueError(f"rotation must be a 3x3 matrix; got shape {r.shape}")
    if not is_traced(rotation):
        m = np.asarray(rotation, dtype=np.float64)
        if not np.all(np.isfinite(m)):
            raise ValueError("rotation must be finite")
        err = np.max(np.abs(m @ m.T - np.eye(3)))
        if err > 1e-4 or np.linalg.det(m) < 0:
            raise ValueError(
                "rotation must be a proper rotation matrix (orthonormal, determinant +1); "
                f"got |R R^T - I| = {err:.2g}, det = {np.linalg.det(m):.3g}"
            )
    return r


def _as_image(x, name: str, ndim: int) -> jax.Array:
    if not hasattr(x, "shape"):
        x = np.asarray(x)
    if len(x.shape) != ndim:
        raise ValueError(
            f"{name} must have {ndim} dimensions ({'[6, N, N, C]' if ndim == 4 else '[H, W, C]'},"
            f" channels last); got shape {tuple(x.shape)}"
        )
    dt = np.dtype(x.dtype)
    if not (np.issubdtype(dt, np.floating) or np.issubdtype(dt, np.integer)):
        raise TypeError(f"{name} must hold real numbers; got dtype {dt}")
    if min(x.shape) < 1:
        raise ValueError(f"{name} must not be empty; got shape {tuple(x.shape)}")
    check_finite_array(
        x, f"{name} must hold finite radiance (for files, read_envmap(..., nonfinite='clean'))"
    )
    return jnp.asarray(x, dtype=jnp.float32)


def _rows_times(d: jax.Array, m: jax.Array) -> jax.Array:
    """``d @ m`` for directions ``d[..., 3]`` and a 3x3 ``m``, as elementwise multiply-adds.

    XLA on the CPU runs a ``[N, 3] @ [3, 3]`` product as a separate, unfused kernel; written out
    it fuses with the lookup around it (25-45% faster lookups, measured in benchmarks/).
    """
    return d[..., 0:1] * m[0] + d[..., 1:2] * m[1] + d[..., 2:3] * m[2]


def _as_square_image(x, name: str) -> jax.Array:
    img = _as_image(x, name, 3)
    if img.shape[0] != img.shape[1]:
        raise ValueError(f"{name} must be square [N, N, C]; got {tuple(img.shape)}")
    return img


class AbstractEnvMap(eqx.Module):
    """An environment map: radiance as a function of direction, stored as images.

    **Fields:** ``levels``, a tuple of mip levels, each ``[L, H, W, C]`` float32 (level 0 at full
    resolution; ``L`` layers: 1, or 6 cube faces, or 2 paraboloid halves); ``rotation``, a 3x3
    rotation from the map's own frame to the world (identity for a world-aligned map): a world
    direction ``d`` is looked up at ``rotation.T @ d`` in the map frame.

    All directions passed in or returned are world-space, ``[..., 3]`` with any batch shape, and
    need not be normalized.  Every method is pure and works under ``jit``, ``vmap`` and
    ``grad`` (differentiable in the texel values and in the directions; the choice of texel is
    piecewise constant).
    """

    levels: eqx.AbstractVar[tuple[Float[Array, "L H W C"], ...]]
    rotation: eqx.AbstractVar[Float[Array, "3 3"]]

    #: How ``s`` wraps: "repeat" (lat-long longitude) or "clamp" (GL_CLAMP_TO_EDGE).
    wrap_s: ClassVar[str] = "clamp"
    #: Texels of border on each side of each level (1 for cube maps: the seamless border).
    border: ClassVar[int] = 0
    #: Name used by :func:`fresnelfit.envmap.resample`, the file layouts and the CLI.
    kind: ClassVar[str]

    # ---- the parameterization (map frame) ------------------------------------------------

    @staticmethod
    @abc.abstractmethod
    def _to_texcoords(d: Float[Array, "*b 3"]) -> TexCoords:
        """Unit map-frame directions -> texture coordinates."""

    @staticmethod
    @abc.abstractmethod
    def _from_texcoords(s, t, layer) -> Float[Array, "*b 3"]:
        """Texture coordinates -> unit map-frame directions (extended outside the domain)."""

    @classmethod
    @abc.abstractmethod
    def _solid_angles(cls, height: int, width: int) -> np.ndarray:
        """Exact texel solid angles ``[L, H, W]`` (float64) at a resolution."""

    @classmethod
    @abc.abstractmethod
    def _level_shape(cls, height: int, width: int, level: int) -> tuple[int, int]:
        """The ``(H, W)`` of mip ``level`` below a level-0 size."""

    # ---- shape information ---------------------------------------------------------------

    @property
    def num_levels(self) -> int:
        return len(self.levels)

    @property
    def num_layers(self) -> int:
        return self.levels[0].shape[0]

    @property
    def channels(self) -> int:
        return self.levels[0].shape[-1]

    @property
    def resolution(self) -> tuple[int, int]:
        """``(H, W)`` of level 0."""
        return tuple(self.levels[0].shape[1:3])

    # ---- frames --------------------------------------------------------------------------

    @staticmethod
    def _check_directions(directions) -> jax.Array:
        check_directions(directions)
        return jnp.asarray(directions, dtype=jnp.float32)

    def _to_map(self, directions) -> jax.Array:
        return safe_normalize(_rows_times(self._check_directions(directions), self.rotation))

    def rotate(self, rotation: Float[ArrayLike, "3 3"]):
        """The same map turned by ``rotation`` (applied after the map's current rotation)."""
        r = _as_rotation(rotation)
        return eqx.tree_at(lambda m: m.rotation, self, r @ self.rotation)

    def to_texcoords(self, directions: Float[ArrayLike, "*batch 3"]) -> TexCoords:
        """Texture coordinates ``(s, t, layer)`` of world directions."""
        return self._to_texcoords(self._to_map(directions))

    def from_texcoords(self, s, t, layer=None) -> Float[Array, "*batch 3"]:
        """Unit world directions at texture coordinates (``layer`` defaults to 0)."""
        for name, x in (("s", s), ("t", t)):
            check_range(x, name, meaning="a texture coordinate")  # finite (any value extends)
        s = jnp.asarray(s, dtype=jnp.float32)
        t = jnp.asarray(t, dtype=jnp.float32)
        if layer is None:
            layer = jnp.zeros(jnp.broadcast_shapes(s.shape, t.shape), jnp.int32)
        elif not is_traced(layer):
            arr = np.asarray(layer)
            if not np.issubdtype(arr.dtype, np.integer) or np.any(
                (arr < 0) | (arr >= self.num_layers)
            ):
                raise ValueError(
                    f"layer must hold integers in [0, {self.num_layers - 1}]; got {layer!r}"
                )
        layer = jnp.asarray(layer, dtype=jnp.int32)
        s, t, layer = jnp.broadcast_arrays(s, t, layer)
        return _rows_times(self._from_texcoords(s, t, layer), self.rotation.T)

    def _grid(self, level: int, supersample: int = 1):
        """Texel-centre (``k = 1``) or stratified ``k x k`` sub-texel coordinates of a level.

        Returns ``(s, t, layer)``, each ``[L, H k, W k]``.
        """
        h, w = self.levels[level].shape[1:3]
        k, n = supersample, self.num_layers
        t = (jnp.arange(h * k, dtype=jnp.float32) + 0.5) / (h * k)
        s = (jnp.arange(w * k, dtype=jnp.float32) + 0.5) / (w * k)
        shape = (n, h * k, w * k)
        return (
            jnp.broadcast_to(s[None, None, :], shape),
            jnp.broadcast_to(t[None, :, None], shape),
            jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32)[:, None, None], shape),
        )

    def texel_directions(self, level: int = 0) -> Float[Array, "L H W 3"]:
        """World directions of the texel centres of a level (extended outside disk domains)."""
        self._check_level(level)
        s, t, layer = self._grid(level)
        return self.from_texcoords(s, t, layer)

    def solid_angles(self, level: int = 0) -> Float[Array, "L H W"]:
        """Exact solid angle of every texel of a level, in steradians (0 outside the domain).

        Each is the integral of the parameterization's solid-angle density over the texel's
        footprint (not the density at its centre); they sum to 4 pi (2 pi for a hemisphere).
        """
        self._check_level(level)
        h, w = self.levels[level].shape[1:3]
        return jnp.asarray(self._solid_angles(h, w), dtype=jnp.float32)

    def _check_level(self, level) -> None:
        if not isinstance(level, int | np.integer) or not 0 <= level < self.num_levels:
            raise ValueError(
                f"level must be an integer in [0, {self.num_levels - 1}]; got {level!r}"
            )

    # ---- sampling ------------------------------------------------------------------------

    def _padded(self, level: int) -> jax.Array:
        tex = self.levels[level]
        return _sampling.pad_cube(tex) if self.border else tex

    def _sample_level(self, level: int, tc: TexCoords, filt: str) -> jax.Array:
        fn = _sampling.bilinear if filt == "linear" else _sampling.nearest
        h, w = self.levels[level].shape[1:3]
        return fn(self._padded(level), tc.layer, tc.s, tc.t, size=(h, w), wrap_s=self.wrap_s)

    def sample(
        self,
        directions: Float[ArrayLike, "*batch 3"],
        lod: Float[ArrayLike, "*#batch"] | None = None,
        filter: str = "linear",
    ) -> Float[Array, "*batch C"]:
        """Radiance in world ``directions``: ``[..., 3] -> [..., C]``.

        ``filter`` is ``"linear"`` (bilinear, GL_LINEAR; default) or ``"nearest"``
        (GL_NEAREST) within a level.  With ``lod`` (a level of detail, scalar or per
        direction; needs :meth:`with_mipmaps`), the two levels around ``lod`` are each
        filtered and blended linearly (trilinear filtering, GL_LINEAR_MIPMAP_LINEAR), which is
        differentiable in ``lod``; ``lod`` is clamped to ``[0, num_levels - 1]`` (as GL clamps
        to the base and maximum levels).  A concrete NaN or infinite ``lod`` raises
        ``ValueError``; under ``jit`` a NaN ``lod`` gives NaN.
        """
        if filter not in _FILTERS:
            raise ValueError(f"filter must be one of {_FILTERS}; got {filter!r}")
        d = self._check_directions(directions)
        if lod is not None:
            check_range(lod, "lod", meaning="a level of detail")
            if self.num_levels == 1 and not is_traced(lod):
                if np.any(np.asarray(lod) > 0):
                    raise ValueError("lod > 0 needs a mip chain: call with_mipmaps() first")
            lod = jnp.asarray(lod, dtype=jnp.float32)
        # Checked above on concrete values; compiled once per shape below (also when called
        # eagerly, e.g. from a notebook).
        return _sample(self, d, lod, filter)

    # ---- mip chains ----------------------------------------------------------------------

    def with_mipmaps(self, *, weighting: str = "solid_angle", max_levels: int | None = None):
        """This map with a full mip chain (down to a 1-texel-high level).

        Each level averages the texels of the level above that its footprint covers.
        ``weighting="solid_angle"`` (default) weights them by their exact solid angles, so each
        level has the same radiance integral as level 0 (for sizes that halve evenly; to
        rounding); ``"box"`` averages uniformly, preserving the plain mean of the texels instead
        (this is ``glGenerateMipmap``'s 2x2 box for sizes that halve evenly; for odd sizes
        fresnelfit averages the exact footprint, where GL implementations differ).
        """
        if weighting not in ("solid_angle", "box"):
            raise ValueError(f"weighting must be 'solid_angle' or 'box'; got {weighting!r}")
        if max_levels is not None and (not isinstance(max_levels, int) or max_levels < 1):
            raise ValueError(f"max_levels must be a positive integer; got {max_levels!r}")
        h, w = self.resolution
        levels = [self.levels[0]]
        while max_levels is None or len(levels) < max_levels:
            shape = self._level_shape(h, w, len(levels))
            prev = levels[-1]
            if shape == tuple(prev.shape[1:3]):
                break
            weights = None
            if weighting == "solid_angle":
                weights = jnp.asarray(self._solid_angles(*prev.shape[1:3]), jnp.float32)
            levels.append(self._downsample(prev, weights, shape))
        return eqx.tree_at(lambda m: m.levels, self, tuple(levels))

    def _downsample(self, prev: jax.Array, weights, shape: tuple[int, int]) -> jax.Array:
        """One mip step: ``prev`` averaged onto a level of ``shape`` (texel-centred grids)."""
        return _sampling.downsample(prev, weights, shape=shape)

    def mean_radiance(self, level: int = 0) -> Float[Array, " C"]:
        """The solid-angle-weighted mean over the map's domain: ``int L dw / int dw``."""
        omega = self.solid_angles(level)
        return jnp.einsum("lhw,lhwc->c", omega, self.levels[level]) / jnp.sum(omega)


@_programs.jit
def _sample(m: AbstractEnvMap, d: jax.Array, lod, filt: str) -> jax.Array:
    tc = m._to_texcoords(safe_normalize(_rows_times(d, m.rotation)))
    if lod is None:
        return m._sample_level(0, tc, filt)
    lod = jnp.clip(lod, 0, m.num_levels - 1)[..., None]
    out = 0.0
    for level in range(m.num_levels):
        weight = jnp.maximum(0.0, 1.0 - jnp.abs(lod - level))
        out = out + weight * m._sample_level(level, tc, filt)
    return out
