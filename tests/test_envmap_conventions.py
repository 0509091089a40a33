"""Lat-long grid conventions of other renderers (issue 11), against references written here.

``LatLong(image, convention=...)``: "fresnelfit" (half-texel centres), "mitsuba" (Mitsuba 3's
``envmap`` emitter: columns ``x = u W - 1/2`` periodic, rows ``y = v (H - 1)`` clamped) and
"openexr" (OpenEXR's ImfEnvmap: ``x = u (W - 1)``, ``y = v (H - 1)``, the seam stored twice).
The references below are float64 NumPy, written from those definitions alone.
"""

from __future__ import annotations

import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fresnelfit import envmap as E
from fresnelfit import io

DATA = Path(__file__).parent / "data" / "envmaps"
CONVENTIONS = ("fresnelfit", "mitsuba", "openexr")


def unit(n, seed):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def uv(d):
    """fresnelfit's (u, v) of directions, float64 (the same for every convention)."""
    d = np.asarray(d, np.float64)
    u = np.mod(np.arctan2(d[:, 0], -d[:, 2]) / (2 * np.pi), 1.0)
    v = np.arccos(np.clip(d[:, 1] / np.linalg.norm(d, axis=1), -1, 1)) / np.pi
    return u, v


def mitsuba_reference(img, d):
    """Mitsuba 3's envmap lookup, float64: bilinear, x = u W - 1/2 periodic, y = v (H - 1)."""
    img = np.asarray(img, np.float64)
    h, w = img.shape[:2]
    u, v = uv(d)
    x = u * w - 0.5
    x0 = np.floor(x)
    fx = (x - x0)[:, None]
    j0 = x0.astype(int) % w
    j1 = (j0 + 1) % w
    y = v * (h - 1)
    i0 = np.clip(np.floor(y).astype(int), 0, h - 2)
    fy = np.clip(y - i0, 0, 1)[:, None]
    i1 = i0 + 1
    top = img[i0, j0] * (1 - fx) + img[i0, j1] * fx
    bottom = img[i1, j0] * (1 - fx) + img[i1, j1] * fx
    return top * (1 - fy) + bottom * fy


def test_mitsuba_lookup_matches_numpy_reference():
    rng = np.random.default_rng(0)
    img = rng.random((9, 16, 3)).astype(np.float32)
    m = E.LatLong(img, convention="mitsuba")
    special = [
        [0, 1, 0],  # the poles: u = 1/2 there (atan2(0, -0) = pi), row 0 / row H - 1 only
        [0, -1, 0],
        [1e-3, 1, 0],
        [0, -1, 1e-3],
        [0, 0, -1],  # the seam, u = 0: columns W - 1 and 0 half each
        [-1e-4, 0.3, -1],  # just before the seam (u -> 1): wraps to column 0
        [1e-4, -0.3, -1],
        [1, 0, 0],
    ]
    d = np.concatenate([unit(3000, 1), np.asarray(special, np.float64)])
    got = np.asarray(m.sample(d.astype(np.float32)), np.float64)
    want = mitsuba_reference(img, d.astype(np.float32))
    # float32: u, v carry ~1e-7 relative error, i.e. <= 16 * 1e-7 of a texel, times a texel
    # difference <= 1; the blend itself rounds at ~1e-7.  2e-5 leaves a margin of 10x.
    np.testing.assert_allclose(got, want, atol=2e-5, rtol=0)
    # the pole rows are read on their own: +Y is row 0 (columns 7 and 8 at u = 1/2)
    np.testing.assert_allclose(got[-8], (img[0, 7] + img[0, 8]) / 2, atol=1e-6)
    np.testing.assert_allclose(got[-7], (img[-1, 7] + img[-1, 8]) / 2, atol=1e-6)
    np.testing.assert_allclose(got[-4], (img[4, 15] + img[4, 0]) / 2, atol=1e-6)


def consistent_image(conv, shape, seed=0):
    """Random texels, with one value per pole row on the pole-aligned grids (a pole is one
    direction) and equal seam columns for OpenEXR's (one longitude)."""
    img = np.random.default_rng(seed).random((*shape, 2)).astype(np.float32)
    if conv != "fresnelfit":
        img[0] = img[0, 0]
        img[-1] = img[-1, 0]
    if conv == "openexr":
        img[:, -1] = img[:, 0]
    return img


@pytest.mark.parametrize("conv", CONVENTIONS)
def test_sample_at_texel_directions_returns_the_texel(conv):
    shape = (8, 16) if conv == "fresnelfit" else (9, 17)
    img = consistent_image(conv, shape)
    m = E.LatLong(img, convention=conv)
    d = np.asarray(m.texel_directions()).reshape(-1, 3)
    tex = img.reshape(-1, 2)
    np.testing.assert_array_equal(m.sample(d, filter="nearest"), tex)
    np.testing.assert_allclose(m.sample(d), tex, atol=2e-6)  # bilinear weights ~(1, 0)
    u, v = uv(d)
    if conv != "fresnelfit":
        dd = np.asarray(m.texel_directions())[0]
        np.testing.assert_array_equal(dd[0], np.broadcast_to([0.0, 1.0, 0.0], dd[0].shape))
        np.testing.assert_array_equal(dd[-1], np.broadcast_to([0.0, -1.0, 0.0], dd[-1].shape))
        np.testing.assert_allclose(v.reshape(shape)[:, 0], np.arange(9) / 8, atol=1e-6)
    if conv == "openexr":  # columns on the seam: u = j / (W - 1)
        cols = np.mod(u.reshape(shape)[4], 1.0)
        np.testing.assert_allclose(cols[:-1], np.arange(16) / 16, atol=1e-6)
        assert cols[-1] == cols[0]
    # rotated maps: the same, in the world frame
    c, s = math.cos(0.7), math.sin(0.7)
    r = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    mr = E.LatLong(img, convention=conv, rotation=r)
    dr = np.asarray(mr.texel_directions()).reshape(-1, 3)
    np.testing.assert_array_equal(mr.sample(dr, filter="nearest"), tex)


def voronoi_solid_angles(h, w, conv):
    """Each texel's solid angle by a 1-D midpoint rule over the points nearest to it (its cell),
    float64: rows on ``i / (H - 1)`` or ``(i + 1/2) / H``; columns ``(j + 1/2) / W`` (periodic)
    or ``j / (W - 1)`` (OpenEXR's, not periodic: the seam columns get half cells)."""
    n = 720720  # divisible by every 2 (H - 1), W, 2 (W - 1) used: cell edges fall on bins
    c = (np.arange(n) + 0.5) / n
    rows = np.arange(h) / (h - 1) if conv != "fresnelfit" and h > 1 else (np.arange(h) + 0.5) / h
    i = np.argmin(np.abs(c[:, None] - rows[None, :]), axis=1)
    band = np.bincount(i, weights=np.sin(np.pi * c) * np.pi / n, minlength=h)
    if conv == "openexr" and w > 1:
        j = np.argmin(np.abs(c[:, None] - (np.arange(w) / (w - 1))[None, :]), axis=1)
    else:
        j = np.floor(c * w).astype(int)  # nearest centred position, periodic
    width = np.bincount(j, weights=np.full(n, 2 * np.pi / n), minlength=w)
    return band[:, None] * width[None, :]


@pytest.mark.parametrize("conv", CONVENTIONS)
@pytest.mark.parametrize("shape", [(9, 16), (5, 7), (2, 3), (1, 1)])
def test_solid_angles_are_exact_cell_integrals(conv, shape):
    exact = E.LatLong._solid_angles(*shape, convention=conv)[0]
    assert abs(exact.sum() - 4 * np.pi) < 1e-12
    np.testing.assert_allclose(exact, voronoi_solid_angles(*shape, conv), rtol=1e-9, atol=1e-12)
    m = E.LatLong(np.ones((*shape, 1)), convention=conv)
    np.testing.assert_allclose(m.solid_angles()[0], exact, rtol=1e-6)
    np.testing.assert_array_equal(m._solid_angles(*shape), exact[None])  # the instance's grid
    np.testing.assert_allclose(float(m.mean_radiance()[0]), 1.0, rtol=1e-6)


def test_openexr_file_read_natively_and_agrees_with_the_resampled_read():
    path = DATA / "StageEnvLatLong.exr"
    raw, _ = io.read_exr(path)
    native = io.read_envmap(path, convention="openexr")
    assert native.convention == "openexr"
    np.testing.assert_array_equal(np.asarray(native.image), raw)  # no resampling at all
    default = io.read_envmap(path)
    assert default.convention == "fresnelfit"
    d = unit(20000, 2).astype(np.float32)
    a, b = np.asarray(native.sample(d)), np.asarray(default.sample(d))
    # Both lookups are convex combinations of the file's pixels within two texels of the
    # point (the resampled read interpolates linearly between neighbours): their difference
    # is at most the pixels' range there (seam and float32 rounding aside).
    h, w = raw.shape[:2]
    u, v = uv(d)
    y0, x0 = np.floor(v * (h - 1)).astype(int), np.floor(u * (w - 1)).astype(int)
    off = np.arange(-2, 4)
    rows = np.clip(y0[:, None] + off, 0, h - 1)
    cols = np.mod(x0[:, None] + off, w - 1)  # the seam column is stored twice
    win = raw[rows[:, :, None], cols[:, None, :]]  # [N, 6, 6, 3]
    lo, hi = win.min(axis=(1, 2)), win.max(axis=(1, 2))
    slack = 1e-3 * np.abs(a) + 1e-5
    assert np.all(b >= lo - slack) and np.all(b <= hi + slack)
    assert np.all(np.abs(a - b) <= hi - lo + slack)
    # Away from the lights and edges (the pixels within two texels vary by < 10%: the capture
    # is noisy, ~8% over 6 x 6 pixels in its smoothest tenth) the difference is a fraction of
    # that variation.
    smooth = np.all(hi - lo < 0.1 * np.abs(a), axis=1)
    assert smooth.mean() > 0.05
    rel = np.abs(a - b)[smooth] / np.abs(a)[smooth]
    assert rel.max() < 0.05 and np.median(rel) < 5e-3
    np.testing.assert_allclose(native.mean_radiance(), default.mean_radiance(), rtol=1e-4)


def test_openexr_seam_is_continuous_for_wavylines():
    path = DATA / "WavyLinesLatLong.exr"
    raw, _ = io.read_exr(path)
    # The file's first and last columns are one longitude: equal to float16 rounding.
    np.testing.assert_allclose(raw[:, 0], raw[:, -1], rtol=1e-3, atol=1e-4)
    m = io.read_envmap(path, convention="openexr")
    np.testing.assert_array_equal(np.asarray(m.image), raw)
    theta = np.linspace(0.01, np.pi - 0.01, 400)
    eps = 1e-6
    for phi in (eps, -eps):  # just after / just before the seam (u = 0 at -Z)
        d = np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)], 1)
        vals = np.asarray(m.sample(d.astype(np.float32)))
        if phi > 0:
            after = vals
    np.testing.assert_allclose(after, vals, rtol=1e-3, atol=1e-4)


@pytest.mark.parametrize("conv", ["mitsuba", "openexr"])
@pytest.mark.parametrize("suffix", [".exr", ".hdr"])
def test_write_read_round_trip_keeps_the_convention(tmp_path, conv, suffix):
    img = consistent_image(conv, (8, 16), seed=3).repeat(2, axis=-1)[..., :3]
    m = E.LatLong(img, convention=conv)
    path = tmp_path / f"m{suffix}"
    io.write_envmap(path, m)
    back = io.read_envmap(path)
    assert back.convention == conv
    if suffix == ".exr":
        np.testing.assert_array_equal(np.asarray(back.image), img)  # float32: bit-exact
        header = io.read_exr(path)[1]
        assert header["fresnelfit_convention"] == conv
        assert ("envmap" in header) == (conv == "openexr")  # OpenEXR's own attribute
    else:
        np.testing.assert_allclose(np.asarray(back.image), img, atol=4e-3)  # RGBE: 8 bits
    # Asked for fresnelfit's grid, the file is resampled into it.
    assert io.read_envmap(path, convention="fresnelfit").convention == "fresnelfit"


def test_openexr_layout_and_plain_files(tmp_path):
    img = consistent_image("openexr", (8, 16), seed=4).repeat(2, axis=-1)[..., :3]
    m = E.LatLong(img, convention="openexr")
    io.write_envmap(tmp_path / "o.exr", m, layout="openexr_latlong")
    back = io.read_envmap(tmp_path / "o.exr")
    assert back.convention == "openexr"
    np.testing.assert_array_equal(np.asarray(back.image), img)
    # A file that declares no grid: taken as it is, in the grid asked for (e.g. Mitsuba's).
    io.write_hdr(tmp_path / "plain.hdr", img)
    plain = io.read_hdr(tmp_path / "plain.hdr")[0]
    mm = io.read_envmap(tmp_path / "plain.hdr", convention="mitsuba")
    assert mm.convention == "mitsuba"
    np.testing.assert_array_equal(np.asarray(mm.image), plain)
    # A Mitsuba map written as OpenEXR's layout comes back as a Mitsuba map (regridded twice).
    smooth = E.from_function("latlong", lambda d: 1 + 0.5 * d, (16, 32), convention="mitsuba")
    io.write_envmap(tmp_path / "s.exr", smooth, layout="openexr_latlong")
    s2 = io.read_envmap(tmp_path / "s.exr")
    assert s2.convention == "mitsuba"
    np.testing.assert_allclose(np.asarray(s2.image), np.asarray(smooth.image), atol=0.02)


def test_bad_conventions_raise(tmp_path):
    img = np.ones((4, 8, 3), np.float32)
    with pytest.raises(ValueError, match="convention must be one of"):
        E.LatLong(img, convention="pbrt")
    with pytest.raises(ValueError, match="convention"):
        E.from_function("latlong", lambda d: d, 4, convention="Mitsuba")
    with pytest.raises(ValueError, match="convention applies to latlong maps only"):
        E.from_function("cube", lambda d: d, 4, convention="mitsuba")
    with pytest.raises(ValueError, match="convention"):
        E.convert._build(E.CubeMap, np.ones((6, 2, 2, 1)), None, convention="openexr")
    io.write_envmap(tmp_path / "x.exr", E.LatLong(img))
    with pytest.raises(ValueError, match="convention must be one of"):
        io.read_envmap(tmp_path / "x.exr", convention="blender")
    io.write_envmap(tmp_path / "c.exr", E.from_function("cube", lambda d: d, 2))
    with pytest.raises(ValueError, match="lat-long maps only"):
        io.read_envmap(tmp_path / "c.exr", convention="openexr")


@pytest.mark.parametrize("conv", ["mitsuba", "openexr"])
def test_convention_is_kept_by_everything_that_builds_a_map(conv):
    m = E.LatLong(consistent_image(conv, (9, 17)), convention=conv)
    assert m.rotate(np.eye(3)).convention == conv
    assert m.with_mipmaps().convention == conv
    assert jax.tree.map(lambda x: x * 2, m).convention == conv
    assert eqx.tree_at(lambda t: t.levels, m, (m.levels[0] + 1,)).convention == conv
    assert jax.jit(lambda t: t)(m).convention == conv
    assert E.resample(m, "latlong", (5, 10)).convention == conv  # a lat-long src: its own
    assert E.resample(m, "latlong", 4, convention="fresnelfit").convention == "fresnelfit"
    assert E.resample(E.resample(m, "cube", 4), "latlong", 4).convention == "fresnelfit"
    assert E.convert._build(E.LatLong, jnp.zeros((1, 3, 4, 1)), None).convention == "fresnelfit"
    built = E.convert._build(E.LatLong, jnp.zeros((1, 3, 4, 1)), None, convention=conv)
    assert built.convention == conv


@pytest.mark.parametrize("conv", ["mitsuba", "openexr"])
def test_from_function_and_resample_use_the_grid(conv):
    f = lambda d: jnp.stack([1 + d[..., 0], 2 + d[..., 1] * d[..., 2]], -1)  # noqa: E731
    m = E.from_function("latlong", f, (9, 17), convention=conv)
    np.testing.assert_allclose(m.image, f(m.texel_directions()[0]), atol=1e-6)
    m2 = E.from_function("latlong", f, (9, 17), convention=conv, supersample=3)
    if conv == "openexr":  # both seam columns average the whole seam cell: equal
        np.testing.assert_array_equal(m2.image[:, 0], m2.image[:, -1])
    # a resampled smooth field is looked up the same in either grid
    src = E.from_function("latlong", f, (64, 128), supersample=2)
    dst = E.resample(src, "latlong", (33, 65), convention=conv)
    d = unit(500, 5).astype(np.float32)
    # bilinear reconstruction error of a 33 x 65 grid: h^2 / 8 |f''| with h = pi / 32 and
    # |f''| <= 2 (y z), ~2.4e-3 per axis, plus the source's own: 1e-2
    np.testing.assert_allclose(dst.sample(d), src.sample(d), atol=1e-2)


@pytest.mark.parametrize("conv", ["mitsuba", "openexr"])
def test_mip_levels_keep_the_poles_and_the_integral(conv):
    shape = (9, 16) if conv == "mitsuba" else (9, 17)
    img = consistent_image(conv, shape, seed=6)
    m = E.LatLong(img, convention=conv).with_mipmaps()
    want = [(9, 16), (5, 8), (3, 4), (2, 2), (1, 1)]
    if conv == "openexr":
        want = [(9, 17), (5, 9), (3, 5), (2, 3), (1, 2), (1, 1)]
    assert [lv.shape[1:3] for lv in m.levels] == want
    means = np.stack([np.asarray(m.mean_radiance(k)) for k in range(m.num_levels)])
    np.testing.assert_allclose(means, means[:1].repeat(len(means), 0), rtol=2e-6)
    for k, lv in enumerate(m.levels):
        lv = np.asarray(lv[0])
        if conv == "openexr":
            np.testing.assert_allclose(lv[:, 0], lv[:, -1], atol=1e-6)  # seam kept
        # lod = k reads level k in the same grid
        d = unit(200, k).astype(np.float32)
        np.testing.assert_allclose(
            m.sample(d, lod=float(k)), E.LatLong(lv, convention=conv).sample(d), atol=1e-6
        )
    c = E.LatLong(np.full((*shape, 1), 2.0), convention=conv).with_mipmaps(weighting="box")
    for lv in c.levels:
        np.testing.assert_allclose(lv, 2.0, rtol=1e-6)


@settings(max_examples=30, deadline=None)
@given(
    k=st.integers(0, 15),
    theta=st.floats(0.01, math.pi - 0.32),
    phi=st.floats(-10.0, 10.0),
    nearest=st.booleans(),
)
def test_mitsuba_columns_are_periodic(k, theta, phi, nearest):
    """Rolling the columns by k turns the field by k / W of a turn about +Y, seam included."""
    img = np.random.default_rng(7).random((9, 16, 2)).astype(np.float32)
    a = E.LatLong(img, convention="mitsuba")
    b = E.LatLong(np.roll(img, k, axis=1), convention="mitsuba")
    th = theta + np.linspace(0, 0.3, 8)
    ph = phi + np.linspace(0, 1, 8)

    def dirs(p):
        return np.stack([np.sin(th) * np.sin(p), np.cos(th), -np.sin(th) * np.cos(p)], -1)

    filt = "nearest" if nearest else "linear"
    va = np.asarray(a.sample(dirs(ph).astype(np.float32), filter=filt))
    vb = np.asarray(b.sample(dirs(ph + 2 * np.pi * k / 16).astype(np.float32), filter=filt))
    if nearest:  # a tie at a cell edge may round either way: compare away from them
        u = np.mod(ph / (2 * np.pi), 1.0) * 16
        far = np.abs(u - np.round(u)) > 1e-3
        np.testing.assert_array_equal(va[far], vb[far])
    else:
        np.testing.assert_allclose(va, vb, atol=2e-5)


@pytest.mark.parametrize("convention", ["mitsuba", "openexr"])
def test_prefiltering_uses_the_maps_own_grid(convention):
    # Phong prefiltering of a non-default grid, against the definition in float64 NumPy over
    # that grid's texel directions and exact solid angles; the fast and brute methods and the
    # irradiance keep the grid.
    from fresnelfit import prefilter as P

    img = np.random.default_rng(3).uniform(0.2, 2.0, (9, 16, 3)).astype(np.float32)
    m = E.LatLong(img, convention=convention)
    d = np.asarray(m.texel_directions(), np.float64).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    omega = np.asarray(m.solid_angles(), np.float64).reshape(-1)
    L = img.reshape(-1, 3).astype(np.float64)
    s = 12.0
    w = omega * np.maximum(d @ d.T, 0) ** s  # [target, source]
    expect = (w @ L) / w.sum(1, keepdims=True)
    for method in ("fast", "brute"):
        out = P.phong(m, s, method=method)
        assert out.convention == convention
        # float32 sums of positive terms: relative 1e-5 (the fast method's guarantee is 0.5e-5
        # of the mean plus 0.5e-5 of the value).
        np.testing.assert_allclose(np.asarray(out.image).reshape(-1, 3), expect, rtol=1e-5)
    assert P.irradiance(m).convention == convention


def test_lights_drawn_into_a_grid_keep_it_and_their_power():
    # A tiny light (smaller than a sub-sample) lands on the texel nearest its centre, which on
    # Mitsuba's grid is the pole row itself; the map keeps its grid and the light's power.
    m = E.LatLong(np.zeros((5, 8, 1), np.float32), convention="mitsuba")
    light = E.DiskLight(direction=(0.0, 1.0, 0.0), angular_radius=1e-3, radiance=1.0)
    out = E.draw_lights(m, (5, 8), [light])
    assert out.convention == "mitsuba"
    img = np.asarray(out.image)[..., 0]
    assert img[0].max() > 0 and img[1:].max() == 0  # row 0 is exactly +Y
    power = float(np.sum(img * np.asarray(out.solid_angles())[0]))
    np.testing.assert_allclose(power, 2 * np.pi * (1 - np.cos(1e-3)), rtol=1e-5)
