"""The frequency-space Phong table (:mod:`fresnelfit.prefilter.spectral`) against independent
references.

* The band factors against their definition ``(s + 1) int_0^1 t^s P_l(t) dt`` by mpmath
  quadrature (not the recurrence the module uses), and their exponent derivative against
  mpmath's derivative of that integral.
* The tail bound against the tail summed term by term far beyond where the module stops.
* The table against the prefiltered value's definition evaluated in float64 NumPy over every
  texel (:class:`fresnel_reference.PhongReference`), on two real probes with suns (Blender's
  ``city``, whose sun holds most of its energy, and ``sunset``; tests/data), at the exponents
  of the issue the route serves; its exponent derivative against the same definition's.  The
  tolerance is the stated bound itself (``table.bound(s)``, proved in the module docstring,
  rounding included), with no slack; the bound is also checked to stay below the figure the
  module quotes for real probes (``QUOTED``).
"""

from __future__ import annotations

import collections
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest
from fresnel_reference import PhongReference

from fresnelfit import envmap as E
from fresnelfit import io as fio
from fresnelfit.prefilter import spectral as S

PROBES = Path(__file__).parent / "data" / "envmaps"
#: The issue's exponents that the frequency-space route serves (1 and 1e4 are below
#: MIN_EXPONENT and beyond MAX_BANDS: refused, tested below).
EXPONENTS = [8.0, 64.0, 645.0, 2048.0]


def _factor_mp(s, band):
    return (s + 1) * mpmath.quad(lambda t: t**s * mpmath.legendre(band, t), [0, 1])


@pytest.mark.parametrize("s", [4.0, 10.3, 100.0, 645.0])
def test_band_factors_are_the_lobe_legendre_integrals(s):
    mpmath.mp.dps = 30
    bands = 12
    got = np.asarray(S.band_factors(jnp.float32(s), bands), np.float64)
    want = np.array([float(_factor_mp(mpmath.mpf(s), b)) for b in range(bands + 1)])
    # float32 recurrence: about 2 l roundings of 6e-8 each, relative to Lambda_l (<= 1).
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-6)
    d = np.asarray(jax.jacfwd(lambda x: S.band_factors(x, bands))(jnp.float32(s)))
    dwant = np.array(
        [
            float(mpmath.diff(lambda x, b=b: _factor_mp(x, b), mpmath.mpf(s)))
            for b in range(bands + 1)
        ]
    )
    # d Lambda_l / ds is O(l^2 / s^2); float32 relative error about 2 l u of it.
    np.testing.assert_allclose(d, dwant, rtol=1e-4, atol=1e-9)


@pytest.mark.parametrize("s", [4.0, 7.5, 64.0, 1000.0])
def test_tail_bounds_the_tail(s):
    big = 400_000
    lam = np.empty(big + 1)
    lam[0], lam[1] = 1.0, (s + 1) / (s + 2)
    for l in range(2, big + 1):  # noqa: E741
        lam[l] = lam[l - 2] * (s - l + 2) / (s + l + 1)
    terms = (2 * np.arange(big + 1) + 1) * np.abs(lam)
    for bands in (S.bands_for(s), 10, 100):
        true = terms[bands + 1 :].sum()
        bound = S.tail(s, bands)
        assert true <= bound <= true * 1.05 + 1e-15, (bands, true, bound)


@pytest.fixture(scope="module", params=["city", "sunset"])
def probe(request):
    m = fio.read_envmap(PROBES / f"{request.param}.exr")
    return request.param, m, PhongReference(m)


def _lookups(ref, n=30, seed=0):
    """``n`` random directions and ``2 n / 3`` within about 3 degrees of the sun (the largest
    values, the largest cancellations of the bands and the bright texels' direct sums).  The
    float64 reference sums the probe's 524k texels per lookup: few lookups keep the file
    cheap, the sun's neighbourhood keeps them where the errors are largest."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 3))
    sun = ref.d[np.argmax(ref.radiance.sum(axis=1) * ref.omega)]
    near = sun + 0.05 * rng.normal(size=(2 * n // 3, 3))
    q = np.concatenate([q, near])
    return (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32)


@pytest.mark.parametrize("s", EXPONENTS)
def test_table_within_its_bound_on_real_probes(probe, s):
    name, m, ref = probe
    q = _lookups(ref)
    table = S.spectral_table(m, q, s / 1.25, s * 1.25)
    # At the exponent and near the top of the range the table was made for (where its bands
    # are only just enough), the error is within the bound, and the bound within QUOTED.
    for s2 in (s, s * 1.2):
        want = ref(q, s2)
        err = np.abs(np.asarray(table(s2), np.float64) - want)
        bound = np.asarray(table.bound(s2), np.float64)
        scale = ref.mean + np.abs(want)
        assert np.all(err <= bound), (name, s2, float((err / bound).max()))
        assert np.all(bound <= S.QUOTED * scale), (name, s2, float((bound / scale).max()))


@pytest.mark.parametrize("s", [8.0, 645.0])
def test_exponent_derivative_matches_the_definition(probe, s):
    name, m, ref = probe
    q = _lookups(ref, n=20)
    table = S.spectral_table(m, q, s / 1.25, s * 1.25)
    got = np.asarray(jax.jacfwd(table)(jnp.float32(s)), np.float64)
    want = ref.derivative(q, s)
    # The reference's analytic derivative against its own central differences (step 1e-3 s,
    # truncation error of order h^2 times the third derivative, far below the tolerance).
    h = 1e-3 * s
    fd = (ref(q, s + h) - ref(q, s - h)) / (2 * h)
    np.testing.assert_allclose(want, fd, rtol=1e-4, atol=1e-9 * ref.mean.max())
    # dP/ds of a lobe of width 1/sqrt(s) is about (mean + |P|) / s; the table's derivative
    # comes from the same bands and bright texels as its values (its own custom JVP), so its
    # error is of the order of the values' bound over s: asserted at 1e-4 of (mean + |P|) / s.
    scale = (ref.mean + np.abs(ref(q, s))) / s
    worst = float((np.abs(got - want) / scale).max())
    assert worst <= 1e-4, (name, worst)


def test_ranges_the_route_does_not_serve_are_refused(probe):
    _, m, ref = probe
    q = _lookups(ref, n=4)
    with pytest.raises(ValueError, match="range"):
        S.spectral_table(m, q, 1.0, 2.0)
    with pytest.raises(ValueError, match="bands"):
        S.spectral_table(m, q, 5000.0, 1e4)
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="bands must be a non-negative integer"):
            S.tail(10.0, bad)
        with pytest.raises(ValueError, match="bands must be a non-negative integer"):
            S.band_factors(10.0, bad)


def test_tables_are_kept_by_content(probe, monkeypatch):
    _, m, ref = probe
    q = _lookups(ref, n=6)
    a = S.spectral_table(m, q, 50.0, 100.0)
    assert S.spectral_table(m, q, 50.0, 100.0) is a  # the same inputs: the kept table
    # Another map (one texel changed), other lookups or another range: made anew.
    other = eqx.tree_at(lambda e: e.levels, m, (m.levels[0].at[0, 0, 0, 0].add(1.0),))
    for args in ((other, q, 50.0, 100.0), (m, q[::-1], 50.0, 100.0), (m, q, 50.0, 120.0)):
        assert S.spectral_table(*args) is not a
    # A kept table is what a fresh one is.
    monkeypatch.setattr(S, "KEEP", 0)
    fresh = S.spectral_table(m, q, 50.0, 100.0)
    assert fresh is not a
    np.testing.assert_array_equal(np.asarray(fresh(70.0)), np.asarray(a(70.0)))


def test_prepare_makes_the_maps_part_ahead_and_errors_surface_in_the_table(probe, monkeypatch):
    """``prepare`` (a fit calls it before rasterizing) makes the map's part on another
    thread; the table that follows uses it and is the table made without it; a range the
    route refuses is refused at once; an error of the work is raised by the table's call,
    and a failed part is not kept."""
    _, m, ref = probe
    q = _lookups(ref, n=6)
    monkeypatch.setattr(S, "_KEPT", collections.OrderedDict())
    monkeypatch.setattr(S, "_PARTS", collections.OrderedDict())
    made = []
    real = S._map_part
    monkeypatch.setattr(S, "_map_part", lambda *a: made.append(a[2:]) or real(*a))
    S.prepare(m, 40.0, 90.0)
    S.prepare(m, 40.0, 90.0)  # already under way: nothing more
    table = S.spectral_table(m, q, 40.0, 90.0)
    assert made == [(40.0, 90.0, S.bands_for(40.0, 90.0))]
    monkeypatch.setattr(S, "_PARTS", collections.OrderedDict())
    monkeypatch.setattr(S, "_KEPT", collections.OrderedDict())
    alone = S.spectral_table(m, q, 40.0, 90.0)  # made here, on this thread
    assert len(made) == 2
    for a, b in zip(jax.tree.leaves(table), jax.tree.leaves(alone), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match="exponent"):
        S.prepare(m, 1.0, 2.0)

    def broken(*a):
        raise MemoryError("no room for the coefficients")

    monkeypatch.setattr(S, "_map_part", broken)
    S.prepare(m, 45.0, 90.0)  # returns at once
    with pytest.raises(MemoryError, match="no room"):
        S.spectral_table(m, q, 45.0, 90.0)
    monkeypatch.setattr(S, "_map_part", real)
    assert S.spectral_table(m, q, 45.0, 90.0).num_bands == S.bands_for(45.0, 90.0)


def test_table_on_a_cube_map_within_its_bound(probe):
    """Maps other than lat-long are summed texel by texel (no shared rows): the same bound."""
    _, m, _ = probe
    cube = E.resample(m, "cube", 32, supersample=2)
    ref = PhongReference(cube)
    q = _lookups(ref)
    table = S.spectral_table(cube, q, 50.0, 100.0)
    want = ref(q, 70.0)
    err = np.abs(np.asarray(table(70.0), np.float64) - want)
    bound = np.asarray(table.bound(70.0), np.float64)
    assert np.all(err <= bound), float((err / bound).max())
    assert np.all(bound <= S.QUOTED * (ref.mean + np.abs(want)))
