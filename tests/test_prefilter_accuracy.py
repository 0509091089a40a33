"""The fast Phong prefilter's accuracy guarantee, at exponents over its whole range.

README and :mod:`fresnelfit.prefilter`: every value of ``phong(..., method="fast")`` is within
``0.5e-5`` of the map's mean ``|L|`` plus ``0.5e-5`` of the value, for any exponent from 1 to
``1e4``.  Checked here against the definition evaluated in float64 NumPy, written from scratch:

``P(q) = sum_i Omega_i L_i max(0, q . d_i)^s / sum_i Omega_i max(0, q . d_i)^s``

over every texel ``i``, with the map's texel directions normalized in float64 and the exact
solid angles.  The tolerance *is* the guarantee (no slack added).  Measured on these maps (seed
0, 6 x 64^2, all texels): largest error over ``mean + |P|`` 1.6e-6 (s = 10 and 1000), at most
1.5e-6 elsewhere; before the fix (1 - cos in float32 below s = 2500, long float32 sums):
9e-6 at s = 1, 8e-6 at s = 100, 5e-5 at s = 645, 7e-5 at s = 1000, 1.2e-4 at s = 2048.

The maps are random high-dynamic-range cubes: texels ``u^8`` for uniform ``u`` (8 decades) and
one "sun" texel holding about 99% of the energy, the case where both truncation and float32
summation are most fragile.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from fresnel_reference import PhongReference as Reference
from hypothesis import given, settings
from hypothesis import strategies as st

from fresnelfit import envmap as E
from fresnelfit import prefilter as P
from fresnelfit.prefilter import _lobes

GUARANTEE = 0.5e-5
#: The issue's list: integers over the whole range, 645 and 761 (where the old code held) and
#: 2048 (where it did not), plus fractional exponents (another code path: a polynomial for c^f).
EXPONENTS = [1.0, 10.0, 100.0, 645.0, 761.0, 1000.0, 2048.0, 3000.0, 5000.0, 1e4]
FRACTIONAL = [0.5, 1.5, 37.7, 760.2, 2047.5, 4321.25]


def hdr_cube(n: int, seed: int) -> E.CubeMap:
    rng = np.random.default_rng(seed)
    x = rng.random((6, n, n, 3)) ** 8
    omega = E.CubeMap._solid_angles(n, n)
    sun = np.unravel_index(rng.integers(6 * n * n), (6, n, n))
    x[sun] = 100 * x.mean() * 4 * np.pi / omega[sun]  # 100x the rest of the map's energy
    return E.CubeMap(x.astype(np.float32))


def errors(m, ref, s, targets=None):
    """``|fast - definition| / (mean |L| + |definition|)`` at every texel (or ``targets``)."""
    got = np.asarray(P.phong(m, s, method="fast").levels[0], np.float64).reshape(-1, m.channels)
    q = np.asarray(m.texel_directions()).reshape(-1, 3)
    if targets is not None:
        got, q = got[targets], q[targets]
    want = ref(q, s)
    return np.abs(got - want) / (ref.mean + np.abs(want))


def some_texels(ref, n, seed):
    """``n`` random texels plus the 256 nearest the sun (where values and errors are largest)."""
    sun = np.argmax(ref.radiance[:, 0])
    near = np.argsort(-(ref.d @ ref.d[sun]))[:256]
    rand = np.random.default_rng(seed).choice(len(ref.d), n, replace=False)
    return np.unique(np.concatenate([near, rand]))


@pytest.fixture(scope="module")
def cube64():
    m = hdr_cube(64, seed=0)
    return m, Reference(m)


@pytest.mark.parametrize("s", EXPONENTS + FRACTIONAL)
def test_guarantee_on_a_64_cube(cube64, s):
    m, ref = cube64
    # 2560 of the 24576 texels (the reference costs 24576 texels per target): the old code
    # broke the bound on up to 4% of all texels at some exponent, ~100 of these.
    e = errors(m, ref, s, some_texels(ref, 2304, seed=1))
    assert e.max() <= GUARANTEE, f"s={s}: max error {e.max():.3g} x (mean + |P|)"


@pytest.mark.slow
# (each ~25 s: 24576^2 float64 reference terms; s = 2048 is covered on 2304 texels above and
# on every texel of the 128 cube below, and passed here once before the suite was trimmed)
@pytest.mark.parametrize("s", [1e4])
def test_guarantee_on_every_texel_of_a_64_cube(cube64, s):
    m, ref = cube64
    e = errors(m, ref, s)
    assert e.max() <= GUARANTEE, f"s={s}: max error {e.max():.3g} x (mean + |P|)"


@pytest.mark.slow
def test_guarantee_on_a_128_cube():
    m = hdr_cube(128, seed=2)
    ref = Reference(m)
    texels = some_texels(ref, 1792, seed=3)
    worst = {}
    # The widest lobe and 2048 (where the old code broke the bound on 7% of this size's
    # values): every exponent costs a plan, a compilation and a float64 reference over 98304
    # texels, and the 64^2 tests above cover all sixteen.
    for s in (1.0, 2048.0):
        worst[s] = float(errors(m, ref, s, texels).max())
    print({s: f"{e:.2g}" for s, e in worst.items()})
    bad = {s: e for s, e in worst.items() if e > GUARANTEE}
    assert not bad, f"errors above the guarantee: {bad}"


@pytest.mark.slow
@settings(max_examples=4, deadline=None)
@given(st.floats(0.0, 4.0), st.integers(0, 2**16))
def test_guarantee_at_random_exponents(log10_s, seed):
    # Exponents log-uniform over [1, 1e4] on a 6 x 32^2 cube (each exponent is a new plan and
    # compilation, hence few examples); every texel.
    m = hdr_cube(32, seed)
    s = float(10.0**log10_s)
    e = errors(m, Reference(m), s)
    assert e.max() <= GUARANTEE, f"s={s}: max error {e.max():.3g}"


def test_out_of_range_exponents_are_refused():
    m = hdr_cube(8, seed=0)
    for s in (1e4 * (1 + 1e-6), 1e5, np.inf, np.nan, 0.0, -2.0):
        with pytest.raises(ValueError, match="exponent"):
            P.phong(m, s)
    assert P.MAX_EXPONENT == _lobes.MAX_EXPONENT == 1e4


@pytest.mark.parametrize("s", [1.0, 7.0, 64.0, 760.2, 2048.0, 1e4])
def test_weights_are_accurate_to_float32(s):
    # The engine's weights c^s (relative to the peak) against float64, for float32 directions
    # that are not exactly unit (the map's own).  Relative error <= 1e-6 where w >= e^-1 and
    # 4e-6 down to e^-5 (measured 7e-7 and 3e-6), 2e-5 down to e^-10 (small terms matter
    # less); plus an absolute 3e-7 of the peak for wide lobes near the horizon, where c -> 0
    # and c itself is known to float32's spacing near 1 (~6e-8, times a few roundings).
    rng = np.random.default_rng(int(s))
    q = rng.normal(size=(64, 3))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    x_max = min(1.0, 12.0 / s)
    # sources scattered around each target, most of them within the cap of weight e^-12
    axis = q[:, None, :] + rng.normal(size=(64, 400, 3)) * np.sqrt(x_max) * 0.8
    d = (axis / np.linalg.norm(axis, axis=-1, keepdims=True)).reshape(-1, 3)
    q32 = (q * (1 + rng.normal(size=(64, 1)) * 6e-8)).astype(np.float32)
    d32 = d.astype(np.float32)
    q64 = q32.astype(np.float64) / np.linalg.norm(q32.astype(np.float64), axis=1, keepdims=True)
    d64 = d32.astype(np.float64) / np.linalg.norm(d32.astype(np.float64), axis=1, keepdims=True)
    c = q64 @ d64.T
    t = np.where(c > 0, -s * np.log(np.where(c > 0, c, 1)), np.inf)  # -log w
    ref = np.exp(-np.minimum(t, 80))
    mode = _lobes._mode(s, float(1 - np.exp(-12.0 / s)), 0.0)
    sh = np.ones(64, np.float32) if mode[0] == "power" else np.zeros(64, np.float32)
    qd = _lobes._with_norms(q32, 0.5)
    dd = tuple(jnp.asarray(col) for col in _lobes._with_norms(d32, 1.0).T)
    w = np.asarray(jax.jit(lambda a, b: _lobes._weights(a, b, dd, s, mode))(qd, sh), np.float64)
    err = np.abs(w - ref)
    for t_max, tol in ((1, 1e-6), (5, 4e-6), (10, 2e-5)):
        band = t <= t_max
        assert band.sum() > 100
        excess = err[band] - (tol * ref[band] + 3e-7)
        assert excess.max() <= 0, (s, t_max, (err[band] / ref[band]).max())
