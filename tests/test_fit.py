"""Fitting (fresnelfit.fit): recovery from noise-free images, multi-start, calibration of the
reported intervals under noise, batch fits equal to serial ones, and bad input.

The synthetic images are rendered by fresnelfit itself from a known material (a sphere under the
bundled real HDR probe, resampled to a 6 x 16^2 cube so that the exact Phong sum, which fitting
the exponent differentiates through, stays cheap); images from other renderers (Mitsuba 3, GL)
are fitted in tests/test_fit_references.py.
"""

from __future__ import annotations

import warnings
from importlib.resources import as_file, files

import jax
import numpy as np
import pytest

from fresnelfit import camera, envmap, fit, fresnel, lighting, mesh, prefilter, render, shading
from fresnelfit import io as fio

RES = (48, 48)
TRUTH = {"ior": 1.6, "exponent": 40.0, "kd": 0.35}


def _probe_cube(size=16):
    with as_file(files("fresnelfit").joinpath("data/courtyard.exr")) as path:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", fio.NegativeRadianceWarning)
            probe = fio.read_envmap(path)
    return envmap.resample(probe, "cube", size, supersample=2)


@pytest.fixture(scope="module")
def setup():
    env = lighting.Environment(_probe_cube())
    sphere = mesh.uv_sphere(24, 48)
    cam = camera.Camera(
        camera.look_at((0.4, 0.6, 2.8), (0, 0, 0), (0, 1, 0)), camera.perspective(0.75, 1, 0.1, 10)
    )
    truth = shading.Material(TRUTH["kd"], 1.0, TRUTH["exponent"], fresnel.Dielectric(TRUTH["ior"]))
    image = np.asarray(render.render(render.Scene(sphere, shading.Coated(truth, env)), cam, RES))
    return env, sphere, cam, image


def _guess(scale):
    return shading.Material(
        TRUTH["kd"] * scale,
        1.0,
        TRUTH["exponent"] * scale,
        fresnel.Dielectric(TRUTH["ior"] * scale),
    )


def test_noise_free_recovery_from_a_guess_30_percent_off(setup):
    env, sphere, cam, image = setup
    result = fit.fit(image, sphere, cam, env, _guess(1.3))
    assert result.converged, result.result
    p = result.params
    # The bounds: IOR 1e-4 relative, exponent 1e-3 relative, kd 1e-4 absolute.
    assert abs(p["ior"] / TRUTH["ior"] - 1) < 1e-4, p
    assert abs(p["exponent"] / TRUTH["exponent"] - 1) < 1e-3, p
    assert abs(p["kd"] - TRUTH["kd"]) < 1e-4, p
    assert result.loss_history[0] > 1e3 * result.loss_history[-1]
    assert len(result.loss_history) == result.iterations + 1
    assert result.labels == ["ior", "exponent", "kd"]
    assert result.covariance.shape == (3, 3)
    np.testing.assert_allclose(np.diag(result.correlation), 1.0, atol=1e-6)
    assert isinstance(result.material.fresnel, fresnel.Dielectric)


def test_multistart_reaches_the_truth(setup):
    env, sphere, cam, image = setup
    result = fit.fit(image, sphere, cam, env, _guess(0.7), starts=10, key=jax.random.PRNGKey(3))
    assert len(result.starts) == 10
    hits = sum(
        abs(s["ior"] / TRUTH["ior"] - 1) < 1e-3
        and abs(s["exponent"] / TRUTH["exponent"] - 1) < 1e-2
        and abs(s["kd"] - TRUTH["kd"]) < 1e-3
        for s, _, _ in result.starts
    )
    assert hits >= 9, result.starts  # the issue: at least 9 of 10 random starts
    assert abs(result.params["ior"] / TRUTH["ior"] - 1) < 1e-4


def test_intervals_are_calibrated_under_noise():
    """Gaussian noise of 1% of the mean signal, 50 trials in one batch fit (a 32^2 view under
    a 6 x 8^2 cube, to keep the 50 solves cheap): each parameter's 95% interval must contain
    the truth in 90% to 99% of the trials (the issue's band; a correct 95% interval leaves it
    with probability about 6% over 50 trials; measured with this seed: 92%, 92%, 94%)."""
    env = lighting.Environment(_probe_cube(8))
    sphere = mesh.uv_sphere(16, 32)
    cam = camera.Camera(
        camera.look_at((0.4, 0.6, 2.8), (0, 0, 0), (0, 1, 0)), camera.perspective(0.75, 1, 0.1, 10)
    )
    truth = shading.Material(TRUTH["kd"], 1.0, TRUTH["exponent"], fresnel.Dielectric(TRUTH["ior"]))
    image = np.asarray(
        render.render(render.Scene(sphere, shading.Coated(truth, env)), cam, (32, 32))
    )
    rng = np.random.default_rng(7)
    sigma = 0.01 * image[image > 0].mean()
    trials = 50
    noisy = image[None] + rng.normal(0, sigma, (trials, *image.shape))
    result = fit.fit_batch(noisy, sphere, cam, env, _guess(1.1))
    assert result.converged.all(), result.iterations
    for name, value in TRUTH.items():
        v, s = result.params[name], result.stderr[name]
        inside = np.abs(v - value) <= 1.96 * s
        assert 0.90 <= inside.mean() <= 0.99, (name, inside.mean())
        # The reported errors are the scatter's: the intervals are not just wide.
        assert 0.7 < np.median(s) / np.std(v) < 1.3, (name, np.median(s), np.std(v))


def test_bad_input_is_refused_before_solving(setup):
    env, sphere, cam, image = setup
    guess = _guess(1.3)
    with pytest.raises(ValueError, match="2 images and cameras 1"):
        fit.fit([image, image], sphere, [cam], env, guess)
    with pytest.raises(ValueError, match="same size"):
        fit.fit([image, image[:40]], sphere, [cam, cam], env, guess)
    with pytest.raises(ValueError, match=r"C = 3"):
        fit.fit(image[..., :2], sphere, cam, env, guess)
    nan = image.copy()
    nan[3, 4, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fit.fit(nan, sphere, cam, env, guess)
    with pytest.raises(ValueError, match="all zero"):
        fit.fit(image, sphere, cam, env, guess, mask=np.zeros(RES, bool))
    with pytest.raises(ValueError, match=r"\['r0'\] that the material does not have"):
        fit.fit(image, sphere, cam, env, guess, free=("r0",))
    with pytest.raises(ValueError, match="exponent"):
        mirror = shading.Material(0.3, 1.0, None, fresnel.Dielectric(1.5))
        fit.fit(image, sphere, cam, env, mirror, free=("exponent",))
    with pytest.raises(ValueError, match="initial ior"):
        fit.fit(image, sphere, cam, env, shading.Material(0.3, 1.0, 10.0, fresnel.Dielectric(0.9)))
    with pytest.raises(TypeError, match="shader must be a shader class"):
        fit.fit(image, sphere, cam, env, guess, shader="phong")
    with pytest.raises(TypeError, match=r"shader=shading.Plastic instead of shader='plastic'"):
        fit.fit(image, sphere, cam, env, guess, shader="plastic")
    with pytest.raises(TypeError, match="solver"):
        fit.fit(image, sphere, cam, env, guess, solver="lm")


def test_what_fitting_shades_is_what_render_draws(setup):
    """The view rasterized once (view_samples), then shaded as fitting does it (only the
    covered samples, the exact Phong sum tabulated at their reflection directions),
    equals render: the same stages, composed."""
    env, sphere, cam, image = setup
    guess = _guess(1.3)
    shader = shading.Coated(guess, env)
    k = 2
    want = np.asarray(render.render(render.Scene(sphere, shader), cam, RES, supersample=k))
    # The stages by hand (the public rasterize-once path), full grid and covered samples only,
    # are the same, at the size the fixture rendered (its rasterizer program, compiled there).
    scene = render.Scene(sphere, shader)
    samples = render.view_samples(scene, cam, RES)
    for s in (samples, render.covered(samples, bucket=64)):
        np.testing.assert_allclose(
            np.asarray(render.resolve(render.shade(s, shader), 0.0)),
            np.asarray(render.render(scene, cam, RES)),
            rtol=1e-6,  # the same operations on the same samples; other fusions: a few ulps
            atol=1e-6,
        )
    _, problem, _ = fit._problem._prepare(
        None, image, sphere, cam, env, guess, ("ior",), shading.Coated, None, None, None, k
    )
    # Tabulated: under this 6 x 16^2 map one term per texel (the frequency-space table is
    # taken from 16 (bands + 65) texels on).
    assert isinstance(problem.environment.specular_state, prefilter.PhongTable)
    fitted = np.asarray(problem.images(shading.Coated(guess, problem.environment)))[0]
    # The table sums the same weights in another order (float32: ~1e-6 of the value).
    np.testing.assert_allclose(fitted, want, rtol=2e-5, atol=2e-5)
