"""Building maps from radiance functions, and converting between parameterizations."""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .. import _programs
from .._validate import check_memory, format_bytes, is_traced
from ._base import AbstractEnvMap
from .cube import CubeMap
from .dual_paraboloid import DualParaboloid
from .hemisphere import Hemisphere
from .latlong import DEFAULT_CONVENTION, LatLong, check_convention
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


def _is_int(x) -> bool:
    return isinstance(x, int | np.integer) and not isinstance(x, bool | np.bool_)


def _shape(cls, size) -> tuple[int, int]:
    """``(H, W)`` of a layer: an int N (lat-long: N x 2N) or, for lat-long, ``(H, W)``."""
    if _is_int(size) and size >= 1:
        n = int(size)
        return (n, 2 * n) if cls is LatLong else (n, n)
    if (
        cls is LatLong
        and isinstance(size, tuple | list)
        and len(size) == 2
        and all(_is_int(r) and r >= 1 for r in size)
    ):
        return int(size[0]), int(size[1])
    what = "an int N (N x 2N) or (H, W)" if cls is LatLong else "a positive int N"
    raise ValueError(f"size for {cls.kind} must be {what}; got {size!r}")


def _check_kind_convention(cls, convention) -> str | None:
    """``convention`` for a map class: a lat-long grid name (None: the default) for
    ``LatLong``; None (or the default grid's name) for the other kinds, which have one grid."""
    if cls is LatLong:
        return DEFAULT_CONVENTION if convention is None else check_convention(convention)
    if convention is None or convention == DEFAULT_CONVENTION:
        return None
    check_convention(convention)
    raise ValueError(
        f"convention applies to latlong maps only; got convention={convention!r} for a "
        f"{cls.kind} map"
    )


def _build(cls, layers, rotation, *, convention=None) -> AbstractEnvMap:
    """A map of ``cls`` holding ``layers [L, H, W, C]`` in frame ``rotation``; ``convention``:
    the texel grid of a ``LatLong`` (None: the class default)."""
    convention = _check_kind_convention(cls, convention)
    if cls is CubeMap:
        return CubeMap(layers, rotation=rotation)
    if cls is DualParaboloid:
        return DualParaboloid(layers[0], layers[1], rotation=rotation)
    if cls is LatLong:
        return LatLong(layers[0], rotation=rotation, convention=convention)
    return cls(layers[0], rotation=rotation)


def _check_supersample(k) -> int:
    if not _is_int(k) or k < 1:
        raise ValueError(f"supersample must be a positive integer; got {k!r}")
    return int(k)


def _check_memory(cls, shape, k: int, channels: int, what: str) -> None:
    """Refuse a tabulation whose working set cannot fit, before anything is allocated.

    A lower bound: the lookup directions of every sample point (float32 x 3) and the values
    ``fn`` returns for them (float32 x C) are held at once, then the new map (float32 x C per
    texel); what ``fn`` needs inside each chunk comes on top.
    """
    h, w = shape
    layers = _LAYERS.get(cls, 1)
    texels = layers * h * w
    points = texels * k * k
    nbytes = points * (3 + channels) * 4 + texels * channels * 4
    check_memory(
        nbytes,
        f"{what} into a {cls.kind} map of {layers} x {h} x {w} texels with {k} x {k} samples "
        f"each ({points:.3g} lookups)",
        hint="use a smaller size or less supersampling",
    )


def _tabulate(
    cls,
    fn,
    size,
    supersample,
    rotation,
    *,
    channels: int = 1,
    what: str = "",
    convention=None,
):
    """Average ``fn`` over ``k x k`` stratified points of every texel of a new map."""
    convention = _check_kind_convention(cls, convention)
    k = _check_supersample(supersample)
    shape = _shape(cls, size)
    _check_memory(cls, shape, k, channels, what or "tabulating a function")
    # Validate the frame here (concretely); the tabulation itself is compiled once per
    # (kind, shape, k, fn, convention) and cached: fn is a pytree (e.g. a map's bound
    # ``sample``) or a function, which is then static.
    rot = _build(cls, jnp.zeros((_LAYERS.get(cls, 1), 1, 1, 1), jnp.float32), rotation).rotation
    return _tabulate_jit(cls, fn, shape, k, rot, convention=convention)


_LAYERS = {CubeMap: 6, DualParaboloid: 2}


@_programs.jit
def _tabulate_jit(cls, fn, shape, k, rotation, chunk: int = 1 << 18, convention=None):
    h, w = shape
    n_layers = _LAYERS.get(cls, 1)
    # A placeholder map supplies the texel grid and the frame.
    template = _build(
        cls, jnp.zeros((n_layers, h, w, 1), jnp.float32), rotation, convention=convention
    )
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
    return _build(cls, values, rotation, convention=convention)


def from_function(
    kind,
    fn: Callable[[jax.Array], jax.Array],
    size,
    *,
    supersample: int = 1,
    rotation=None,
    convention: str | None = None,
) -> AbstractEnvMap:
    """A map of ``kind`` holding the radiance function ``fn`` (``[..., 3] -> [..., C]``).

    Each texel is the mean of ``fn`` over ``supersample x supersample`` stratified points of its
    footprint (its centre for 1; a pole row's footprint is its polar cap, half a row high, and
    both of OpenEXR's seam columns take the whole seam cell, so they come out equal).
    ``convention``: the texel grid of a ``"latlong"`` map (:data:`~fresnelfit.envmap.LatLong`'s
    ``"fresnelfit"``, ``"mitsuba"`` or ``"openexr"``; None: ``"fresnelfit"``); other kinds
    take only None; with a map as ``kind``, None means that map's grid.  Texels outside a
    disk map's domain are filled with ``fn`` continued past the rim (see each class).
    ``size`` is ``N`` (lat-long: ``N x 2N``, or ``(H, W)``).  ``fn`` receives unit world
    directions, evaluated in chunks.

    A request whose memory (at least the lookup directions and values of every sample point)
    exceeds the machine's is refused with :class:`fresnelfit._validate.RequestTooLargeError`
    (a ``ValueError``) before anything is allocated.
    """
    cls = map_class(kind)
    if not callable(fn):
        raise TypeError(f"fn must be a function of directions [..., 3]; got {type(fn).__name__}")
    if convention is None and isinstance(kind, AbstractEnvMap):
        convention = getattr(kind, "convention", None)  # a map as kind: its grid too
    return _tabulate(cls, fn, size, supersample, rotation, convention=convention)


def resample(
    src: AbstractEnvMap,
    kind,
    size,
    *,
    supersample: int = 2,
    rotation=None,
    lod=None,
    convention: str | None = None,
) -> AbstractEnvMap:
    """Convert ``src`` into a map of ``kind`` at ``size`` (any kind into any other).

    Each new texel averages bilinear lookups of ``src`` at ``supersample x supersample``
    stratified points of its footprint (pass ``lod`` to read from ``src``'s mip chain instead,
    e.g. when shrinking a lot).  The new map's frame is ``rotation`` (world-aligned by default);
    ``src``'s own rotation is honoured, so both describe the same radiance in world space.
    ``lod`` is one level of detail (clamped to ``src``'s levels, as :meth:`~AbstractEnvMap.sample`
    does).  ``convention``: the texel grid of a ``"latlong"`` target (see :func:`from_function`);
    by default a lat-long ``src``'s own, else ``"fresnelfit"``.  Requests too large for the
    machine are refused as in :func:`from_function`.
    """
    if not isinstance(src, AbstractEnvMap):
        raise TypeError(f"src must be an environment map; got {type(src).__name__}")
    cls = map_class(kind)
    if convention is None and cls is LatLong and isinstance(src, LatLong):
        convention = src.convention
    if lod is not None:
        lod = _check_lod(src, lod)
    fn = src.sample if lod is None else jax.tree_util.Partial(src.sample, lod=lod)
    what = f"resampling a {src.kind} map ({format_bytes(_nbytes(src))})"
    return _tabulate(
        cls,
        fn,
        size,
        supersample,
        rotation,
        channels=src.channels,
        what=what,
        convention=convention,
    )


def _nbytes(m: AbstractEnvMap) -> int:
    return sum(math.prod(level.shape) * 4 for level in m.levels)


def _check_lod(src: AbstractEnvMap, lod):
    """``lod`` for :func:`resample`: one finite real number."""
    if is_traced(lod):
        return lod
    if isinstance(lod, bool | np.bool_) or np.ndim(lod) != 0:
        raise ValueError(f"lod must be one real number (a level of detail); got {lod!r}")
    try:
        value = float(lod)
    except (TypeError, ValueError):
        raise TypeError(f"lod must be a real number; got {lod!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"lod must be finite; got {lod!r}")
    if value > 0 and src.num_levels == 1:
        raise ValueError("lod > 0 needs a mip chain: call src.with_mipmaps() first")
    return lod
