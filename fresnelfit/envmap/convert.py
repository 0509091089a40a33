"""Building maps from radiance functions, and converting between parameterizations."""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp

from ._base import AbstractEnvMap
from .cube import CubeMap
from .dual_paraboloid import DualParaboloid
from .hemisphere import Hemisphere
from .latlong import LatLong
from .sphere import SphereMap

__all__ = ["KINDS", "from_function", "map_class", "resample"]

#: Map classes by kind name.
KINDS: dict[str, type[AbstractEnvMap]] = {
    cls.kind: cls for cls in (LatLong, CubeMap, DualParaboloid, SphereMap, Hemisphere)
}


def map_class(kind) -> type[AbstractEnvMap]:
    """The map class for ``kind``: a class, an instance, or a name in :data:`KINDS`."""
    if isinstance(kind, type) and issubclass(kind, AbstractEnvMap) and kind in KINDS.values():
        return kind
    if isinstance(kind, AbstractEnvMap):
        return type(kind)
    if isinstance(kind, str) and kind in KINDS:
        return KINDS[kind]
    raise ValueError(f"kind must be one of {sorted(KINDS)} or a map class; got {kind!r}")


def _shape(cls, resolution) -> tuple[int, int]:
    """``(H, W)`` of a layer: an int N (lat-long: N x 2N) or, for lat-long, ``(H, W)``."""
    if isinstance(resolution, int) and not isinstance(resolution, bool) and resolution >= 1:
        return (resolution, 2 * resolution) if cls is LatLong else (resolution, resolution)
    if (
        cls is LatLong
        and isinstance(resolution, tuple | list)
        and len(resolution) == 2
        and all(isinstance(r, int) and not isinstance(r, bool) and r >= 1 for r in resolution)
    ):
        return int(resolution[0]), int(resolution[1])
    what = "an int N (N x 2N) or (H, W)" if cls is LatLong else "a positive int N"
    raise ValueError(f"resolution for {cls.kind} must be {what}; got {resolution!r}")


def _build(cls, layers, rotation) -> AbstractEnvMap:
    if cls is CubeMap:
        return CubeMap(layers, rotation=rotation)
    if cls is DualParaboloid:
        return DualParaboloid(layers[0], layers[1], rotation=rotation)
    return cls(layers[0], rotation=rotation)


def _check_supersample(k) -> int:
    if not isinstance(k, int) or isinstance(k, bool) or k < 1:
        raise ValueError(f"supersample must be a positive integer; got {k!r}")
    return k


def _tabulate(cls, fn, resolution, supersample, rotation):
    """Average ``fn`` over ``k x k`` stratified points of every texel of a new map."""
    k = _check_supersample(supersample)
    shape = _shape(cls, resolution)
    # Validate the frame here (concretely); the tabulation itself is compiled once per
    # (kind, shape, k, fn) and cached: fn is a pytree (e.g. a map's bound ``sample``) or a
    # function, which is then static.
    rot = _build(cls, jnp.zeros((_LAYERS.get(cls, 1), 1, 1, 1), jnp.float32), rotation).rotation
    return _tabulate_jit(cls, fn, shape, k, rot)


_LAYERS = {CubeMap: 6, DualParaboloid: 2}


@eqx.filter_jit
def _tabulate_jit(cls, fn, shape, k, rotation, chunk: int = 1 << 18):
    h, w = shape
    n_layers = _LAYERS.get(cls, 1)
    # A placeholder map supplies the texel grid and the frame.
    template = _build(cls, jnp.zeros((n_layers, h, w, 1), jnp.float32), rotation)
    s, t, layer = template._grid(0, k)
    dirs = template.from_texcoords(s, t, layer).reshape(-1, 3)
    values = jax.lax.map(fn, dirs, batch_size=chunk) if dirs.shape[0] > chunk else fn(dirs)
    values = jnp.asarray(values, jnp.float32)
    if values.ndim != 2 or values.shape[0] != dirs.shape[0]:
        raise ValueError(
            "fn must map directions [..., 3] to values [..., C]; "
            f"for input {tuple(dirs.shape)} it returned {tuple(values.shape)}"
        )
    c = values.shape[-1]
    values = values.reshape(n_layers, h, k, w, k, c).mean(axis=(2, 4))
    return _build(cls, values, rotation)


def from_function(
    kind,
    fn: Callable[[jax.Array], jax.Array],
    resolution,
    *,
    supersample: int = 1,
    rotation=None,
) -> AbstractEnvMap:
    """A map of ``kind`` holding the radiance function ``fn`` (``[..., 3] -> [..., C]``).

    Each texel is the mean of ``fn`` over ``supersample x supersample`` stratified points of its
    footprint (its centre for 1).  Texels outside a disk map's domain are filled with ``fn``
    continued past the rim (see each class).  ``resolution`` is ``N`` (lat-long: ``N x 2N``, or
    ``(H, W)``).  ``fn`` receives unit world directions, evaluated in chunks.
    """
    return _tabulate(map_class(kind), fn, resolution, supersample, rotation)


def resample(
    src: AbstractEnvMap,
    kind,
    resolution,
    *,
    supersample: int = 2,
    rotation=None,
    lod=None,
) -> AbstractEnvMap:
    """Convert ``src`` into a map of ``kind`` at ``resolution`` (any kind into any other).

    Each new texel averages bilinear lookups of ``src`` at ``supersample x supersample``
    stratified points of its footprint (pass ``lod`` to read from ``src``'s mip chain instead,
    e.g. when shrinking a lot).  The new map's frame is ``rotation`` (world-aligned by default);
    ``src``'s own rotation is honoured, so both describe the same radiance in world space.
    """
    if not isinstance(src, AbstractEnvMap):
        raise TypeError(f"src must be an environment map; got {type(src).__name__}")
    fn = src.sample if lod is None else jax.tree_util.Partial(src.sample, lod=lod)
    return _tabulate(map_class(kind), fn, resolution, supersample, rotation)
