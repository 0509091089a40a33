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
same sum but skips texels whose weight is provably negligible (see
``fresnelfit.prefilter._lobes``).
Its guarantee, for every exponent ``0 < s <= 1e4`` and any non-negative map (even one whose
energy is a single bright texel): each value is within ``0.5e-5`` of the map's mean absolute
radiance plus ``0.5e-5`` of the value itself of the definition evaluated exactly (float64).
Half of that is the proved bound on the skipped texels, half is left to float32 rounding
(measured: at most ``1.6e-6`` of it on random HDR cubes, ``tests/test_prefilter_accuracy.py``).
Its cost falls like ``1 / s``; for ``s`` below about 8 nearly every texel is within reach and
it costs what brute force does.  Both are linear in the map (so differentiable in it);
``phong_at`` (always brute force) is also differentiable in the exponent, as is
:meth:`PrefilteredChain.sample`.

**Arguments.**  Exponents must be finite and in ``(0, MAX_EXPONENT]`` (``1e4``: the range the
guarantee and the tests cover; a lobe of ``s = 1e4`` is already only 0.6 degrees wide).
Directions may have any non-zero length (they are normalized; those within ``1e-6`` of unit
length are used as they are, since renormalizing in float32 would move them by ``~6e-8``, which
a large exponent amplifies).  Concrete invalid values raise ``ValueError``; under
``jit``/``vmap``/``grad`` they cannot be checked: a traced exponent is clamped to
``[0, MAX_EXPONENT]`` (NaN stays NaN), and a zero or non-finite traced direction gives NaN.
Requests whose working memory would exceed the machine's raise
:class:`~fresnelfit._validate.RequestTooLargeError` (a ``ValueError``) before allocating.

Irradiance comes by brute force or from spherical harmonics (:mod:`fresnelfit.sh`);
:func:`blinn_phong` is the view-dependent variant the lecture warns about.

The package: :mod:`~fresnelfit.prefilter.brute` (the exact sums: :func:`phong_at`,
:func:`blinn_phong_at`, :func:`irradiance_at`), :mod:`~fresnelfit.prefilter.table`
(:func:`phong_table`: the exact sum at fixed directions for every exponent, one term per
texel), :mod:`~fresnelfit.prefilter.spectral` (:func:`spectral_table`: the same in frequency
space, for an exponent range, at a cost per lookup that does not grow with the map),
:mod:`~fresnelfit.prefilter.maps` (:func:`phong`, :func:`blinn_phong`, :func:`irradiance`: whole
prefiltered maps, by the fast method or brute force), :mod:`~fresnelfit.prefilter.chain`
(:func:`chain`, :class:`PrefilteredChain`, :func:`gloss_exponents`), and the fast method's
private halves, ``_fast`` (the texels within reach of each lobe) and ``_lobes`` (its plans and
their bounds).
"""

from . import spectral as spectral
from ._common import MAX_EXPONENT as MAX_EXPONENT
from ._common import level_size as level_size
from ._fast import _phong_plan as _phong_plan  # the plan cache (tests, benchmarks)
from .brute import blinn_phong_at as blinn_phong_at
from .brute import irradiance_at as irradiance_at
from .brute import phong_at as phong_at
from .chain import PrefilteredChain as PrefilteredChain
from .chain import chain as chain
from .chain import gloss_exponents as gloss_exponents
from .maps import blinn_phong as blinn_phong
from .maps import irradiance as irradiance
from .maps import phong as phong
from .spectral import SpectralTable as SpectralTable
from .spectral import spectral_table as spectral_table
from .table import PhongTable as PhongTable
from .table import phong_table as phong_table

__all__ = [
    "MAX_EXPONENT",
    "PhongTable",
    "PrefilteredChain",
    "SpectralTable",
    "blinn_phong",
    "blinn_phong_at",
    "chain",
    "gloss_exponents",
    "irradiance",
    "irradiance_at",
    "level_size",
    "phong",
    "phong_at",
    "phong_table",
    "spectral",
    "spectral_table",
]
