"""Fitting images nobody here rendered with JAX: Mitsuba 3's references (tests/data/mitsuba,
made by tests/reference/make_mitsuba_refs.py) and images drawn by the GL reference; and batch
fits sharded over 4 forced host devices, equal to serial fits.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from reference.make_mitsuba_refs import fresnelfit_view
from scipy.ndimage import binary_erosion

from fresnelfit import camera, envmap, fit, fresnel, lighting, mesh, render, shading
from fresnelfit import io as fio

DATA = Path(__file__).parent / "data" / "mitsuba"


@pytest.fixture(scope="module")
def mitsuba():
    meta = json.loads((DATA / "scenes.json").read_text())
    return meta, fresnelfit_view(meta, DATA)


def _mitsuba_image(meta, name):
    image, _ = fio.read_exr(DATA / meta["renders"][name]["file"])
    return np.asarray(image, np.float64)[..., :3]


@pytest.mark.slow
def test_mitsuba_fresnel_only_sphere_gives_ior_1_5(mitsuba):
    """Mitsuba's plastic with kd = 0 (the Fresnel-weighted mirror; the reference sets
    int_ior 1.5 and ext_ior 1): fitting the IOR alone, from a guess of 1.3."""
    meta, (cam, res, sphere, env_map) = mitsuba
    image = _mitsuba_image(meta, "fresnel")
    env = lighting.Environment(env_map)  # kd = 0: the diffuse term (SH) is multiplied by 0
    guess = shading.Material(0.0, 1.0, None, fresnel.Dielectric(1.3))
    k = 8
    covered = np.asarray(
        render.view_samples(
            render.Scene(sphere, attributes=np.ones((sphere.vertices.shape[0], 1))),
            cam,
            res,
            supersample=k,
        ).mask
    )
    full = covered.reshape(res[0], k, res[1], k).all(axis=(1, 3))
    mask = binary_erosion(full, iterations=1)  # silhouettes depend on the sampling pattern
    result = fit.fit(
        image,
        sphere,
        cam,
        env,
        guess,
        free=("ior",),
        shader=shading.Plastic,
        mask=mask,
        supersample=k,
    )
    assert result.converged, result.result
    # The issue's bound: 1e-3 relative.  What is left is both renderers' anti-aliasing of the
    # reflected soft-box edges (8^2 sub-pixel centres here, 1024 stratified samples there).
    assert abs(result.params["ior"] / 1.5 - 1) < 1e-3, result.params


@pytest.mark.slow
def test_mitsuba_plastic_sphere_fits_with_plastic_and_with_the_coated_model(mitsuba):
    """Mitsuba's plastic (int_ior 1.5, ext_ior 1, kd 0.5, 4096 spp) fitted for IOR and kd
    from IOR 1.3, kd 0.3: with shader=shading.Plastic (Mitsuba's model) both within the issue's 1%;
    with the lecture's coated model, the bias it gets, which must not beat the right model."""
    meta, (cam, res, sphere, env_map) = mitsuba
    image = _mitsuba_image(meta, "plastic")
    # Eight SH bands for the Fresnel-weighted irradiance: the studio's small soft boxes need
    # more than the usual three (tests/test_mitsuba.py: 9.4% RMS with three).
    env = lighting.Environment(env_map, irradiance=lighting.SHIrradiance(8))
    k = 2  # the mirror part's reflected soft-box edges are anti-aliased by both renderers
    covered = np.asarray(
        render.view_samples(
            render.Scene(sphere, attributes=np.ones((sphere.vertices.shape[0], 1))),
            cam,
            res,
            supersample=k,
        ).mask
    )
    mask = binary_erosion(covered.reshape(res[0], k, res[1], k).all(axis=(1, 3)), iterations=1)
    guess = shading.Material(0.3, 1.0, None, fresnel.Dielectric(1.3))
    results = {
        shader: fit.fit(
            image,
            sphere,
            cam,
            env,
            guess,
            free=("ior", "kd"),
            shader=shader,
            mask=mask,
            supersample=k,
        )
        for shader in (shading.Plastic, shading.Coated)
    }
    plastic, coated = results[shading.Plastic], results[shading.Coated]
    assert plastic.converged and coated.converged
    # Measured: IOR 1.4995 (-0.03%), kd 0.5005 (+0.09%); the bound is 1%.
    assert abs(plastic.params["ior"] / 1.5 - 1) < 1e-2, plastic.params
    assert abs(plastic.params["kd"] / 0.5 - 1) < 1e-2, plastic.params
    # The coated model's bias on this image (measured: IOR -0.02%, kd +0.04%: at IOR 1.5 the
    # two diffuse scales nearly coincide, 1 / (eta^2 (1 - F_dr)) x (1 - F) G against
    # (1 - F) E); it is reported, and the physically based model explains the image better.
    print("coated-model bias:", {k: coated.params[k] - v for k, v in (("ior", 1.5), ("kd", 0.5))})
    assert abs(coated.params["ior"] / 1.5 - 1) < 2e-2 and abs(coated.params["kd"] / 0.5 - 1) < 5e-2
    assert plastic.loss < coated.loss, (plastic.loss, coated.loss)


def test_gl_rendered_images_fit_to_the_ior(ctx):
    """Images drawn by GL (fresnelfit.gl.render, GLSL shading), not by JAX."""
    from fresnelfit.gl import render as glr

    rng = np.random.default_rng(4)
    d = np.asarray(envmap.CubeMap(np.zeros((6, 16, 16, 1), np.float32)).texel_directions())
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    sky = 0.3 + 0.5 * (d[..., 1:2] > 0) + 4 * np.exp(30 * (d @ [0.5, 0.7, 0.5] - 1))[..., None]
    cube = envmap.CubeMap((sky * rng.uniform(0.8, 1.2, (6, 16, 16, 3))).astype(np.float32))
    env = lighting.Environment(cube, specular=lighting.ChainPhong(4))
    truth = shading.Material(0.3, 1.0, 30.0, fresnel.Dielectric(1.7))
    sphere = mesh.uv_sphere(32, 64)
    cam = camera.Camera(
        camera.look_at((0.3, 0.5, 2.7), (0, 0, 0), (0, 1, 0)), camera.perspective(0.7, 1, 0.1, 10)
    )
    image = glr.render(ctx, render.Scene(sphere, shading.Coated(truth, env)), cam, (64, 64))
    guess = shading.Material(0.3, 1.0, 30.0, fresnel.Dielectric(1.3))
    result = fit.fit(image, sphere, cam, env, guess, free=("ior",))
    assert result.converged, result.result
    assert abs(result.params["ior"] / 1.7 - 1) < 1e-3, result.params


SHARDED = textwrap.dedent(
    """
    import json, sys
    import jax, numpy as np
    from fresnelfit import camera, envmap, fit, fresnel, lighting, mesh, render, shading
    assert len(jax.devices()) == 4, jax.devices()
    rng = np.random.default_rng(0)
    cube = envmap.CubeMap(rng.uniform(0.2, 2.0, (6, 8, 8, 3)).astype(np.float32))
    env = lighting.Environment(cube)
    sphere = mesh.uv_sphere(16, 32)
    cam = camera.Camera(camera.look_at((0, 0.4, 2.8), (0, 0, 0), (0, 1, 0)),
                        camera.perspective(0.7, 1, 0.1, 10))
    images = []
    for ior, kd in ((1.4, 0.2), (1.9, 0.5), (2.4, 0.6)):
        m = shading.Material(kd, 1.0, 20.0, fresnel.Dielectric(ior))
        img = render.render(render.Scene(sphere, shading.Coated(m, env)), cam, (32, 32))
        images.append(np.asarray(img) + rng.normal(0, 0.01, img.shape))
    guess = shading.Material(0.35, 1.0, 20.0, fresnel.Dielectric(1.5))
    batch = fit.fit_batch(np.stack(images), sphere, cam, env, guess, free=("ior", "kd"))
    serial = [fit.fit(img, sphere, cam, env, guess, free=("ior", "kd")) for img in images]
    print(json.dumps({
        "devices": batch.devices,
        "batch": {k: np.asarray(v).tolist() for k, v in batch.params.items()},
        "batch_stderr": {k: np.asarray(v).tolist() for k, v in batch.stderr.items()},
        "serial": {k: [s.params[k] for s in serial] for k in ("ior", "kd")},
        "serial_stderr": {k: [s.stderr[k] for s in serial] for k in ("ior", "kd")},
    }))
    """
)


def test_fit_batch_on_four_host_devices_equals_serial_fits(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "JAX_PLATFORMS"}
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run(
        [sys.executable, "-c", SHARDED],
        capture_output=True,
        text=True,
        env=env,
        timeout=900,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["devices"] == 4  # 3 observations: padded to 4, one per device
    for name in ("ior", "kd"):
        batch, serial = np.array(out["batch"][name]), np.array(out["serial"][name])
        stderr = np.array(out["serial_stderr"][name])
        # The same solver on the same data, batched or not.  Batched float32 sums round
        # differently, so the two stop at different iterates once the steps fall below the
        # solver's tolerance (rtol 1e-5 in the unconstrained parameters): equal to a few times
        # that (measured: 1.8e-5), and far inside the statistical error (1/20 of a stderr).
        np.testing.assert_allclose(batch, serial, rtol=1e-4)
        assert np.all(np.abs(batch - serial) <= stderr / 20), (name, batch - serial, stderr)
        np.testing.assert_allclose(out["batch_stderr"][name], stderr, rtol=1e-2)
