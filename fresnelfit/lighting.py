r"""Lighting: an environment map and what shading needs of it, by strategies that slot in.

An :class:`Environment` answers three questions about its map for the shaders of
:mod:`fresnelfit.shading`: the radiance along a direction (:meth:`Environment.radiance`), the
irradiance about a normal (:meth:`Environment.irradiance`, and its cosine-weighted form
:meth:`Environment.weighted_irradiance`) and the Phong-prefiltered radiance about a reflection
direction (:meth:`Environment.specular`).  *How* the last two are computed is a strategy, a
small :class:`equinox.Module` that holds only its options (as optimistix's solvers do):

* irradiance: :class:`SHIrradiance` ``(bands=2)``, the map's spherical-harmonic coefficients
  projected once and convolved with the kernel (Ramamoorthi and Hanrahan for ``bands=2``), or
  :class:`BruteIrradiance` ``()``, the exact sum over every texel at each lookup;
* specular: :class:`ExactPhong` ``()``, :func:`fresnelfit.prefilter.phong_at`'s sum over every
  texel (differentiable in the exponent and the texels; its cost is lookups x texels; at fixed
  directions, :meth:`Environment.with_lookups`, it is tabulated exactly, in frequency space
  under large maps: :class:`~fresnelfit.prefilter.SpectralTable`), or
  :class:`ChainPhong` ``(levels=8)``, a :class:`~fresnelfit.prefilter.PrefilteredChain` built
  once and looked up with trilinear blending in ``log2(exponent)`` (cheap, for fitting).

A strategy's ``init(map)`` makes the state it needs once (the SH coefficients, the chain), kept
in the :class:`Environment` beside the map; its lookups take the map and that state.  A new
method is a new strategy class, not a new string option.  :data:`IRRADIANCE` and
:data:`SPECULAR` name the strategies for files and the command line.

**Gradients.**  An environment is a pytree: pass it through ``jit``/``grad`` freely (the
strategies' options are static).  The state made at construction (SH coefficients, a chain)
is computed from the map when the environment is built; to differentiate with respect to the
map's texels through it, build the :class:`Environment` inside the differentiated function.
:meth:`Environment.radiance`, :class:`BruteIrradiance` and :class:`ExactPhong` read the map
directly and are differentiable in its texels as stored.

**Units.**  Radiance ``L`` is in the map's units; irradiance ``E = int L cos`` is in those
units times steradians.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from . import prefilter, sh
from ._numerics import unit
from ._validate import check_directions, check_range
from .envmap import AbstractEnvMap

__all__ = [
    "IRRADIANCE",
    "SPECULAR",
    "TABLE_BYTES",
    "AbstractIrradiance",
    "AbstractSpecular",
    "BruteIrradiance",
    "ChainPhong",
    "Environment",
    "ExactPhong",
    "SHIrradiance",
]

_CHUNK = 256  # normals per chunk of a brute-force sum: memory is chunk x texels floats
_QUAD_NODES = 64  # Gauss-Legendre nodes on [0, 1] for the zonal kernels' Legendre factors
#: The most SH bands an :class:`SHIrradiance` projects (``(bands + 1)^2`` coefficients).
MAX_BANDS = 32


def _gauss_legendre_01(n: int):
    t, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (t + 1), 0.5 * w


def _legendre_table(t: np.ndarray, bands: int) -> np.ndarray:
    """``P_l(t)`` for ``l = 0..bands``: ``[bands + 1, len(t)]`` (float64)."""
    out = np.zeros((bands + 1, t.size))
    out[0] = 1
    if bands >= 1:
        out[1] = t
    for l in range(2, bands + 1):  # noqa: E741
        out[l] = ((2 * l - 1) * t * out[l - 1] - (l - 1) * out[l - 2]) / l
    return out


def _clamp01(x: Array) -> Array:
    # where (not clip): full gradient at the bounds, as in fresnelfit.fresnel.
    return jnp.where(x < 0, jnp.zeros_like(x), jnp.where(x > 1, jnp.ones_like(x), x))


def _chunked(fn, q: Array) -> Array:
    return jax.lax.map(fn, q, batch_size=_CHUNK) if q.shape[0] > _CHUNK else fn(q)


# ---- irradiance strategies ------------------------------------------------------------------


class AbstractIrradiance(eqx.Module):
    """How an :class:`Environment` computes irradiance: ``init(map)`` makes the state once,
    ``irradiance(map, state, n)`` and ``weighted(map, state, n, weight)`` look it up."""

    def init(self, map: AbstractEnvMap) -> Any:
        """The state the lookups need, made once from the map (None if none)."""
        return None

    def irradiance(self, map: AbstractEnvMap, state, n: Array) -> Array:
        """``E(n)`` at unit normals ``n`` ``[..., 3]``: ``[..., C]``."""
        return self.weighted(map, state, n, lambda c: jnp.ones((*c.shape, 1), c.dtype))

    def weighted(self, map: AbstractEnvMap, state, n: Array, weight) -> Array:
        """``G(n) = int_H w(n . l) L(l) (n . l) dl`` (see
        :meth:`Environment.weighted_irradiance`)."""
        raise NotImplementedError


class SHIrradiance(AbstractIrradiance):
    """Irradiance from the map's SH coefficients up to band ``bands`` (default 2), projected
    once (:func:`fresnelfit.sh.project`) and convolved with the kernel: Ramamoorthi and
    Hanrahan's closed form for the cosine, Funk-Hecke factors by 64-point Gauss-Legendre
    quadrature for a weighted cosine (differentiable in the weight's parameters)."""

    bands: int = eqx.field(static=True, default=2)

    def __check_init__(self):
        b = self.bands
        if isinstance(b, bool) or not isinstance(b, int | np.integer) or not 0 <= b <= MAX_BANDS:
            raise ValueError(f"bands must be an integer from 0 to {MAX_BANDS}; got {b!r}")

    def init(self, map):
        return sh.project(map, int(self.bands))

    def irradiance(self, map, state, n):
        coeffs = sh.irradiance_coefficients(state)
        return sh.evaluate(coeffs, n.astype(coeffs.dtype))

    def weighted(self, map, state, n, weight):
        bands = int(self.bands)
        t, w = _gauss_legendre_01(_QUAD_NODES)
        p = _legendre_table(t, bands)  # [L+1, Q]
        tt = jnp.asarray(t, state.dtype)
        k = weight(tt) * tt[:, None]  # [Q, c]
        factors = 2 * math.pi * jnp.einsum("lq,qc->lc", jnp.asarray(p * w, k.dtype), k)
        reps = np.array([2 * l + 1 for l in range(bands + 1)])  # noqa: E741
        per_coeff = jnp.repeat(factors, reps, axis=0, total_repeat_length=state.shape[0])
        g = state * per_coeff  # float64 when the weight is (x64), though the map is float32
        return sh.evaluate(g, n.astype(g.dtype))


class BruteIrradiance(AbstractIrradiance):
    """The exact sum over every texel at each lookup (:func:`fresnelfit.prefilter.irradiance_at`
    with ``method="brute"``): a reference, differentiable in the texels; lookups x texels."""

    def irradiance(self, map, state, n):
        return prefilter.irradiance_at(map, n, method="brute")

    def weighted(self, map, state, n, weight):
        d = map.texel_directions().reshape(-1, 3)
        d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
        omega_l = map.solid_angles().reshape(-1, 1) * map.levels[0].reshape(-1, map.channels)

        def rows(q):
            c = _clamp01(q.astype(d.dtype) @ d.T)  # [P, T]
            k = weight(c) * c[..., None]  # [P, T, c]
            return jnp.einsum("...tc,tc->...c", k, omega_l)  # one row (lax.map) or a block

        flat = n.reshape(-1, 3)
        return _chunked(rows, flat).reshape(*n.shape[:-1], map.channels)


# ---- specular strategies --------------------------------------------------------------------


class AbstractSpecular(eqx.Module):
    """How an :class:`Environment` computes the Phong-prefiltered radiance: ``init(map)``
    makes the state once; ``specular(map, state, r, exponent)`` looks it up;
    ``tabulate(map, state, r, exponents=None)`` may return a state specialised to fixed
    directions ``r`` (for fitting: every iteration looks up the same directions), for the
    exponents ``exponents = (lo, hi)`` (None: any), or None if that would not help."""

    def init(self, map: AbstractEnvMap) -> Any:
        return None

    def specular(self, map: AbstractEnvMap, state, r: Array, exponent) -> Array:
        raise NotImplementedError

    def tabulate(self, map: AbstractEnvMap, state, r: Array, exponents=None) -> Any:
        return None

    def prepare(self, map: AbstractEnvMap, state, exponents) -> None:
        """Start, on another thread, the part of a later :meth:`tabulate` for ``exponents``
        that does not depend on the directions (none by default)."""


#: The most bytes :meth:`ExactPhong.tabulate` gives a :class:`~fresnelfit.prefilter.PhongTable`
#: (4 per direction and texel, held twice while it is made).
TABLE_BYTES = 1 << 30


class ExactPhong(AbstractSpecular):
    """The exact normalized-Phong sum over every texel (:func:`fresnelfit.prefilter.phong_at`),
    differentiable in the exponent and the texels; its cost is lookups x texels, so use it on
    small maps or for references.

    Tabulated at fixed directions (:meth:`Environment.with_lookups`, as a fit does) it takes
    the cheaper of two exact tables: a :class:`~fresnelfit.prefilter.SpectralTable`, whose
    cost per lookup is its band count, whatever the map's size, when an exponent range
    ``exponents`` in its reach is given (:func:`fresnelfit.prefilter.spectral_table`: exact to
    its stated bound), else a :class:`~fresnelfit.prefilter.PhongTable` (one term per texel, up
    to :data:`TABLE_BYTES`), else none (each lookup sums every texel).
    :func:`fresnelfit.render.render` tabulates a view's reflection directions the same way
    (for its one exponent) when the map is large enough for the frequency-space table.

    ``tables=False`` never tabulates: every lookup sums every texel (the definition itself, for
    references independent of the tables)."""

    tables: bool = eqx.field(static=True, default=True)

    def __check_init__(self):
        if not isinstance(self.tables, bool):
            raise TypeError(f"tables must be True or False; got {self.tables!r}")

    def specular(self, map, state, r, exponent):
        if state is not None:  # a table made by tabulate
            if tuple(jnp.shape(r)[:-1]) != state.shape:
                raise ValueError(
                    f"r must be the {list(state.shape)} directions this environment was "
                    f"tabulated at (with_lookups); got shape {list(jnp.shape(r))}"
                )
            return state(exponent)
        return prefilter.phong_at(map, r, exponent)

    def tabulate(self, map, state, r, exponents=None):
        if not self.tables:
            return None
        kind = _exact_table(map, math.prod(jnp.shape(r)[:-1]), exponents)[0]
        if kind == "spectral":
            return prefilter.spectral_table(map, r, *exponents)
        return prefilter.phong_table(map, r) if kind == "table" else None

    def prepare(self, map, state, exponents):
        if self.tables and _spectral_bands(map, exponents) is not None:
            prefilter.spectral.prepare(map, *exponents)


def _texels(map) -> int:
    """The texels of ``map`` with solid angle (a disk's inside, every texel of the others)."""
    return _texels_of(type(map), tuple(map.resolution))


@functools.lru_cache(maxsize=64)
def _texels_of(cls, resolution: tuple[int, int]) -> int:
    # (render asks at every call: the grid alone decides it)
    return int(np.count_nonzero(np.asarray(cls._solid_angles(*resolution)) > 0))


def _spectral_bands(map, exponents) -> int | None:
    """The bands of the spectral table :meth:`ExactPhong.tabulate` makes for ``exponents``
    (whatever the directions), or None when it makes another."""
    if exponents is None:
        return None
    lo, hi = (float(x) for x in exponents)
    spectral = prefilter.spectral
    if not (spectral.MIN_EXPONENT <= lo <= hi <= prefilter.MAX_EXPONENT):
        return None
    bands = spectral.bands_for(lo, hi)
    texels = _texels(map)
    if bands <= spectral.MAX_BANDS and 16 * (bands + 1 + spectral.BRIGHT) <= texels:
        return bands
    return None


def _exact_table(map, n: int, exponents) -> tuple[str | None, int | None]:
    """The table :meth:`ExactPhong.tabulate` makes for ``n`` directions and the exponents
    ``exponents``: ``("spectral", bands)``, ``("table", None)`` or ``(None, None)``.  Per
    lookup a spectral table costs its bands plus its bright texels (at most ``BRIGHT``), each
    a few operations, a PhongTable one per texel (4 bytes each, held twice while made: at most
    :data:`TABLE_BYTES`); but the spectral table costs more to make (float64 sums over
    ``(L + 1)^2`` coefficients per lookup), so it is taken from 16 times as many texels on."""
    bands = _spectral_bands(map, exponents)
    if bands is not None:
        return "spectral", bands
    texels = _texels(map)
    if 8.0 * n * texels > TABLE_BYTES:
        return None, None
    return "table", None


class ChainPhong(AbstractSpecular):
    """A :class:`~fresnelfit.prefilter.PrefilteredChain` of ``levels`` exponents (default 8)
    built once with :func:`fresnelfit.prefilter.chain`, looked up with trilinear blending in
    ``log2(exponent)``: cheap and differentiable in the exponent, for fitting."""

    levels: int = eqx.field(static=True, default=8)

    def init(self, map):
        return prefilter.chain(map, levels=self.levels)

    def specular(self, map, state, r, exponent):
        check_directions(r, "r")
        return state.sample(r, exponent)


#: The strategies by the names files and the command line use.
IRRADIANCE: dict[str, type[AbstractIrradiance]] = {"sh": SHIrradiance, "brute": BruteIrradiance}
SPECULAR: dict[str, type[AbstractSpecular]] = {"exact": ExactPhong, "chain": ChainPhong}


def _check_exponents(exponents) -> tuple[float, float]:
    message = f"exponents must be (lo, hi) with 0 < lo <= hi; got {exponents!r}"
    try:
        lo, hi = (float(x) for x in exponents)
    except (TypeError, ValueError):
        raise ValueError(message) from None
    if not (0 < lo <= hi and math.isfinite(hi)):
        raise ValueError(message)
    return lo, hi


def _strategy(x, base: type, names: dict, what: str):
    if isinstance(x, base):
        return x
    if isinstance(x, str) and x in names:
        raise TypeError(
            f"{what} takes a strategy object, not a string: {what}={names[x].__name__}() "
            f"instead of {what}={x!r}"
        )
    choices = ", ".join(f"{c.__name__}()" for c in names.values())
    raise TypeError(f"{what} must be a {base.__name__} ({choices}); got {x!r}")


# ---- the environment ------------------------------------------------------------------------


class Environment(eqx.Module):
    r"""An environment map and what shading needs of it, computed once and reused.

    **Arguments:** ``map``, any :class:`~fresnelfit.envmap.AbstractEnvMap`; ``irradiance``, an
    :class:`AbstractIrradiance` strategy (default :class:`SHIrradiance` ``()``, two bands);
    ``specular``, an :class:`AbstractSpecular` strategy (default :class:`ExactPhong` ``()``).
    Both are keyword-only.

    **Raises** ``TypeError`` for a map that is not an environment map or a strategy that is
    not one (a string names the strategy to use instead).
    """

    map: AbstractEnvMap
    irradiance_strategy: AbstractIrradiance
    specular_strategy: AbstractSpecular
    irradiance_state: Any
    specular_state: Any

    def __init__(
        self,
        map: AbstractEnvMap,
        *,
        irradiance: AbstractIrradiance | None = None,
        specular: AbstractSpecular | None = None,
    ):
        if not isinstance(map, AbstractEnvMap):
            raise TypeError(f"map must be an environment map; got {type(map).__name__}")
        irradiance = SHIrradiance() if irradiance is None else irradiance
        specular = ExactPhong() if specular is None else specular
        self.irradiance_strategy = _strategy(
            irradiance, AbstractIrradiance, IRRADIANCE, "irradiance"
        )
        self.specular_strategy = _strategy(specular, AbstractSpecular, SPECULAR, "specular")
        self.map = map
        self.irradiance_state = self.irradiance_strategy.init(map)
        self.specular_state = self.specular_strategy.init(map)

    @property
    def channels(self) -> int:
        return self.map.channels

    def with_lookups(
        self, r: Float[ArrayLike, "*batch 3"], *, exponents: tuple[float, float] | None = None
    ) -> Environment:
        """This environment with :meth:`specular` specialised to the reflection directions
        ``r`` (the strategy's ``tabulate``: :class:`ExactPhong` makes an exact table, every
        exponent of ``exponents = (lo, hi)`` at once, or every exponent when None); unchanged
        when the strategy gains nothing from it.  Its :meth:`specular` must then be called
        with these directions (same shape; their values are assumed, not checked)."""
        if exponents is not None:
            exponents = _check_exponents(exponents)
        state = self.specular_strategy.tabulate(
            self.map, self.specular_state, r, exponents=exponents
        )
        if state is None:
            return self
        return eqx.tree_at(lambda e: e.specular_state, self, state, is_leaf=lambda x: x is None)

    def prepare_lookups(self, *, exponents: tuple[float, float]) -> None:
        """Start, on another thread, what a later :meth:`with_lookups` for ``exponents``
        needs from the map alone (:meth:`ExactPhong.prepare`: the spectral table's
        coefficients), and return at once: a fit calls it before rasterizing its views,
        which give the directions.  Nothing for the other strategies."""
        lo, hi = _check_exponents(exponents)
        self.specular_strategy.prepare(self.map, self.specular_state, (lo, hi))

    def radiance(self, d: Float[ArrayLike, "*batch 3"]) -> Float[Array, "*batch C"]:
        """The map's radiance in directions ``d`` (bilinear: :meth:`AbstractEnvMap.sample`)."""
        return self.map.sample(d)

    def specular(
        self, r: Float[ArrayLike, "*batch 3"], exponent: Float[ArrayLike, ""] | None
    ) -> Float[Array, "*batch C"]:
        """The Phong-prefiltered radiance ``P_s(r)`` (:mod:`fresnelfit.prefilter`) about the
        reflection directions ``r``; ``exponent=None`` is a mirror: :meth:`radiance` ``(r)``."""
        if exponent is None:
            return self.radiance(r)
        check_range(exponent, "exponent", lo=0.0, lo_open=True, meaning="a Phong exponent")
        return self.specular_strategy.specular(self.map, self.specular_state, r, exponent)

    def irradiance(self, n: Float[ArrayLike, "*batch 3"]) -> Float[Array, "*batch C"]:
        """Irradiance ``E(n) = int L(l) max(0, n . l) dl`` at unit normals ``n`` (radiance
        times steradians); a diffuse surface of albedo ``kd`` reflects ``kd E / pi``."""
        n = unit(n, "n")
        return self.irradiance_strategy.irradiance(self.map, self.irradiance_state, n)

    def weighted_irradiance(
        self, n: Float[ArrayLike, "*batch 3"], weight: Callable[[Array], Array]
    ) -> Float[Array, "*batch C"]:
        r"""``G(n) = int_H w(n . l) L(l) (n . l) dl``: irradiance with a cosine weight ``w``.

        ``weight(c)`` maps cosines ``c`` in [0, 1] (any shape) to ``c.shape + (1,)`` or
        ``c.shape + (C,)`` (per-channel weights); it is only evaluated on [0, 1] (the kernel
        ``k(c) = w(c) max(c, 0)`` vanishes below the horizon).  :class:`SHIrradiance` projects
        ``k`` on the Legendre polynomials (Funk-Hecke factors
        ``A_l = 2 pi int_0^1 k(t) P_l(t) dt``) and convolves them with the map's coefficients;
        :class:`BruteIrradiance` sums ``sum_i Omega_i L_i k(n . d_i)`` over the texels.
        ``w = 1`` gives :meth:`irradiance`.
        """
        n = unit(n, "n")
        return self.irradiance_strategy.weighted(self.map, self.irradiance_state, n, weight)
