r"""Prefiltered environment maps: normalized Phong lobes and irradiance (the exact definitions).

**Definitions.**

* The normalized Phong lobe about a lookup direction ``r`` is
  ``(s + 1) / (2 pi) max(0, r . l)^s`` for exponent ``s``; the prefiltered value is
  ``P_s(r) = int L(l) (s + 1) / (2 pi) max(0, r . l)^s dl``.  On a discrete map fresnelfit
  normalizes the lobe by the sum of its discrete weights instead of ``(s + 1) / (2 pi)``, so a
  constant map stays exactly constant (the two agree as the resolution grows):
  ``P_s(r) = sum_i w_i L_i / sum_i w_i`` with ``w_i = Omega_i max(0, r . d_i)^s`` over the
  texels ``i`` (directions ``d_i``, exact solid angles ``Omega_i``).
* Irradiance ``E(n) = int L(l) max(0, n . l) dl``; a diffuse surface of albedo ``kd`` reflects
  ``kd E / pi``.

**Methods.**  ``method="brute"`` is the sum over every source texel for every target, chunked
so memory stays bounded.  ``method="fast"`` (the default for concrete exponents) computes the
same sum but skips texels whose weight is provably negligible: at most ``0.5e-5`` of the map's
mean absolute radiance (plus ``0.5e-5`` relative) in total, for any exponent and any map, even
one whose energy is a single bright texel (see :mod:`fresnelfit._lobes`).  Its cost falls
like ``1 / s``; for ``s`` below about 8 nearly every texel is within reach and it costs what
brute force does.  Both are linear in the map (so differentiable in it); ``phong_at`` (always
brute force) is also differentiable in the exponent, as is :meth:`PrefilteredChain.sample`.

Irradiance comes by brute force or from spherical harmonics (:mod:`fresnelfit.sh`);
:func:`blinn_phong` is the view-dependent variant the lecture warns about.
"""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from . import _lobes, sh
from ._validate import is_traced
from .envmap import AbstractEnvMap

__all__ = [
    "PrefilteredChain",
    "blinn_phong",
    "blinn_phong_at",
    "chain",
    "gloss_exponents",
    "irradiance",
    "irradiance_at",
    "phong",
    "phong_at",
]

_CHUNK = 256  # lookup directions per chunk: memory is chunk x texels floats


def _resolution_of(envmap, level: int = 0):
    """``envmap``'s level-0 size halved ``level`` times, as ``from_function`` takes it:
    ``(H, W)`` for a lat-long map, ``N`` for the others."""
    h, w = (max(1, n >> level) for n in envmap.resolution)
    return (h, w) if envmap.kind == "latlong" else h


def _check_map(envmap) -> None:
    if not isinstance(envmap, AbstractEnvMap):
        raise TypeError(f"envmap must be an environment map; got {type(envmap).__name__}")


def _texels(envmap):
    d = envmap.texel_directions().reshape(-1, 3)
    omega = envmap.solid_angles().reshape(-1)
    radiance = envmap.levels[0].reshape(-1, envmap.channels)
    # Texels outside a disk domain carry no radiance (static mask from the NumPy solid angles,
    # so this also works under jit).
    keep = envmap._solid_angles(*envmap.resolution).reshape(-1) > 0
    if not keep.all():
        d, omega, radiance = d[keep], omega[keep], radiance[keep]
    return d, omega, radiance


def _directions(directions):
    d = jnp.asarray(directions, dtype=jnp.float32)
    if d.ndim < 1 or d.shape[-1] != 3:
        raise ValueError(f"directions must have shape [..., 3]; got {tuple(d.shape)}")
    return d / jnp.linalg.norm(d, axis=-1, keepdims=True)


def _chunked(fn, q: jax.Array) -> jax.Array:
    """``fn`` over rows of ``q[N, 3]`` in chunks of ``_CHUNK`` (bounded memory)."""
    return jax.lax.map(fn, q, batch_size=_CHUNK) if q.shape[0] > _CHUNK else fn(q)


def _phong_rows(q, d, omega, radiance, exponent):
    # x = 1 - q . d from the chord |q - d|^2 / 2 (float32 1 - q . d loses the digits that a
    # large exponent amplifies); [n, texels].
    x = 0.5 * sum((q[..., j, None] - d[:, j]) ** 2 for j in range(3))
    pos = x < 1
    # w = Omega c^s, as exp(s (log c - log c_max)) per row: the shift cancels in the
    # normalization and keeps huge exponents from underflowing.  Sanitised before the log so
    # that the gradient in s is finite where c <= 0.
    logc = jnp.log1p(-jnp.where(pos, x, 0.0))
    top = jnp.max(jnp.where(pos, logc, -jnp.inf), axis=-1, keepdims=True)
    top = jnp.where(jnp.isfinite(top), top, 0.0)
    w = jnp.where(pos, omega * jnp.exp(exponent * (logc - top)), 0.0)
    total = jnp.sum(w, axis=-1, keepdims=True)
    return (w @ radiance) / jnp.where(total > 0, total, 1.0)


def phong_at(
    envmap: AbstractEnvMap,
    directions: Float[ArrayLike, "*batch 3"],
    exponent: Float[ArrayLike, ""],
) -> Float[Array, "*batch C"]:
    """The exact prefiltered value ``P_s(r)`` (module docstring) at lookup directions.

    A sum over every texel of the map, chunked; differentiable in the map's texels and in
    ``exponent`` (``s > 0``; a traced exponent is not checked).
    """
    _check_map(envmap)
    if not isinstance(exponent, jax.core.Tracer) and not np.all(np.asarray(exponent) > 0):
        raise ValueError(f"exponent must be > 0; got {exponent!r}")
    r = _directions(directions)
    d, omega, radiance = _texels(envmap)
    s = jnp.asarray(exponent, jnp.float32)
    out = _chunked(lambda q: _phong_rows(q, d, omega, radiance, s), r.reshape(-1, 3))
    return out.reshape(*r.shape[:-1], envmap.channels)


_METHODS = ("auto", "fast", "brute")


def _check_method(method: str) -> None:
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}; got {method!r}")


def _concrete_exponent(exponent, method: str):
    """The exponent as a float for the fast method, or ``None`` for brute force."""
    _check_method(method)
    if method == "brute":
        return None
    if is_traced(exponent) or np.ndim(exponent) != 0:
        if method == "fast":
            raise ValueError(
                "method='fast' needs a concrete scalar exponent (its texel lists depend on it); "
                "use method='brute' (or 'auto') for a traced exponent, or phong_at"
            )
        return None
    s = float(exponent)
    if not (s > 0 and math.isfinite(s)):
        raise ValueError(f"exponent must be finite and > 0; got {exponent!r}")
    return s


@functools.lru_cache(maxsize=16)
def _local_grid(cls, shape: tuple[int, int]):
    """Map-frame texel-centre directions (float64, unit) and exact solid angles of a grid."""
    from .envmap.convert import _LAYERS

    layers = _LAYERS.get(cls, 1)
    h, w = shape
    t = (np.arange(h) + 0.5) / h
    s = (np.arange(w) + 0.5) / w
    grid = np.broadcast_arrays(
        s[None, None, :].astype(np.float32),
        t[None, :, None].astype(np.float32),
        np.arange(layers, dtype=np.int32)[:, None, None],
    )
    # One compiled call (eager jnp ops would compile one by one for every new shape), run now
    # even when phong is being traced inside a caller's jit (the grid is static).
    with jax.ensure_compile_time_eval():
        d = np.asarray(jax.jit(cls._from_texcoords)(*grid), np.float64).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return layers, d, np.asarray(cls._solid_angles(h, w), np.float64).reshape(-1)


def _tile_sizes(exponent: float, src_shape, dst_shape) -> tuple[int, int]:
    """Target and source tile edges (texels) for the fast method: bigger tiles for wider
    lobes (fewer, larger dense blocks), smaller ones for narrow lobes (less overhang)."""
    cap = math.acos(math.exp(-20.0 / exponent)) if exponent > 20.0 / 745 else math.pi / 2
    texel = lambda shape: math.pi / 2 / min(shape)  # noqa: E731  (about a cube texel's angle)
    target = 16 if cap / texel(dst_shape) >= 10 else 8
    source = 4 if cap / texel(src_shape) >= 32 else 2
    # No tile larger than the grid (a 16 x 16 tile on a 2 x 2 face would be mostly padding).
    fit = lambda shape, t: min(t, 1 << (min(shape).bit_length() - 1))  # noqa: E731
    return fit(dst_shape, target), fit(src_shape, source)


@functools.lru_cache(maxsize=16)
def _phong_plan(cls, src_shape, dst_shape, exponent: float, view=None) -> _lobes.Plan:
    layers, d_src, omega = _local_grid(cls, src_shape)
    _, d_dst, _ = _local_grid(cls, dst_shape)
    if view is not None:  # Blinn-Phong: the lobe is about the half vectors h_i
        d_src, omega = _half_vectors(d_src, omega, np.asarray(view))
    a, b = _tile_sizes(exponent, src_shape, dst_shape)
    return _lobes.make_plan(
        d_src,
        omega,
        _lobes.tile_grid(layers, *src_shape, b),
        d_dst,
        _lobes.tile_grid(layers, *dst_shape, a),
        exponent,
    )


def _half_vectors(d, omega, view):
    h = d + view / np.linalg.norm(view)
    n = np.linalg.norm(h, axis=1, keepdims=True)
    ok = n[:, 0] > 1e-6  # l = -v: no half vector; such a texel gets no weight
    return np.where(ok[:, None], h / np.where(ok[:, None], n, 1), d), np.where(ok, omega, 0)


def _fast(envmap: AbstractEnvMap, exponent: float, resolution, view=None) -> AbstractEnvMap:
    from .envmap.convert import _build, _shape

    cls = type(envmap)
    src_shape, dst_shape = envmap.resolution, _shape(cls, resolution)
    plan = _phong_plan(cls, src_shape, dst_shape, exponent, view)
    _, d_src, omega = _local_grid(cls, src_shape)
    if view is not None:
        omega = _half_vectors(d_src, omega, np.asarray(view))[1]
    radiance = envmap.levels[0].reshape(-1, envmap.channels)
    w = jnp.asarray(omega, jnp.float32)[:, None]
    sums = _lobes.lobe_sums(plan, jnp.concatenate([w * radiance, w], axis=1), exponent)
    total = sums[:, -1:]
    values = sums[:, :-1] / jnp.where(total > 0, total, 1.0)  # no weight at all: 0, as brute
    layers = values.reshape(-1, *dst_shape, envmap.channels)
    return _build(cls, layers, envmap.rotation)


def phong(
    envmap: AbstractEnvMap, exponent, *, resolution=None, method: str = "auto"
) -> AbstractEnvMap:
    """A map of the same kind whose texels are the prefiltered values ``P_s`` (module
    docstring) at their directions.

    ``resolution`` as for :func:`fresnelfit.envmap.from_function` (default: the source's).
    ``method``: ``"fast"`` (exact to ``0.5e-5`` of the mean; needs a concrete exponent),
    ``"brute"``, or ``"auto"`` (fast unless the exponent is traced).
    """
    _check_map(envmap)
    s = _concrete_exponent(exponent, method)
    res = _resolution_of(envmap) if resolution is None else resolution
    if s is not None:
        return _fast(envmap, s, res)
    from .envmap import from_function

    return from_function(
        envmap,
        jax.tree_util.Partial(phong_at, envmap, exponent=exponent),
        res,
        rotation=envmap.rotation,
    )


def _unit_view(view):
    v = np.asarray(view, np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or not np.any(v):
        raise ValueError(f"view must be a finite, non-zero 3-vector; got {view!r}")
    return v / np.linalg.norm(v)


def blinn_phong_at(
    envmap: AbstractEnvMap,
    normals: Float[ArrayLike, "*batch 3"],
    exponent: Float[ArrayLike, ""],
    view: Float[ArrayLike, " 3"],
) -> Float[Array, "*batch C"]:
    """Blinn-Phong prefiltered radiance for one fixed ``view`` direction, at surface normals.

    ``B(n) = sum_i Omega_i L_i max(0, n . h_i)^s / sum_i Omega_i max(0, n . h_i)^s`` with the
    half vectors ``h_i = normalize(v + d_i)``, ``v`` the unit direction from the surface
    towards the viewer (world space).  This is the lecture's caveat made concrete: the lobe
    depends on ``v``, so a map of ``B`` is valid only for that one view direction.  Brute
    force; differentiable in the map and the exponent.
    """
    _check_map(envmap)
    if not is_traced(exponent) and not np.all(np.asarray(exponent) > 0):
        raise ValueError(f"exponent must be > 0; got {exponent!r}")
    v = jnp.asarray(_unit_view(view), jnp.float32)
    n = _directions(normals)
    d, omega, radiance = _texels(envmap)
    h = d + v
    norm = jnp.linalg.norm(h, axis=-1, keepdims=True)
    ok = norm[:, 0] > 1e-6
    h = jnp.where(ok[:, None], h / jnp.where(ok[:, None], norm, 1), d)
    omega = jnp.where(ok, omega, 0)
    s = jnp.asarray(exponent, jnp.float32)
    out = _chunked(lambda q: _phong_rows(q, h, omega, radiance, s), n.reshape(-1, 3))
    return out.reshape(*n.shape[:-1], envmap.channels)


def blinn_phong(
    envmap: AbstractEnvMap, exponent, view, *, resolution=None, method: str = "auto"
) -> AbstractEnvMap:
    """A map of :func:`blinn_phong_at` indexed by the surface normal, for one fixed ``view``
    (valid only for that view: see :func:`blinn_phong_at`).  ``method`` as for
    :func:`phong` (the fast method also needs a concrete map rotation)."""
    _check_map(envmap)
    v = _unit_view(view)
    s = _concrete_exponent(exponent, method)
    res = _resolution_of(envmap) if resolution is None else resolution
    if s is not None and not is_traced(envmap.rotation):
        v_map = np.asarray(envmap.rotation, np.float64).T @ v
        return _fast(envmap, s, res, view=tuple(float(x) for x in v_map))
    from .envmap import from_function

    fn = jax.tree_util.Partial(blinn_phong_at, envmap, exponent=exponent, view=v)
    return from_function(envmap, fn, res, rotation=envmap.rotation)


def _irradiance_rows(q, d, omega, radiance):
    return (jnp.maximum(q @ d.T, 0.0) * omega) @ radiance


def irradiance_at(
    envmap: AbstractEnvMap,
    normals: Float[ArrayLike, "*batch 3"],
    *,
    method: str = "sh",
    bands: int = 2,
) -> Float[Array, "*batch C"]:
    """Irradiance ``E(n)`` at normals: ``method="brute"`` sums every texel (exact for the
    map); ``"sh"`` convolves the map's spherical harmonics up to ``bands`` (2: Ramamoorthi and
    Hanrahan's 9 coefficients) with the clamped cosine."""
    _check_map(envmap)
    n = _directions(normals)
    if method == "brute":
        d, omega, radiance = _texels(envmap)
        out = _chunked(lambda q: _irradiance_rows(q, d, omega, radiance), n.reshape(-1, 3))
        return out.reshape(*n.shape[:-1], envmap.channels)
    if method == "sh":
        coeffs = sh.irradiance_coefficients(sh.project(envmap, bands))
        return sh.evaluate(coeffs, n)
    raise ValueError(f"method must be 'sh' or 'brute'; got {method!r}")


def irradiance(envmap: AbstractEnvMap, *, method: str = "sh", bands: int = 2, resolution=None):
    """An irradiance map of the same kind (each texel: :func:`irradiance_at` its direction)."""
    from .envmap import from_function

    _check_map(envmap)
    res = _resolution_of(envmap) if resolution is None else resolution
    fn = jax.tree_util.Partial(irradiance_at, envmap, method=method, bands=bands)
    return from_function(envmap, fn, res, rotation=envmap.rotation)


def gloss_exponents(levels: int, *, gloss_scale: float = 10.0, gloss_bias: float = 1.0, size=None):
    """cmft's exponent ladder: ``n_l = 2^(gloss_scale g + gloss_bias)``, ``g = 1 - l/(levels-1)``.

    Level 0 is the sharpest.  With ``size`` (the level-0 face size), ``levels`` is clamped to
    ``log2(size) + 1`` as cmft does.  Returns a tuple of floats.
    """
    if not isinstance(levels, int) or levels < 1:
        raise ValueError(f"levels must be a positive integer; got {levels!r}")
    if size is not None:
        levels = min(levels, int(math.log2(size)) + 1)
    if levels == 1:
        return (2.0 ** (gloss_scale + gloss_bias),)
    return tuple(
        2.0 ** (gloss_scale * (1 - level / (levels - 1)) + gloss_bias) for level in range(levels)
    )


class PrefilteredChain(eqx.Module):
    """Prefiltered maps for a ladder of Phong exponents, the blurrier ones at lower resolution.

    ``maps[l]`` is the map prefiltered with ``exponents[l]`` (decreasing: level 0 is the
    sharpest).  :meth:`sample` finds the level coordinate of an exponent by piecewise-linear
    interpolation of ``log2(exponent)`` between the levels' ``log2(exponents)`` and blends the
    bilinear lookups of the two levels around it, so it is continuous and differentiable in the
    exponent; exponents outside the ladder clamp to its ends.
    """

    maps: tuple[AbstractEnvMap, ...]
    exponents: tuple[float, ...] = eqx.field(static=True)

    def __check_init__(self):
        if len(self.maps) != len(self.exponents) or not self.maps:
            raise ValueError("maps and exponents must be non-empty and of the same length")
        e = np.asarray(self.exponents)
        if np.any(e <= 0) or np.any(np.diff(e) >= 0):
            raise ValueError(f"exponents must be positive and decreasing; got {self.exponents}")

    def level_of(self, exponent) -> jax.Array:
        """The (fractional) level coordinate of ``exponent``."""
        log_e = np.log2(np.asarray(self.exponents))[::-1]  # increasing, for interp
        levels = np.arange(len(self.exponents), dtype=np.float32)[::-1]
        s = jnp.log2(jnp.asarray(exponent, jnp.float32))
        return jnp.interp(s, jnp.asarray(log_e, jnp.float32), jnp.asarray(levels))

    def sample(self, directions, exponent) -> jax.Array:
        """Prefiltered radiance in ``directions`` for ``exponent`` (scalar or per direction)."""
        lam = self.level_of(exponent)[..., None]
        out = 0.0
        for level, m in enumerate(self.maps):
            weight = jnp.maximum(0.0, 1.0 - jnp.abs(lam - level))
            out = out + weight * m.sample(directions)
        return out


def chain(
    envmap: AbstractEnvMap,
    *,
    levels: int = 8,
    exponents=None,
    gloss_scale: float = 10.0,
    gloss_bias: float = 1.0,
    method: str = "auto",
) -> PrefilteredChain:
    """A :class:`PrefilteredChain` of ``envmap``: level ``l`` at resolution ``N / 2^l`` with the
    exponents of :func:`gloss_exponents` (or ``exponents``, decreasing), each level by
    :func:`phong` with ``method``."""
    _check_map(envmap)
    n = envmap.resolution[0]
    if exponents is None:
        exponents = gloss_exponents(levels, gloss_scale=gloss_scale, gloss_bias=gloss_bias, size=n)
    exponents = tuple(float(e) for e in exponents)
    maps = []
    for level, e in enumerate(exponents):
        maps.append(phong(envmap, e, resolution=_resolution_of(envmap, level), method=method))
    return PrefilteredChain(tuple(maps), exponents)
