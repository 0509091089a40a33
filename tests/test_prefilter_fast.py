"""The fast prefilter against an independent float64 NumPy evaluation of the definition.

The reference is the module docstring's sum, written here from scratch in float64:
``P(q) = sum_i Omega_i L_i max(0, q . d_i)^s / sum_i Omega_i max(0, q . d_i)^s`` over every
texel, with the directions and exact solid angles the maps report.  The acceptance bound is
issue 4's: relative error <= 1e-3 wherever the reference exceeds 1% of the map's mean, and
absolute error <= 1e-5 of the mean elsewhere.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fresnelfit import envmap as E
from fresnelfit import prefilter as P
from fresnelfit.envmap.convert import _build
from fresnelfit.prefilter import _lobes

KINDS = ["latlong", "cube", "dual_paraboloid", "sphere", "hemisphere"]
EXPONENTS = [1.0, 1.5, 7.3, 64.0, 63.5, 760.2, 2048.0, 1e4]


def reference(m, targets, s, view=None):
    """The definition in float64 (``view``: Blinn-Phong half vectors instead of ``d``)."""
    d = np.asarray(m.texel_directions(), np.float64).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    omega = np.asarray(m._solid_angles(*m.resolution), np.float64).reshape(-1)
    radiance = np.asarray(m.levels[0], np.float64).reshape(-1, m.channels)
    if view is not None:
        h = d + np.asarray(view, np.float64) / np.linalg.norm(view)
        d = h / np.linalg.norm(h, axis=1, keepdims=True)
    q = np.asarray(targets, np.float64).reshape(-1, 3)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    c = q @ d.T
    logw = np.where(c > 0, s * np.log(np.where(c > 0, c, 1)), -np.inf) + np.log(
        np.where(omega > 0, omega, 1e-300)
    )
    logw[:, omega == 0] = -np.inf
    w = np.exp(logw - logw.max(axis=1, keepdims=True))
    return (w @ radiance) / w.sum(axis=1, keepdims=True)


def mean_abs(m):
    omega = np.asarray(m._solid_angles(*m.resolution), np.float64)
    return np.einsum("lhw,lhwc->c", omega, np.abs(np.asarray(m.levels[0], np.float64))) / (
        omega.sum()
    )


def assert_meets_bound(got, want, mean, what=""):
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    err = np.abs(got - want)
    big = want > 0.01 * mean
    rel = err[big] / want[big]
    small = (err / mean)[~big]
    assert rel.size == 0 or rel.max() <= 1e-3, f"{what}: max relative error {rel.max():.3g}"
    assert small.size == 0 or small.max() <= 1e-5, f"{what}: abs error {small.max():.3g} x mean"


def hdr_map(kind, n, seed=0):
    """A high-dynamic-range random map (texels spanning ~8 decades) with one 'sun' texel
    holding ~1e5 x the mean: the case where skipping far texels is most dangerous."""
    rng = np.random.default_rng(seed)
    m = E.from_function(kind, lambda d: jnp.ones((*d.shape[:-1], 2)), n)
    x = rng.random(m.levels[0].shape) ** 8
    omega = m._solid_angles(*m.resolution)
    flat = np.flatnonzero(omega.reshape(-1) > 0)
    sun = flat[rng.integers(len(flat))]
    x.reshape(-1, 2)[sun] = 1e5 * x.mean() * 4 * np.pi / omega.reshape(-1)[sun] / 1e3
    return _build(type(m), jnp.asarray(x, jnp.float32), m.rotation)


@pytest.fixture(scope="module", params=KINDS)
def hdr(request):
    return hdr_map(request.param, 16)


@pytest.mark.parametrize("s", EXPONENTS)
def test_fast_phong_meets_the_bound_on_every_texel(hdr, s):
    # Every texel, including those outside a disk map's domain (they hold the field
    # continued past the rim).
    got = P.phong(hdr, s, method="fast").levels[0]
    want = reference(hdr, hdr.texel_directions(), s).reshape(got.shape)
    assert_meets_bound(got, want, mean_abs(hdr), f"{hdr.kind} s={s}")


def test_fast_phong_at_lower_target_resolution(hdr):
    # Chain levels: targets on a coarser grid than the sources (no texel coincides).
    res = (4, 8) if hdr.kind == "latlong" else 4
    for s in (5.3, 104.0, 1e4):
        got = P.phong(hdr, s, size=res, method="fast")
        want = reference(hdr, got.texel_directions(), s).reshape(got.levels[0].shape)
        assert_meets_bound(got.levels[0], want, mean_abs(hdr), f"{hdr.kind} s={s}")


def test_cube_seams_and_corners_at_32():
    # cmft's per-face box truncation errs by up to 28% at edges and corners; here every
    # texel, seams and corners included, meets the bound, with truncation actually at work.
    m = hdr_map("cube", 32, seed=3)
    for s in (40.0, 300.0):
        got = P.phong(m, s, method="fast").levels[0]
        want = reference(m, m.texel_directions(), s).reshape(got.shape)
        assert_meets_bound(got, want, mean_abs(m), f"s={s}")
        edge = np.zeros((32, 32), bool)
        edge[[0, -1], :] = edge[:, [0, -1]] = True
        rel = np.abs(np.asarray(got) - want)[:, edge] / np.maximum(want[:, edge], 1e-30)
        assert np.median(rel) < 1e-5  # float32 sums, not truncation


def test_fast_and_brute_agree_and_truncation_pays():
    m = hdr_map("cube", 32, seed=1)
    fast = P.phong(m, 500.0, method="fast").levels[0]
    brute = P.phong(m, 500.0, method="brute").levels[0]
    assert_meets_bound(fast, brute, mean_abs(m), "fast vs brute")
    plan = P._phong_plan(type(m), (32, 32), (32, 32), 500.0)
    assert plan.pairs < 0.25 * plan.pairs_brute  # the caps hold a few % of the sphere


def test_white_furnace_is_exact_for_the_fast_method():
    for kind in KINDS:
        m = E.from_function(kind, lambda d: jnp.full((*d.shape[:-1], 1), 2.5), 16)
        for s in (1.0, 33.3, 1e4):
            np.testing.assert_allclose(P.phong(m, s, method="fast").levels[0], 2.5, rtol=2e-6)


def test_methods_and_traced_exponents():
    m = hdr_map("cube", 8)
    # auto falls back to brute force under a traced exponent and agrees with fast.
    f = jax.jit(lambda s: P.phong(m, s).levels[0])
    assert_meets_bound(f(30.0), P.phong(m, 30.0).levels[0], mean_abs(m), "jit")
    with pytest.raises(ValueError, match="concrete scalar exponent"):
        jax.jit(lambda s: P.phong(m, s, method="fast").levels[0])(30.0)
    with pytest.raises(ValueError, match="method must be one of"):
        P.phong(m, 30.0, method="cmft")
    with pytest.raises(ValueError, match="exponent must be finite and > 0"):
        P.phong(m, -1.0)
    # A concrete exponent inside a caller's jit (traced map): still the fast method, also when
    # its plan is first made there (a size used nowhere else; the plan outlives the trace).
    m10 = hdr_map("cube", 10)
    fast_in_jit = eqx.filter_jit(lambda x: P.phong(x, 31.0, method="fast").levels[0])
    inside = fast_in_jit(m10)
    np.testing.assert_allclose(inside, P.phong(m10, 31.0).levels[0], rtol=1e-6)
    np.testing.assert_allclose(fast_in_jit(m10), inside, rtol=0)
    # The fast method is linear in the map, hence differentiable in it.
    g = jax.grad(lambda x: P.phong(x, 30.0).levels[0].sum())(m)
    assert np.all(np.isfinite(np.asarray(g.levels[0])))


def test_phong_at_gradient_matches_float64_differences():
    m = hdr_map("cube", 16, seed=2)
    d = np.random.default_rng(7).normal(size=(6, 3))
    for s in (2.0, 50.0, 200.0, 3000.0, 1e4):
        g = float(jax.grad(lambda e: P.phong_at(m, d, e).sum())(s))
        h = s * 1e-4
        fd = (reference(m, d, s + h).sum() - reference(m, d, s - h).sum()) / (2 * h)
        value = reference(m, d, s).sum()
        # The float64 difference quotient is exact to ~1e-8 relative (step s 1e-4, central).
        # float32 sums on the JAX side: measured within 2e-5 relative at every s here.  Floor:
        # a unit change of s changes the value by ~ s g, resolved to 1e-6 of the value.
        assert abs(g - fd) <= 2e-4 * abs(fd) + 1e-6 * value / s, (s, g, fd)


def test_blinn_phong_fast_matches_the_definition():
    m = hdr_map("cube", 16, seed=4)
    view = np.array([0.3, 0.4, 0.866])
    for s in (10.0, 200.0):
        fast = P.blinn_phong(m, s, view, method="fast").levels[0]
        want = reference(m, m.texel_directions(), s, view=view).reshape(fast.shape)
        assert_meets_bound(fast, want, mean_abs(m), f"s={s}")
        brute = P.blinn_phong_at(m, m.texel_directions(), s, view)
        assert_meets_bound(brute, want, mean_abs(m), f"brute s={s}")


def test_blinn_phong_peaks_at_the_half_vector():
    # A small light in direction l seen from v: the prefiltered map is brightest at n = h.
    light = np.array([1.0, 0.2, 0.1]) / np.linalg.norm([1.0, 0.2, 0.1])
    view = np.array([0.0, 0.0, 1.0])
    lights = [E.DiskLight(light, np.radians(2.0), (1.0,))]
    m = E.draw_lights("cube", 32, lights)
    b = P.blinn_phong(m, 400.0, view, size=32)
    # Rotated copies of the view give different maps: the view dependence made concrete.
    other = P.blinn_phong(m, 400.0, np.array([0.0, 1.0, 0.0]), size=32)
    assert not np.allclose(b.levels[0], other.levels[0], atol=1e-3)
    h = (light + view) / np.linalg.norm(light + view)
    dirs = np.asarray(b.texel_directions()).reshape(-1, 3)
    best = dirs[np.argmax(np.asarray(b.levels[0]).reshape(-1))]
    assert np.degrees(np.arccos(np.clip(best @ h, -1, 1))) < 3.0  # within ~1 texel (2.8 deg)


def test_plan_bookkeeping():
    tiles = _lobes.tile_grid(2, 5, 6, 4)
    assert tiles.shape == (2 * 2 * 2, 16)
    assert sorted(tiles[tiles >= 0].tolist()) == list(range(60))


def test_plans_are_kept_in_the_cache_folder_and_read_back(tmp_path, monkeypatch):
    """A plan made in one process is read back by the next (here: after clearing the
    in-process cache) from FRESNELFIT_CACHE_DIR/plans, gives the same map, and a damaged or
    missing file is planned again; with the cache off nothing is written."""
    m = E.resample(E.LatLong(jnp.ones((8, 16, 1))), "cube", 8, supersample=1)
    m = _build(E.CubeMap, m.levels[0] * jnp.arange(1.0, 9.0)[None, :, None, None], np.eye(3))
    monkeypatch.setenv("FRESNELFIT_CACHE_DIR", str(tmp_path))
    P._phong_plan.cache_clear()
    first = np.asarray(P.phong(m, 37.5, method="fast").levels[0])
    files = sorted((tmp_path / "plans").glob("phong-*.npz"))
    assert len(files) == 1
    made = P._phong_plan(E.CubeMap, (8, 8), (8, 8), 37.5)
    name = files[0].stem
    read = _lobes.parse_plan(files[0].read_bytes(), name)
    assert read is not None and read.mode == made.mode and read.pairs == made.pairs
    for a, b in zip(
        (read.src_tiles, read.tile_dirs, *(x for bk in read.buckets for x in vars(bk).values())),
        (made.src_tiles, made.tile_dirs, *(x for bk in made.buckets for x in vars(bk).values())),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)
    P._phong_plan.cache_clear()
    np.testing.assert_array_equal(np.asarray(P.phong(m, 37.5, method="fast").levels[0]), first)
    files[0].write_bytes(b"not a plan")  # damaged: planned again and rewritten
    assert _lobes.parse_plan(files[0].read_bytes(), name) is None
    P._phong_plan.cache_clear()
    np.testing.assert_array_equal(np.asarray(P.phong(m, 37.5, method="fast").levels[0]), first)
    assert _lobes.parse_plan(files[0].read_bytes(), name) is not None
    monkeypatch.setenv("FRESNELFIT_CACHE_DIR", "off")
    P._phong_plan.cache_clear()
    P.phong(m, 12.0, method="fast")
    assert len(list((tmp_path / "plans").glob("phong-*.npz"))) == 1
    P._phong_plan.cache_clear()
