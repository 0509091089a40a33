"""All five parameterizations sample a real HDR probe correctly and agree after conversion.

The ILM Stage probe comes as an OpenEXR lat-long file and an OpenEXR cube file of the same
environment, each in OpenEXR's own conventions; fresnelfit.io converts both into fresnelfit's.
Each is converted here into every map kind and compared, at random directions, with the *other*
file: a wrong orientation or texel offset anywhere shows up as stops of error.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from fresnelfit import envmap as E
from fresnelfit import io

DATA = Path(__file__).parent / "data" / "envmaps"
# Resolutions with texels of about 0.35-0.7 degrees, as fine as the 1000 x 500 source.
TARGETS = {
    "latlong": (500, 1000),
    "cube": 256,
    "dual_paraboloid": 384,
    "sphere": 512,
    "hemisphere": 384,
}


def log2_lum(x) -> np.ndarray:
    x = np.asarray(x, np.float64)
    y = 0.2126 * x[..., 0] + 0.7152 * x[..., 1] + 0.0722 * x[..., 2]
    return np.log2(np.maximum(y, 1e-6))


@pytest.fixture(scope="module")
def stage():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", io.EnvmapIOWarning)
        latlong = io.read_envmap(DATA / "StageEnvLatLong.exr")
        cube = io.read_envmap(DATA / "StageEnvCube.exr")
    return latlong, cube


@pytest.fixture(scope="module")
def directions():
    d = np.random.default_rng(11).normal(size=(6000, 3))
    return (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


def _domain(kind, d):
    if kind == "hemisphere":
        return d[:, 1] >= 0
    if kind == "sphere":  # away from the singular rim point -Z (texels stretch 3x at z = -0.8)
        return d[:, 2] > -0.8
    return np.ones(len(d), bool)


@pytest.mark.parametrize("kind", sorted(TARGETS))
def test_every_kind_samples_the_real_probe(stage, directions, kind):
    latlong, cube = stage
    converted = E.resample(latlong, kind, TARGETS[kind], supersample=2)
    keep = _domain(kind, directions)
    d = directions[keep]
    diff = np.abs(log2_lum(converted.sample(d)) - log2_lum(cube.sample(d)))
    # The two files agree to a median of 0.007 stops (tests/test_io.py); one more bilinear
    # resampling at the same texel size adds blur at the probe's sharp edges only.  A mirrored
    # or rotated map, or a half-texel offset, gives medians of 0.1 to 2 stops.
    assert np.median(diff) < 0.02, (kind, np.median(diff))
    assert np.percentile(diff, 75) < 0.1, (kind, np.percentile(diff, 75))


@pytest.mark.parametrize("kind", sorted(TARGETS))
def test_conversion_preserves_mean_radiance(stage, kind):
    latlong, _ = stage
    converted = E.resample(latlong, kind, TARGETS[kind], supersample=2)
    if kind == "hemisphere":
        # The hemisphere holds only y >= 0: compare with the lat-long's upper half.
        omega = np.asarray(latlong.solid_angles())[0]
        upper = omega.shape[0] // 2
        want = (
            np.einsum("hw,hwc->c", omega[:upper], np.asarray(latlong.image)[:upper])
            / omega[:upper].sum()
        )
    else:
        want = np.asarray(latlong.mean_radiance())
    # Resampling conserves energy up to its bilinear footprint at the bright lights: 1%.
    np.testing.assert_allclose(converted.mean_radiance(), want, rtol=1e-2)


def test_mirrored_conversion_is_detected(stage, directions):
    """The check above can fail: the same comparison with x mirrored is far off."""
    latlong, cube = stage
    mirrored = E.resample(latlong, "cube", 128, supersample=1)
    d = directions
    diff = np.abs(
        log2_lum(mirrored.sample(d * np.array([-1, 1, 1], np.float32))) - log2_lum(cube.sample(d))
    )
    assert np.median(diff) > 0.1
    assert jnp.isfinite(mirrored.faces).all()
