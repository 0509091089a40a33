"""Every map fresnelfit makes can be written by fresnelfit.io and read back: each level of a
prefiltered chain of every kind (down to 1 x 1 faces and 1 x 2 or 1 x 3 lat-longs) in every
layout that stores its kind, lat-longs of any aspect ratio, and maps with more than four
channels; OpenEXR's conventions at one-pixel sizes follow ImfEnvmap.cpp."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fresnelfit import envmap, io, prefilter


def _rand(rng, *shape):
    return (rng.random(shape) * 4 + 0.25).astype(np.float32)


@pytest.fixture(scope="module")
def chains():
    """Real chains (prefilter.chain) of small maps of every kind, to their 1-texel-high level."""
    rng = np.random.default_rng(7)
    sources = {
        "latlong": envmap.LatLong(_rand(rng, 8, 16, 3)),  # 8x16 ... 1x2
        "latlong_3x6": envmap.LatLong(_rand(rng, 3, 6, 3)),  # 3x6, then 1x3 (not 2:1)
        "cube": envmap.CubeMap(_rand(rng, 6, 4, 4, 3)),  # faces 4, 2, 1
        "dual_paraboloid": envmap.DualParaboloid(_rand(rng, 4, 4, 3), _rand(rng, 4, 4, 3)),
        "sphere": envmap.SphereMap(_rand(rng, 4, 4, 3)),
        "hemisphere": envmap.Hemisphere(_rand(rng, 4, 4, 1)),
    }
    return {name: prefilter.chain(src, gloss_scale=4.0).maps for name, src in sources.items()}


def _path(tmp_path, layout: str, suffix: str):
    stem = {"cube_faces": "m_{face}", "dual_paraboloid": "m_{half}"}.get(layout, "m")
    return tmp_path / f"{stem}{suffix}"


def _layouts(kind: str) -> list[str]:
    return [name for name, k in io.LAYOUTS.items() if k == kind]


def test_chains_reach_the_tiny_sizes(chains):
    # The cases under test, so that a change in prefilter.chain cannot silently skip them.
    assert chains["latlong"][-1].resolution == (1, 2)
    assert chains["latlong_3x6"][-1].resolution == (1, 3)
    for name in ("cube", "dual_paraboloid", "sphere", "hemisphere"):
        assert chains[name][-1].resolution == (1, 1)


@pytest.mark.parametrize(
    "name", ["latlong", "latlong_3x6", "cube", "dual_paraboloid", "sphere", "hemisphere"]
)
def test_every_level_of_every_chain_writes_and_reads_back(chains, tmp_path, name):
    for level, m in enumerate(chains[name]):
        want = np.asarray(m.levels[0])
        for layout in _layouts(m.kind):
            for suffix in (".exr", ".hdr"):
                if suffix == ".hdr" and layout.startswith("openexr_"):
                    continue  # OpenEXR's envmap attribute exists only in .exr files
                folder = tmp_path / f"{level}_{layout}{suffix}"
                folder.mkdir()
                written = io.write_envmap(_path(folder, layout, suffix), m, layout)
                got = io.read_envmap(_path(folder, layout, suffix))
                where = f"{name} level {level} {m.resolution} as {layout}{suffix}"
                assert type(got) is type(m), where
                assert got.resolution == m.resolution and got.channels == m.channels, where
                back = np.asarray(got.levels[0])
                if layout.startswith("openexr_"):
                    # Resampled into OpenEXR's grid and back: only bounded by the data.
                    assert np.all(np.isfinite(back)), where
                    assert back.min() >= want.min() - 1e-6 and back.max() <= want.max() + 1e-6
                elif suffix == ".exr":
                    np.testing.assert_array_equal(back, want, err_msg=where)
                else:
                    # RGBE: every value within max(r, g, b) / 256 of the original (write_hdr).
                    bound = want.max(axis=-1, keepdims=True) / 256
                    assert np.all(np.abs(back - want) <= bound * (1 + 1e-6)), where
                assert sorted(p.name for p in folder.iterdir()) == sorted(p.name for p in written)


def test_latlong_of_any_aspect_ratio_round_trips(tmp_path, rng):
    for h, w in [(5, 3), (1, 1), (2, 7), (4, 4)]:
        m = envmap.LatLong(_rand(rng, h, w, 3))
        for layout in ("latlong", "openexr_latlong"):
            path = tmp_path / f"ll_{h}x{w}_{layout}.exr"
            io.write_envmap(path, m, layout)
            got = io.read_envmap(path)
            assert isinstance(got, envmap.LatLong) and got.resolution == (h, w)
            if layout == "latlong":
                np.testing.assert_array_equal(got.image, m.image)
    # A file that does not declare its layout still needs 2:1 to be taken for a lat-long.
    io.write_exr(tmp_path / "plain.exr", _rand(rng, 5, 3, 3))
    with pytest.raises(ValueError, match=r"a 3 x 5 image does not fit layout 'latlong'"):
        io.read_envmap(tmp_path / "plain.exr", "latlong")


@pytest.mark.parametrize("channels", [2, 5, 11])
def test_maps_with_any_number_of_channels_write_to_exr(tmp_path, rng, channels):
    m = envmap.CubeMap(_rand(rng, 6, 2, 2, channels))
    io.write_envmap(tmp_path / "c.exr", m)
    np.testing.assert_array_equal(io.read_envmap(tmp_path / "c.exr").levels[0], m.levels[0])
    if channels != 3:
        with pytest.raises(
            ValueError, match=rf"\.hdr stores 1 or 3 channels; the map has {channels}"
        ):
            io.write_envmap(tmp_path / "c.hdr", m)
        assert not (tmp_path / "c.hdr").exists()


def test_openexr_one_pixel_sizes_follow_imfenvmap():
    """ImfEnvmap.cpp: a one-pixel-high lat-long data window is latitude 0 (its pixels then sit
    at longitude -2 pi (x / (W - 1) - 1/2)), a one-pixel-wide one longitude 0, and a 1 x 1 cube
    face is its centre direction."""
    rng = np.random.default_rng(3)
    for w in (2, 3, 8):
        image = _rand(rng, 1, w, 3)
        lon = -2 * np.pi * (np.arange(w) / (w - 1) - 0.5)
        d = np.stack([np.sin(lon), np.zeros(w), np.cos(lon)], -1).astype(np.float32)
        want = np.asarray(envmap.LatLong(image).sample(d))  # bilinear, wrapping in longitude
        got = io.latlong_to_openexr(image)[0]
        # float32 lookups against io's float64 interpolation: well within 1e-5 of values <= 4.25
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    column = _rand(rng, 4, 1, 3)  # one column: longitude 0, i.e. +Z, on every row
    lat = -np.pi * (np.arange(4) / 3 - 0.5)
    d = np.stack([np.zeros(4), np.sin(lat), np.cos(lat)], -1).astype(np.float32)
    want = np.asarray(envmap.LatLong(column).sample(d))
    np.testing.assert_allclose(io.latlong_to_openexr(column)[:, 0], want, rtol=0, atol=1e-5)
    # 1 x 1: OpenEXR's pixel (latitude 0, longitude 0) and fresnelfit's texel are both +Z.
    one = _rand(rng, 1, 1, 3)
    np.testing.assert_array_equal(io.latlong_to_openexr(one), one)
    np.testing.assert_array_equal(io.latlong_from_openexr(one), one)
    faces = _rand(rng, 6, 1, 1, 3)
    axes = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
    strip = io.cube_to_openexr(faces)
    assert strip.shape == (6, 1, 3)
    centre = np.asarray(envmap.CubeMap(faces).sample(axes.astype(np.float32)))
    np.testing.assert_array_equal(strip[:, 0], centre)
    np.testing.assert_array_equal(io.cube_from_openexr(strip), faces)


def test_rotations_are_checked_on_write_and_on_read(tmp_path, rng):
    c, s = math.cos(0.3), math.sin(0.3)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], np.float32)
    m = envmap.SphereMap(_rand(rng, 2, 2, 3), rotation=rot)
    for suffix in (".exr", ".hdr"):
        io.write_envmap(tmp_path / f"r{suffix}", m, "sphere")
        np.testing.assert_allclose(io.read_envmap(tmp_path / f"r{suffix}").rotation, rot, atol=1e-7)
    layers = _rand(rng, 1, 2, 2, 3)
    with pytest.raises(ValueError, match="rotation must be a proper rotation matrix"):
        io.write_envmap_arrays(tmp_path / "bad.exr", "sphere", layers, rotation=2 * np.eye(3))
    with pytest.raises(ValueError, match=r"rotation must be a 3x3 matrix; got shape \(2, 2\)"):
        io.write_envmap_arrays(tmp_path / "bad.exr", "sphere", layers, rotation=np.eye(2))
    with pytest.raises(TypeError, match="rotation must be a 3x3 matrix of real numbers"):
        io.write_envmap_arrays(tmp_path / "bad.exr", "sphere", layers, rotation="identity")
    assert not (tmp_path / "bad.exr").exists()
    # A file whose rotation attribute is not a rotation is refused naming the file.
    io.write_hdr(tmp_path / "f.hdr", layers[0], header={"fresnelfit_rotation": "2 0 0 0 2 0 0 0 2"})
    with pytest.raises(ValueError, match=r"f\.hdr: bad fresnelfit_rotation attribute: rotation"):
        io.read_envmap(tmp_path / "f.hdr", "sphere")
    io.write_hdr(tmp_path / "g.hdr", layers[0], header={"fresnelfit_rotation": "1 0 0 1"})
    with pytest.raises(ValueError, match=r"g\.hdr: bad fresnelfit_rotation attribute: 4 numbers"):
        io.read_envmap(tmp_path / "g.hdr", "sphere")
