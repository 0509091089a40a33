"""fresnelfit.io: EXR and HDR files, environment-map layouts, OpenEXR's conventions, bad input.

The OpenEXR conventions are checked three ways: against the real ILM probes that come as both a
lat-long and a cube file, against maps synthesised here from OpenEXR's own formulas (written out
below from ``ImfEnvmap.cpp``, independently of fresnelfit.io's face table), and by round trips.
"""

from __future__ import annotations

import math
import os
import shutil
import warnings
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import OpenEXR
import pytest
from PIL import Image

from fresnelfit import envmap, io

DATA = Path(__file__).parent / "data" / "envmaps"
REAL_FILES = {
    "StageEnvLatLong": ("latlong", "openexr_latlong", (500, 1000)),
    "StageEnvCube": ("cube", "openexr_cube", (256, 256)),
    "WavyLinesLatLong": ("latlong", "openexr_latlong", (512, 1024)),
    "WavyLinesCube": ("cube", "openexr_cube", (256, 256)),
    "city": ("latlong", "latlong", (512, 1024)),
    "courtyard": ("latlong", "latlong", (512, 1024)),
    "studio": ("latlong", "latlong", (512, 1024)),
    "sunset": ("latlong", "latlong", (512, 1024)),
}
# Sphere-mean luminance of the Blender HDRIs, from tests/data/SOURCES.md (measured independently).
SPHERE_MEAN_LUM = {"city": 0.936, "courtyard": 0.765, "studio": 0.771, "sunset": 0.494}


def lum(x) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    return 0.2126 * x[..., 0] + 0.7152 * x[..., 1] + 0.0722 * x[..., 2]


def random_directions(n: int, seed: int) -> np.ndarray:
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32).view(np.uint32)


@pytest.fixture(scope="module")
def real():
    """Every real test file, read once: name -> (map, the warnings reading it gave)."""
    out = {}
    for name in REAL_FILES:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            m = io.read_envmap(DATA / f"{name}.exr")
        out[name] = (m, [w.category for w in caught])
    return out


# ---- OpenEXR's conventions, written out from ImfEnvmap.cpp (independent of fresnelfit.io) ------


def exr_latlong_directions(h: int, w: int) -> np.ndarray:
    """``LatLongMap::direction`` at every pixel centre of a ``w x h`` data window."""
    y, x = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    lat = -np.pi * (y / (h - 1) - 0.5)
    lon = -2 * np.pi * (x / (w - 1) - 0.5)
    return np.stack([np.sin(lon) * np.cos(lat), np.sin(lat), np.cos(lon) * np.cos(lat)], -1)


def exr_cube_directions(n: int) -> np.ndarray:
    """``CubeMap::direction`` at every pixel of an ``n x 6n`` cube image, ``[6n, n, 3]``.

    The position in the face is found by inverting ``CubeMap::pixelPosition`` for each face
    (``px``, ``py`` = image column and row within the face's data window).
    """
    out = np.zeros((6 * n, n, 3))
    m = n - 1
    row, col = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    for face in range(6):
        if face == 0:  # POS_X: pos.x = min.x + pif.y, pos.y = max.y - pif.x
            pif = (m - row, col)
        elif face == 1:  # NEG_X: pos.x = max.x - pif.y, pos.y = max.y - pif.x
            pif = (m - row, m - col)
        elif face == 2:  # POS_Y: pos.x = min.x + pif.x, pos.y = max.y - pif.y
            pif = (col, m - row)
        elif face == 3:  # NEG_Y: pos.x = min.x + pif.x, pos.y = min.y + pif.y
            pif = (col, row)
        elif face == 4:  # POS_Z: pos.x = max.x - pif.x, pos.y = max.y - pif.y
            pif = (m - col, m - row)
        else:  # NEG_Z: pos.x = min.x + pif.x, pos.y = max.y - pif.y
            pif = (col, m - row)
        a, b = pif[0] / m * 2 - 1, pif[1] / m * 2 - 1
        one = np.ones_like(a, dtype=float)
        d = {
            0: (one, a, b),
            1: (-one, a, b),
            2: (a, one, b),
            3: (a, -one, b),
            4: (a, b, one),
            5: (a, b, -one),
        }[face]
        out[face * n : (face + 1) * n] = np.stack(d, -1)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


AXIS = np.array([1.0, 2.0, 3.0]) / math.sqrt(14.0)


def radiance(d, xp=np):
    """A smooth, positive field with no mirror symmetry (``xp``: numpy or jax.numpy)."""
    c = d @ xp.asarray(AXIS, dtype=d.dtype)
    out = xp.stack([xp.exp(1.5 * c), xp.exp(-0.7 * c), 1 + 0.5 * d[..., 0]], -1)
    return out.astype(xp.float32)


# ---- EXR round trips -----------------------------------------------------------------------


def _wide_range(rng, shape, dtype):
    """Random values over many octaves and both signs, exactly representable in ``dtype``."""
    lo, hi = (-14, 14) if dtype == "float16" else (-60, 60)
    x = rng.standard_normal(shape) * 2.0 ** rng.uniform(lo, hi, shape)
    return np.clip(x, -60000, 60000).astype(dtype).astype(np.float32)


@pytest.mark.parametrize("dtype", ["float32", "float16"])
@pytest.mark.parametrize("channels", [1, 3, 4])
@pytest.mark.parametrize("tiled", [False, True])
def test_exr_round_trip_is_bit_exact(tmp_path, rng, dtype, channels, tiled):
    image = _wide_range(rng, (37, 53, channels), dtype)  # sizes that split tiles unevenly
    path = io.write_exr(tmp_path / "x.exr", image, dtype=dtype, tiled=tiled, tile_size=16)
    back, header = io.read_exr(path)
    assert back.dtype == np.float32 and back.shape == image.shape
    np.testing.assert_array_equal(bits(back), bits(image))
    names = sorted(c.name for c in header["channels"])
    assert names == sorted({1: "Y", 3: "RGB", 4: "RGBA"}[channels])
    assert (header["type"] == OpenEXR.tiledimage) == tiled
    want = OpenEXR.HALF if dtype == "float16" else OpenEXR.FLOAT
    with OpenEXR.File(str(path), separate_channels=True) as f:
        assert all(ch.type() == want for ch in f.channels().values())


@pytest.mark.parametrize("compression", ["none", "rle", "zips", "zip", "piz"])
def test_exr_lossless_compressions_are_bit_exact(tmp_path, rng, compression):
    image = _wide_range(rng, (20, 30, 3), "float32")
    io.write_exr(tmp_path / "x.exr", image, compression=compression)
    np.testing.assert_array_equal(bits(io.read_exr(tmp_path / "x.exr")[0]), bits(image))


def test_exr_channels_header_and_2d_images(tmp_path, rng):
    grey = rng.random((8, 9)).astype(np.float32)
    io.write_exr(tmp_path / "y.exr", grey)
    back, _ = io.read_exr(tmp_path / "y.exr")
    assert back.shape == (8, 9, 1)
    np.testing.assert_array_equal(back[..., 0], grey)
    image = rng.random((8, 9, 4)).astype(np.float32)
    io.write_exr(tmp_path / "c.exr", image, header={"owner": "fresnelfit tests", "x": 2.5})
    back, header = io.read_exr(tmp_path / "c.exr", channels="BA")
    np.testing.assert_array_equal(back, image[..., 2:])
    assert header["owner"] == "fresnelfit tests" and header["x"] == 2.5
    io.write_exr(tmp_path / "n.exr", image, channels=["Z", "U", "V", "W"])
    back, _ = io.read_exr(tmp_path / "n.exr", channels=["W", "Z"])
    np.testing.assert_array_equal(back, image[..., [3, 0]])
    with pytest.raises(ValueError, match=r"no channel\(s\) \['R'\]"):
        io.read_exr(tmp_path / "n.exr", channels="R")


def test_mipmapped_real_file_reads_level_0():
    image, header = io.read_exr(DATA / "StageEnvCube.exr")
    assert header["tiles"].mode == OpenEXR.MIPMAP_LEVELS
    assert image.shape == (1536, 256, 3) and image.dtype == np.float32
    # float16 file: every value is exactly a float16
    np.testing.assert_array_equal(image.astype(np.float16).astype(np.float32), image)


# ---- the real files ------------------------------------------------------------------------


def test_real_files_read(real):
    for name, (kind, layout, (h, w)) in REAL_FILES.items():
        m, caught = real[name]
        assert type(m) is envmap.map_class(kind), name
        assert m.resolution == (h, w) and m.channels == 3, name
        assert np.all(np.isfinite(np.asarray(m.levels[0]))), name
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", io.NegativeRadianceWarning)
            data = io.read_envmap_arrays(DATA / f"{name}.exr")
        assert data.layout == layout and data.kind == kind
        np.testing.assert_array_equal(data.layers, np.asarray(m.levels[0]))
        # DWAB leaves a few slightly negative values in three of the Blender files (SOURCES.md)
        negative = (np.asarray(m.levels[0]) < 0).any()
        assert (io.NegativeRadianceWarning in caught) == negative, name
    for name, want in SPHERE_MEAN_LUM.items():
        # 0.1%: the table's three significant figures
        assert lum(real[name][0].mean_radiance()) == pytest.approx(want, rel=1e-3, abs=6e-4)


def _log2_lum_difference(a, b) -> np.ndarray:
    return np.abs(np.log2(lum(a)) - np.log2(lum(b)))


def test_openexr_latlong_and_cube_probes_agree(real):
    d = random_directions(8000, seed=7)
    negate_z = d * np.array([1, 1, -1], np.float32)
    # Stage: a real HDR capture.  The two files were made separately from the same probe at
    # different resolutions (1000 x 500 vs 6 x 256^2), so texels do not coincide; 0.02 stops
    # (1.4%) is far above the measured 0.007 and far below a misoriented lookup (2 stops).
    ll, cube = real["StageEnvLatLong"][0], real["StageEnvCube"][0]
    right = _log2_lum_difference(ll.sample(d), cube.sample(d))
    wrong = _log2_lum_difference(ll.sample(d), cube.sample(negate_z))
    assert np.median(right) < 0.02
    assert np.median(wrong) > 1.0
    # Mean over the sphere of the two files, solid-angle weighted: 0.05% (measured 0.01%).
    assert lum(cube.mean_radiance()) == pytest.approx(lum(ll.mean_radiance()), rel=5e-4)

    # WavyLines: thin bright lines on a uniform grey (78% of the sphere), some along the
    # seams.  The median over all directions is 0 (grey both sides); a misoriented lookup puts
    # lines where there are none, which shows in the mean and on the lines.
    ll, cube = real["WavyLinesLatLong"][0], real["WavyLinesCube"][0]
    a, b, c = ll.sample(d), cube.sample(d), cube.sample(negate_z)
    right, wrong = _log2_lum_difference(a, b), _log2_lum_difference(a, c)
    assert np.median(right) < 0.02
    assert wrong.mean() > 3 * right.mean()  # measured 0.30 vs 0.066
    grey = 0.1  # the background's value
    on_lines = (np.abs(lum(a) - grey) > 0.02) | (np.abs(lum(b) - grey) > 0.02)
    assert on_lines.sum() > 1000
    # Sharp lines a few texels wide, filtered from two different grids: 0.17 stops measured.
    assert np.median(right[on_lines]) < 0.25
    on_lines_c = (np.abs(lum(a) - grey) > 0.02) | (np.abs(lum(c) - grey) > 0.02)
    assert np.median(wrong[on_lines_c]) > 3 * np.median(right[on_lines])  # measured 0.91


def test_openexr_latlong_convention_from_its_formulas(tmp_path):
    """A map made with OpenEXR's LatLongMap::direction reads back as the same field."""
    h = 64
    dirs = exr_latlong_directions(h, 2 * h)
    image = radiance(dirs)
    io.write_exr(tmp_path / "ll.exr", image, header={"envmap": OpenEXR.ENVMAP_LATLONG})
    m = io.read_envmap(tmp_path / "ll.exr")
    assert isinstance(m, envmap.LatLong)
    d = random_directions(4000, seed=3)
    err = (np.abs(np.asarray(m.sample(d)) - radiance(d)) / radiance(d)).max(axis=-1)
    # Two linear interpolations of a smooth field at ~3 degree spacing: below 1% (0.18%
    # measured); within half a texel of a pole LatLong.sample clamps to the first or last
    # row (1.7% measured here), so 3% there.
    polar_cap = np.abs(d[:, 1]) > np.cos(0.5 * np.pi / h)
    assert polar_cap.sum() > 0 and err[~polar_cap].max() < 1e-2 and err.max() < 3e-2
    mirrored = np.abs(np.asarray(m.sample(d * np.array([-1, 1, 1], np.float32))) - radiance(d))
    assert np.median(mirrored / radiance(d)) > 0.1
    # The way back is the map's own bilinear lookup at OpenEXR's pixel directions (float32
    # rounding), except the pole rows, which hold the mean of the first/last row.
    back = io.latlong_to_openexr(m.image)
    lookup = np.asarray(m.sample(dirs[1:-1].astype(np.float32)))
    np.testing.assert_allclose(back[1:-1], lookup, rtol=2e-6)
    pole = np.mean(np.asarray(m.image[0], np.float64), axis=0)
    np.testing.assert_allclose(back[0], np.broadcast_to(pole, back[0].shape), rtol=2e-7)


def test_openexr_cube_convention_from_its_formulas(tmp_path):
    """A map made with OpenEXR's CubeMap::direction reads back as the same field."""
    n = 32
    dirs = exr_cube_directions(n)
    strip = radiance(dirs)
    io.write_exr(tmp_path / "cube.exr", strip, header={"envmap": OpenEXR.ENVMAP_CUBE})
    m = io.read_envmap(tmp_path / "cube.exr")
    assert isinstance(m, envmap.CubeMap)
    d = random_directions(4000, seed=4)
    err = np.abs(np.asarray(m.sample(d)) - radiance(d)) / radiance(d)
    assert err.max() < 1e-2  # as above, at ~3 degree spacing (0.7% measured)
    for flip in ([-1, 1, 1], [1, -1, 1], [1, 1, -1]):
        wrong = np.abs(np.asarray(m.sample(d * np.array(flip, np.float32))) - radiance(d))
        assert np.median(wrong / radiance(d)) > 0.1
    # The way back: fresnelfit's faces -> OpenEXR's layout is the map's seamless bilinear
    # lookup at OpenEXR's pixel directions, edge and corner pixels included (float32 rounding).
    back = io.cube_to_openexr(m.faces)
    lookup = np.asarray(m.sample(dirs.reshape(-1, 3).astype(np.float32))).reshape(back.shape)
    np.testing.assert_allclose(back, lookup, rtol=2e-6)
    # ... which reproduces the formula-made file to 0.2% inside the faces; on face edges
    # near a cube corner the GL cube's bilinear filter itself is off by up to 1.1% here.
    rel = (np.abs(back - strip) / strip).reshape(6, n, n, 3)
    assert rel[:, 1:-1, 1:-1].max() < 5e-3 and rel.max() < 2e-2


def test_openexr_cube_writer_shares_edge_pixels():
    """Pixels that OpenEXR's faces share (same direction) get the same value."""
    n = 6
    faces = np.random.default_rng(5).random((6, n, n, 1)).astype(np.float32)
    strip = io.cube_to_openexr(faces)[..., 0].ravel()
    dirs = np.round(exr_cube_directions(n).reshape(-1, 3), 6)
    _, group, counts = np.unique(dirs, axis=0, return_inverse=True, return_counts=True)
    group = group.ravel()
    shared = counts[group] > 1
    assert shared.sum() == 6 * 4 * (n - 2) + 8 * 3  # edge pixels twice, corners three times
    for g in np.unique(group[shared]):
        vals = strip[group == g]
        np.testing.assert_allclose(vals, vals[0], rtol=1e-6)


# ---- every layout --------------------------------------------------------------------------


def _maps(rng, n=8):
    def img(*shape):
        return rng.random(shape).astype(np.float32) * 10

    return {
        "latlong": envmap.LatLong(img(n, 2 * n, 3)),
        "cube": envmap.CubeMap(img(6, n, n, 3)),
        "dual_paraboloid": envmap.DualParaboloid(img(n, n, 3), img(n, n, 3)),
        "sphere": envmap.SphereMap(img(n, n, 3)),
        "hemisphere": envmap.Hemisphere(img(n, n, 4)),
    }


def _name(layout: str, suffix: str = ".exr") -> str:
    return {"cube_faces": "c_{face}", "dual_paraboloid": "dp_{half}"}.get(layout, layout) + suffix


EXACT_LAYOUTS = [k for k in io.LAYOUTS if not k.startswith("openexr_")]


@pytest.mark.parametrize("layout", EXACT_LAYOUTS)
def test_layouts_round_trip_exactly(tmp_path, rng, layout):
    m = _maps(rng)[io.LAYOUTS[layout]]
    paths = io.write_envmap(tmp_path / _name(layout), m, layout)
    assert len(paths) == {"cube_faces": 6, "dual_paraboloid": 2}.get(layout, 1)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths)
    for back in (
        io.read_envmap(tmp_path / _name(layout)),
        io.read_envmap(paths[0].parent / _name(layout), layout),
    ):
        assert type(back) is type(m)
        np.testing.assert_array_equal(bits(back.levels[0]), bits(m.levels[0]))


@pytest.mark.parametrize("layout", ["openexr_latlong", "openexr_cube"])
def test_openexr_layouts_round_trip_smooth_maps(tmp_path, layout):
    kind = io.LAYOUTS[layout]
    m = envmap.from_function(kind, lambda d: radiance(d, jnp), 32)
    io.write_envmap(tmp_path / "x.exr", m, layout)
    header = io.read_exr(tmp_path / "x.exr")[1]
    assert header["envmap"] == (
        OpenEXR.ENVMAP_LATLONG if kind == "latlong" else OpenEXR.ENVMAP_CUBE
    )
    back = io.read_envmap(tmp_path / "x.exr")
    assert type(back) is type(m)
    a, b = np.asarray(back.levels[0]), np.asarray(m.levels[0])
    # Two linear resamplings (half a texel each way) of a smooth field at 32 texels per
    # quarter turn: well below 1% (measured 0.2%), except that a lat-long's pole rows go
    # through the pole's mean (its texels sit 0.5 / H from the pole): 3% there.
    rel = np.abs(a - b) / b
    if kind == "latlong":
        assert rel[:, 1:-1].max() < 1e-2 and rel.max() < 3e-2
    else:
        assert rel.max() < 1e-2


def test_rotation_and_dtype_are_stored(tmp_path, rng):
    rot = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], np.float32)
    m = envmap.LatLong(rng.random((8, 16, 3)).astype(np.float32), rotation=rot)
    io.write_envmap(tmp_path / "r.exr", m, dtype="float16", tiled=True)
    back = io.read_envmap(tmp_path / "r.exr")
    np.testing.assert_array_equal(np.asarray(back.rotation), rot)
    np.testing.assert_array_equal(back.image, np.asarray(m.image).astype(np.float16))
    io.write_envmap(tmp_path / "r.hdr", m)
    back = io.read_envmap(tmp_path / "r.hdr")
    np.testing.assert_array_equal(np.asarray(back.rotation), rot)
    bound = np.max(np.asarray(m.image), axis=-1, keepdims=True) / 256  # RGBE: see write_hdr
    assert np.all(np.abs(back.image - m.image) <= bound)


def test_layout_inference(tmp_path, rng):
    n = 4
    for (h, w), layout in {
        (n, 2 * n): "latlong",
        (6 * n, n): "cube_strip",
        (4 * n, 3 * n): "cube_vcross",
        (3 * n, 4 * n): "cube_hcross",
    }.items():
        io.write_exr(tmp_path / "x.exr", rng.random((h, w, 3)))  # no layout attribute
        assert io.read_envmap_arrays(tmp_path / "x.exr").layout == layout
    io.write_exr(tmp_path / "sq.exr", rng.random((n, n, 3)))
    with pytest.raises(ValueError, match=r"sq\.exr.*4 x 4.*2:1 -> latlong.*layout='sphere'"):
        io.read_envmap(tmp_path / "sq.exr")
    assert isinstance(io.read_envmap(tmp_path / "sq.exr", "hemisphere"), envmap.Hemisphere)
    io.write_exr(tmp_path / "odd.exr", rng.random((5, 7, 3)))
    with pytest.raises(ValueError, match=r"cannot infer the environment-map layout of a 7 x 5"):
        io.read_envmap(tmp_path / "odd.exr")
    # A square file written by write_envmap says what it is (fresnelfit_layout attribute).
    io.write_envmap(tmp_path / "h.exr", envmap.Hemisphere(rng.random((n, n, 3))))
    assert isinstance(io.read_envmap(tmp_path / "h.exr"), envmap.Hemisphere)
    # An explicit layout that contradicts the header is followed, with a warning.
    with pytest.warns(io.LayoutWarning, match="declares layout 'openexr_latlong'"):
        m = io.read_envmap(DATA / "WavyLinesLatLong.exr", "latlong")
    np.testing.assert_array_equal(m.image, io.read_exr(DATA / "WavyLinesLatLong.exr")[0])


# ---- cross layouts -------------------------------------------------------------------------

VCROSS = {"+Y": (0, 1), "-X": (1, 0), "+Z": (1, 1), "+X": (1, 2), "-Y": (2, 1), "-Z": (3, 1)}
HCROSS = {"+Y": (0, 1), "-X": (1, 0), "+Z": (1, 1), "+X": (1, 2), "-Z": (1, 3), "-Y": (2, 1)}
FACES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")


def _cross_neighbour_angles(cross_dirs, used):
    """Angles between horizontally and vertically adjacent used pixels of a direction image."""
    out = []
    for axis in (0, 1):
        a = np.take(cross_dirs, np.arange(cross_dirs.shape[axis] - 1), axis=axis)
        b = np.take(cross_dirs, np.arange(1, cross_dirs.shape[axis]), axis=axis)
        ua = np.take(used, np.arange(used.shape[axis] - 1), axis=axis)
        ub = np.take(used, np.arange(1, used.shape[axis]), axis=axis)
        both = ua & ub
        cos = np.clip(np.sum(a * b, axis=-1), -1, 1)
        out.append(np.arccos(cos[both]))
    return np.concatenate(out)


@pytest.mark.parametrize("kind", ["vertical", "horizontal"])
def test_cross_adjacency(kind):
    n = 16
    dirs = np.asarray(envmap.CubeMap(np.zeros((6, n, n, 1))).texel_directions())  # [6, n, n, 3]
    cross = io.cube_to_cross(dirs, kind)
    used = np.linalg.norm(cross, axis=-1) > 0.5
    assert used.sum() == 6 * n * n
    angles = _cross_neighbour_angles(cross, used)
    # Neighbouring texel centres, also across a face edge (half a texel either side of it),
    # are at most one texel apart: 2/n radians at a face centre (the widest texels).  A cell
    # in the wrong place or orientation puts neighbours tens of degrees apart.
    assert angles.max() < 2.0 / n
    np.testing.assert_array_equal(io.cube_from_cross(cross, kind), dirs)
    if kind == "horizontal":  # the row wraps around: -Z's right column meets -X's left column
        row = cross[n : 2 * n]
        ends = np.arccos(np.clip(np.sum(row[:, -1] * row[:, 0], axis=-1), -1, 1))
        assert ends.max() < 2.0 / n
    else:  # without its 180-degree turn, -Z would not meet -Y
        bad = cross.copy()
        bad[3 * n :, n : 2 * n] = dirs[5]
        assert _cross_neighbour_angles(bad, used).max() > 1.0


@pytest.mark.parametrize("layout", ["cube_vcross", "cube_hcross"])
def test_cross_bright_texel_lands_in_its_cell(tmp_path, layout):
    n, (i, j) = 4, (1, 3)
    cells = VCROSS if layout == "cube_vcross" else HCROSS
    for k, face in enumerate(FACES):
        faces = np.zeros((6, n, n, 3), np.float32)
        faces[k, i, j] = 100.0
        io.write_envmap(tmp_path / "c.exr", envmap.CubeMap(faces), layout)
        image, _ = io.read_exr(tmp_path / "c.exr")
        assert image.shape[:2] == ((4 * n, 3 * n) if layout == "cube_vcross" else (3 * n, 4 * n))
        r, c = np.unravel_index(np.argmax(image[..., 0]), image.shape[:2])
        cell_r, cell_c = cells[face]
        ii, jj = (n - 1 - i, n - 1 - j) if (face == "-Z" and layout == "cube_vcross") else (i, j)
        assert (r, c) == (cell_r * n + ii, cell_c * n + jj), face
        assert np.count_nonzero(image) == 3  # everything else, unused cells too, is zero
        back = io.read_envmap(tmp_path / "c.exr")
        np.testing.assert_array_equal(back.faces, faces)


# ---- Radiance .hdr -------------------------------------------------------------------------


def _rgbe(m, e) -> float:
    """Radiance's colr_color: (m + 1/2) 2^(e - 136)."""
    return 0.0 if e == 0 else (m + 0.5) * 2.0 ** (e - 136)


HDR_HEAD = b"#?RADIANCE\n# a comment\nFORMAT=32-bit_rle_rgbe\nEXPOSURE=1.0\n\n"


def test_hdr_flat_hand_encoded(tmp_path):
    pixels = [
        [(128, 64, 32, 129), (0, 0, 0, 0), (255, 1, 128, 136)],
        [(200, 100, 50, 140), (1, 1, 1, 2), (7, 8, 9, 120)],  # (1,1,1,2): old-style run of 2
    ]
    body = b"".join(bytes(p) for row in pixels for p in row)
    (tmp_path / "a.hdr").write_bytes(HDR_HEAD + b"-Y 2 +X 3\n" + body)
    image, header = io.read_hdr(tmp_path / "a.hdr")
    # the run marker repeats (200, 100, 50, 140) twice, pushing (7, 8, 9, 120) out of the row
    want = np.array(
        [
            [[_rgbe(p[c], p[3]) for c in range(3)] for p in row]
            for row in (pixels[0], [pixels[1][0]] * 3)
        ],
        np.float32,
    )
    np.testing.assert_array_equal(image, want)
    assert image[0, 0].tolist() == [1.00390625, 0.50390625, 0.25390625]
    assert header["format"] == "32-bit_rle_rgbe" and header["resolution"] == "-Y 2 +X 3"
    # bottom-to-top and right-to-left orientations, and EXPOSURE (a multiplier already applied)
    flat = b"".join(bytes(p) for p in pixels[0]) * 2
    head = b"#?RGBE\nEXPOSURE=2\nFORMAT=32-bit_rle_rgbe\nEXPOSURE=2\n\n"
    (tmp_path / "b.hdr").write_bytes(head + b"+Y 2 -X 3\n" + flat)
    image, _ = io.read_hdr(tmp_path / "b.hdr")
    np.testing.assert_array_equal(image[1], want[0, ::-1] / 4)


def test_hdr_rle_hand_encoded(tmp_path):
    width = 8  # the smallest width Radiance run-length encodes
    row = bytes((2, 2, 0, width))
    row += bytes((136, 128))  # R: a run of 8 x 128
    row += bytes((8, 0, 16, 32, 48, 64, 80, 96, 112))  # G: 8 literals
    row += bytes((132, 5, 4, 1, 2, 3, 4))  # B: a run of 4 x 5, then 4 literals
    row += bytes((131, 130, 133, 129))  # E: a run of 3 x 130, then a run of 5 x 129
    (tmp_path / "r.hdr").write_bytes(HDR_HEAD + b"-Y 2 +X 8\n" + row + row)
    image, _ = io.read_hdr(tmp_path / "r.hdr")
    g, b = [0, 16, 32, 48, 64, 80, 96, 112], [5, 5, 5, 5, 1, 2, 3, 4]
    e = [130] * 3 + [129] * 5
    want = np.array([[_rgbe(128, e[x]), _rgbe(g[x], e[x]), _rgbe(b[x], e[x])] for x in range(8)])
    np.testing.assert_array_equal(image, np.stack([want, want]).astype(np.float32))


@pytest.mark.parametrize("rle", [True, False])
def test_hdr_round_trip_within_rgbe_precision(tmp_path, rng, rle):
    h, w = 13, 40
    image = (rng.random((h, w, 3)) * 2.0 ** rng.uniform(-20, 20, (h, w, 1))).astype(np.float32)
    image[3, 5:30] = [0.25, 0.5, 1.0]  # long runs for the encoder
    image[4] = 0
    io.write_hdr(tmp_path / "x.hdr", image, rle=rle)
    back, _ = io.read_hdr(tmp_path / "x.hdr")
    # RGBE shares an 8-bit mantissa: each value comes back within max(r, g, b) / 256
    # (truncation on encoding, plus half a step on decoding, as Radiance does)
    bound = image.max(axis=-1, keepdims=True) / 256
    assert np.all(np.abs(back - image) <= bound * (1 + 1e-6))
    assert np.all(back[4] == 0)
    data = (tmp_path / "x.hdr").read_bytes()
    pixels = len(data) - (data.index(b"-Y 13 +X 40\n") + len(b"-Y 13 +X 40\n"))
    assert (pixels < 4 * h * w) if rle else (pixels == 4 * h * w)


def test_hdr_reads_as_latlong_and_rejects_bad_files(tmp_path, rng):
    image = rng.random((8, 16, 3)).astype(np.float32)
    io.write_hdr(tmp_path / "p.hdr", image)
    m = io.read_envmap(tmp_path / "p.hdr")
    assert isinstance(m, envmap.LatLong) and m.resolution == (8, 16)
    data = (tmp_path / "p.hdr").read_bytes()
    (tmp_path / "cut.hdr").write_bytes(data[: len(data) - 20])
    with pytest.raises(ValueError, match=r"cut\.hdr: truncated Radiance HDR file"):
        io.read_hdr(tmp_path / "cut.hdr")
    (tmp_path / "xyz.hdr").write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_xyze\n\n-Y 1 +X 1\n0000")
    with pytest.raises(ValueError, match="unsupported Radiance format"):
        io.read_hdr(tmp_path / "xyz.hdr")
    with pytest.warns(io.NegativeRadianceWarning, match=r"1 negative values \(minimum -2\)"):
        io.write_hdr(tmp_path / "n.hdr", np.array([[[1.0, -2.0, 0.5]]]))
    with pytest.raises(ValueError, match="NaN or Inf"):
        io.write_hdr(tmp_path / "nan.hdr", np.array([[[1.0, np.nan, 0.5]]]))


# ---- previews ------------------------------------------------------------------------------


def test_write_preview(tmp_path):
    n = 4
    faces = np.full((6, n, n, 3), 0.5, np.float32)
    path = io.write_preview(tmp_path / "cube.png", envmap.CubeMap(faces))
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size == (4 * n, 3 * n) and im.mode == "RGB"
        px = np.asarray(im)
    assert px[n + 1, n + 1].tolist() == [188, 188, 188]  # sRGB(0.5) = 0.7354 -> 188
    assert px[0, 0].tolist() == [0, 0, 0]  # an unused cell
    m = envmap.LatLong(np.full((n, 2 * n, 1), 0.125, np.float32))
    with Image.open(io.write_preview(tmp_path / "ll.png", m, exposure=2, gamma=1)) as im:
        assert im.size == (2 * n, n) and im.mode == "L"
        assert np.all(np.asarray(im) == 128)  # 0.125 * 2^2 = 0.5 -> 127.5 -> 128
    dp = envmap.DualParaboloid(np.ones((n, n, 3)), np.zeros((n, n, 3)))
    with Image.open(io.write_preview(tmp_path / "dp.png", dp, exposure=-1)) as im:
        assert im.size == (2 * n, n)
    with pytest.raises(ValueError, match="gamma must be 'srgb' or a positive number"):
        io.write_preview(tmp_path / "x.png", m, gamma=0)
    with pytest.raises(TypeError, match=r"envmap must be a fresnelfit\.envmap map"):
        io.write_preview(tmp_path / "x.png", np.zeros((4, 8, 3)))


# ---- bad input -----------------------------------------------------------------------------


def test_missing_not_exr_and_truncated_files(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nothere\.exr: no such file"):
        io.read_exr(tmp_path / "nothere.exr")
    with pytest.raises(FileNotFoundError, match=r"nothere\.exr"):
        io.read_envmap(tmp_path / "nothere.exr")
    with pytest.raises(FileNotFoundError, match=r"c_ny\.exr"):
        io.read_envmap(tmp_path / "c_{face}.exr")
    (tmp_path / "text.exr").write_text("this is not an image\n")
    with pytest.raises(ValueError, match=r"text\.exr: not an OpenEXR file"):
        io.read_exr(tmp_path / "text.exr")
    with pytest.raises(ValueError, match=r"text\.exr: not an OpenEXR or Radiance HDR file"):
        io.read_envmap(tmp_path / "text.exr")
    data = (DATA / "StageEnvCube.exr").read_bytes()
    for cut in (200, len(data) // 2, len(data) - 10):
        # The last cut loses only part of the 1 x 6 mip level, which the OpenEXR library
        # would read past without an error.
        (tmp_path / "cut.exr").write_bytes(data[:cut])
        with pytest.raises(ValueError, match=r"cut\.exr: truncated"):
            io.read_envmap(tmp_path / "cut.exr")
    data = (DATA / "city.exr").read_bytes()  # scanline, DWAB
    (tmp_path / "cut.exr").write_bytes(data[: len(data) - 1])
    with pytest.raises(ValueError, match=r"cut\.exr: truncated"):
        io.read_exr(tmp_path / "cut.exr")


def test_unknown_layout_and_wrong_aspect_ratio(tmp_path, rng):
    with pytest.raises(ValueError, match=r"layout must be None or one of .*'cube_hcross'"):
        io.read_envmap(DATA / "city.exr", "cubemap")
    m = _maps(rng)
    with pytest.raises(ValueError, match="layout must be"):
        io.write_envmap(tmp_path / "x.exr", m["cube"], "cross")
    io.write_exr(tmp_path / "strip.exr", rng.random((24, 4, 3)))
    with pytest.raises(ValueError, match=r"a 4 x 24 image does not fit layout 'latlong'.*2:1"):
        io.read_envmap(tmp_path / "strip.exr", "latlong")
    with pytest.raises(ValueError, match=r"does not fit layout 'cube_vcross'.*3:4"):
        io.read_envmap(DATA / "city.exr", "cube_vcross")
    with pytest.raises(ValueError, match=r"layout 'latlong' stores a latlong map; got a cube"):
        io.write_envmap(tmp_path / "x.exr", m["cube"], "latlong")
    with pytest.raises(ValueError, match=r"needs a path with \{half\}"):
        io.write_envmap(tmp_path / "dp.exr", m["dual_paraboloid"])
    with pytest.raises(ValueError, match=r"unknown file type '\.png'"):
        io.write_envmap(tmp_path / "x.png", m["latlong"])
    assert not any(tmp_path.glob("x*")) and not any(tmp_path.glob("dp*"))


def test_nonfinite_pixels_rejected_or_cleaned(tmp_path, rng):
    image = rng.random((8, 16, 3)).astype(np.float32)
    image[2, 3, 1] = np.nan
    image[5, 9, 0] = np.inf
    io.write_exr(tmp_path / "bad.exr", image)
    with pytest.raises(
        ValueError, match=r"bad\.exr: 2 NaN or Inf pixel values, first at \(row 2, column 3, "
    ):
        io.read_envmap(tmp_path / "bad.exr")
    with pytest.warns(io.NonFinitePixelsWarning, match=r"replaced 2 NaN or Inf"):
        m = io.read_envmap(tmp_path / "bad.exr", nonfinite="clean")
    assert m.image[2, 3, 1] == 0 and m.image[5, 9, 0] == 0
    good = np.isfinite(image)
    np.testing.assert_array_equal(np.asarray(m.image)[good], image[good])
    with pytest.raises(ValueError, match=r"nonfinite must be one of \['clean', 'raise'\]"):
        io.read_envmap(tmp_path / "bad.exr", nonfinite="ignore")
    # NaN in an unused cell of a cross is not part of the map
    cross = io.cube_to_cross(rng.random((6, 4, 4, 3)).astype(np.float32), "vertical")
    cross[0, 0] = np.nan
    io.write_exr(tmp_path / "cross.exr", cross)
    assert isinstance(io.read_envmap(tmp_path / "cross.exr"), envmap.CubeMap)
    with pytest.raises(ValueError, match="must be finite"):
        io.write_envmap_arrays(tmp_path / "w.exr", "latlong", image[None])


def test_negative_values_are_kept_with_a_warning(tmp_path, rng):
    image = rng.random((8, 16, 3)).astype(np.float32)
    image[1, 2, 0], image[3, 4, 2] = -0.25, -0.5
    io.write_exr(tmp_path / "neg.exr", image)
    with pytest.warns(io.NegativeRadianceWarning, match=r"2 negative pixel values \(minimum -0.5"):
        m = io.read_envmap(tmp_path / "neg.exr")
    np.testing.assert_array_equal(m.image, image)


def test_failed_writes_leave_nothing_and_keep_existing_files(tmp_path, rng, monkeypatch):
    image = rng.random((8, 16, 3)).astype(np.float32)
    io.write_exr(tmp_path / "keep.exr", image)
    before = (tmp_path / "keep.exr").read_bytes()
    with pytest.raises(ValueError, match="cannot write"):  # OpenEXR rejects the attribute
        io.write_exr(tmp_path / "keep.exr", image * 2, header={"bad": object()})
    with pytest.raises(ValueError, match="beyond float16's range"):
        io.write_exr(tmp_path / "keep.exr", image * 1e6, dtype="float16")
    assert (tmp_path / "keep.exr").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.exr"]

    # A six-file cube that fails on its fourth face writes none of them and keeps old ones.
    shutil.copy(tmp_path / "keep.exr", tmp_path / "c_px.exr")
    real_write = io.maps._write_any
    calls = []

    def failing(*args, **kwargs):
        calls.append(args[1])
        if len(calls) == 4:
            raise OSError("disk full")
        return real_write(*args, **kwargs)

    monkeypatch.setattr(io.maps, "_write_any", failing)
    with pytest.raises(OSError, match="disk full"):
        io.write_envmap(tmp_path / "c_{face}.exr", _maps(rng)["cube"])
    assert len(calls) == 4
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c_px.exr", "keep.exr"]
    assert (tmp_path / "c_px.exr").read_bytes() == before
    with pytest.raises(FileNotFoundError, match="does not exist"):
        io.write_exr(tmp_path / "no" / "x.exr", image)


def test_argument_validation(tmp_path, rng):
    image = rng.random((4, 8, 3)).astype(np.float32)
    m = envmap.LatLong(image)
    with pytest.raises(ValueError, match=r"dtype must be 'float32' or 'float16'; got 'float64'"):
        io.write_exr(tmp_path / "x.exr", image, dtype="float64")
    with pytest.raises(ValueError, match=r"compression must be one of .*'piz'"):
        io.write_exr(tmp_path / "x.exr", image, compression="bogus")
    with pytest.raises(TypeError, match="tiled must be True or False"):
        io.write_exr(tmp_path / "x.exr", image, tiled="yes")
    with pytest.raises(ValueError, match="image must be 2-D or 3-D"):
        io.write_exr(tmp_path / "x.exr", image[None])
    with pytest.raises(TypeError, match="image must be an array of real numbers"):
        io.write_exr(tmp_path / "x.exr", np.array([["a"]]))
    with pytest.raises(ValueError, match="pass channels="):
        io.write_exr(tmp_path / "x.exr", np.zeros((2, 2, 5)))
    with pytest.raises(TypeError, match=r"path must be a str or os\.PathLike"):
        io.read_envmap(123)
    with pytest.raises(TypeError, match=r"envmap must be a fresnelfit\.envmap map"):
        io.write_envmap(tmp_path / "x.exr", image)
    with pytest.raises(ValueError, match="dtype must be"):
        io.write_envmap(tmp_path / "x.exr", m, dtype="half")
    with pytest.raises(ValueError, match="kind must be one of"):
        io.write_envmap_arrays(tmp_path / "x.exr", "cylinder", image[None])
    with pytest.raises(ValueError, match=r"must have 6 layer\(s\)"):
        io.write_envmap_arrays(tmp_path / "x.exr", "cube", image[None])
    with pytest.raises(ValueError, match=r"OpenEXR's envmap layouts need an \.exr file"):
        io.write_envmap(tmp_path / "x.hdr", m, "openexr_latlong")
    assert os.listdir(tmp_path) == []


def test_array_conversions_are_inverse_where_exact(rng):
    faces = rng.random((6, 5, 5, 2)).astype(np.float32)
    np.testing.assert_array_equal(io.cube_from_strip(io.cube_to_strip(faces)), faces)
    for kind in ("vertical", "horizontal"):
        np.testing.assert_array_equal(
            io.cube_from_cross(io.cube_to_cross(faces, kind), kind), faces
        )
    with pytest.raises(ValueError, match="a vertical cross must be 3N wide and 4N tall"):
        io.cube_from_cross(np.zeros((10, 10, 1)), "vertical")
    # the OpenEXR lat-long writer keeps the seam columns equal and the pole rows constant
    ll = io.latlong_to_openexr(rng.random((8, 16, 3)).astype(np.float32))
    np.testing.assert_array_equal(ll[:, 0], ll[:, -1])
    assert np.ptp(ll[0], axis=0).max() == 0 and np.ptp(ll[-1], axis=0).max() == 0
