"""fresnelfit's renders against Mitsuba 3's, rendered by Mitsuba itself.

The references in ``tests/data/mitsuba/`` were made by ``tests/reference/make_mitsuba_refs.py``
with Mitsuba 3.9.1 (``scalar_rgb``, path tracer, box pixel filter, stratified samples; versions,
sample counts and timings in ``scenes.json``): a unit sphere (fresnelfit's
``uv_sphere(64, 128)``, written to PLY so both renderers see the same triangles and vertex
normals) under a 128 x 64 lat-long studio (small bright soft boxes up to luminance 449), seen
from (0, 0, 4) with a 42-degree field of view.  fresnelfit reads the map in Mitsuba's own grid
(``convention="mitsuba"``: rows on the poles) and renders with ``supersample`` (a box filter, as
Mitsuba's).  Only interior pixels are compared (fully covered, and so are their neighbours:
silhouette pixels depend on the sampling pattern).

Measured here (interior pixels): mirror, 16 x 16 samples: median relative error 5.4e-5, 99th
percentile 3.2e-3; Fresnel-only dielectric: median 2e-5, 99th percentile 3e-3; diffuse, brute
irradiance: RMS 0.35% of the mean (SH with 3 bands: 9.4%); plastic kd = 0.5: see the test.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from reference.make_mitsuba_refs import fresnelfit_view
from scipy.ndimage import binary_erosion

from fresnelfit import fresnel, lighting, mesh, render, shading
from fresnelfit import io as fio

DATA = Path(__file__).parent / "data" / "mitsuba"
pytestmark = pytest.mark.slow  # 1024^2-sample renders of a 16k-triangle sphere: ~1 minute


@pytest.fixture(scope="module")
def meta():
    return json.loads((DATA / "scenes.json").read_text())


@pytest.fixture(scope="module")
def setup(meta):
    cam_m = meta["camera"]
    assert cam_m["fov_axis"] == "x" and meta["film"]["width"] == meta["film"]["height"]
    assert meta["envmap"]["grid"] == "mitsuba"
    # A square film: Mitsuba's horizontal field of view is also the vertical one.
    cam, res, sphere, env_map = fresnelfit_view(meta, DATA)
    # The same triangles Mitsuba rendered (positions bit for bit; the file's normals are the
    # generator's, which Mitsuba was checked to use).
    ply = mesh.load(DATA / meta["mesh"]["file"])
    np.testing.assert_array_equal(np.asarray(ply.vertices), np.asarray(sphere.vertices))
    np.testing.assert_array_equal(np.asarray(ply.faces), np.asarray(sphere.faces))
    return cam, res, sphere, env_map


def _reference(meta, name):
    image, _ = fio.read_exr(DATA / meta["renders"][name]["file"])
    return np.asarray(image, np.float64)[..., :3]


def _interior(out):
    return binary_erosion(np.asarray(out.coverage) == 1, iterations=1)


def _errors(image, ref, mask):
    image = np.asarray(image, np.float64)
    rel = (np.abs(image - ref) / np.maximum(np.abs(ref), 1e-3))[mask]
    rms = np.sqrt(np.mean((image - ref)[mask] ** 2)) / np.mean(ref[mask])
    return float(np.median(rel)), float(np.percentile(rel, 99)), float(rms)


def _render(setup, shader_fn, k, irradiance="brute"):
    cam, res, sphere, env_map = setup
    env = lighting.Environment(env_map, irradiance=lighting.IRRADIANCE[irradiance]())
    return render.render_buffers(
        render.Scene(sphere, shader_fn(env)), cam, res, supersample=k, background=env_map
    )


@pytest.fixture(scope="module")
def specular(setup):
    """Plastic with kd = 0 (Fresnel times the mirror), 16 x 16 samples per pixel."""
    mat = shading.Material(0.0, 1.0, None, fresnel.Dielectric(1.5))
    # kd = 0: the diffuse term is 0 whatever the irradiance method; SH's costs nothing, where
    # brute force would sum 8192 texels for each of the 4M samples only to multiply by 0.
    return _render(setup, lambda env: shading.Plastic(mat, env), 16, irradiance="sh")


def test_mirror_sphere(meta, setup):
    mirror = shading.Material(0.0, 1.0, None, fresnel.ConstantFresnel(1.0))
    out = _render(setup, lambda env: shading.Coated(mirror, env), 16, irradiance="sh")  # 1 - F = 0
    mask = _interior(out)
    assert mask.sum() > 5000
    median, p99, _ = _errors(out.image, _reference(meta, "mirror"), mask)
    # The issue's bounds; what remains is both renderers' anti-aliasing of the reflected
    # soft-box edges (16^2 sub-pixel centres here, 1024 stratified samples in Mitsuba).
    assert median <= 2e-4 and p99 <= 1e-2, (median, p99)
    # Background pixels (the map along the camera rays, bilinear in Mitsuba's grid).
    empty = np.asarray(out.coverage) == 0
    median, p99, _ = _errors(out.image, _reference(meta, "mirror"), empty)
    assert median <= 2e-5 and p99 <= 1e-3, (median, p99)


def test_fresnel_only_dielectric(meta, specular):
    mask = _interior(specular)
    median, p99, _ = _errors(specular.image, _reference(meta, "fresnel"), mask)
    assert median <= 2e-4 and p99 <= 1e-2, (median, p99)


def test_diffuse_sphere(meta, setup):
    diffuse = shading.Material(0.5, 0.0, None, fresnel.ConstantFresnel(0.0))
    ref = _reference(meta, "diffuse")
    # kd E / pi varies slowly: 2 x 2 samples per pixel integrate it to well below the noise.
    out = _render(setup, lambda env: shading.Coated(diffuse, env), 2)
    mask = _interior(out)
    _, _, rms = _errors(out.image, ref, mask)
    # Mitsuba at 4096 samples per pixel has ~0.3% noise per pixel here (measured).
    assert rms <= 1e-2, rms
    sh = _render(setup, lambda env: shading.Coated(diffuse, env), 2, irradiance="sh")
    _, _, rms_sh = _errors(sh.image, ref, mask)
    # Three SH bands cannot hold the studio's small lights: 9.4% RMS measured; kept as a
    # record that the brute-force irradiance is what makes the agreement.
    assert rms < rms_sh <= 0.15, (rms, rms_sh)


def test_plastic(meta, setup, specular):
    # Mitsuba's plastic with kd = 0.5.  The shader is a sum of the Fresnel-weighted mirror
    # term and the diffuse term, so it is rendered as that sum: the specular part with 16 x 16
    # samples (the `specular` render), the slowly varying diffuse part (ks = 0) with 2 x 2.
    diffuse_only = shading.Material(0.5, 0.0, None, fresnel.Dielectric(1.5))
    diffuse = _render(setup, lambda env: shading.Plastic(diffuse_only, env), 2)
    # (Interior pixels only: there neither render holds background.)
    image = np.asarray(specular.image) + np.asarray(diffuse.image)
    mask = _interior(specular) & _interior(diffuse)
    ref, twin = _reference(meta, "plastic"), _reference(meta, "plastic_seed1")
    median, p99, rms = _errors(image, ref, mask)
    # With kd > 0 Mitsuba samples plastic's mirror lobe with probability < 1, so pixels that
    # reflect the soft boxes are noisy at 4096 spp.  An independent Mitsuba render (seed 1)
    # measures that noise: RMS(ref - twin) = sqrt(2) x one render's noise.  What fresnelfit
    # adds beyond the reference's own noise, sqrt(rms^2 - noise^2), is held to the 1%.
    noise = _errors(twin, ref, mask)[2] / math.sqrt(2)
    systematic = math.sqrt(max(rms**2 - noise**2, 0.0))
    assert systematic <= 1e-2, (median, p99, rms, noise)
    # ... and fresnelfit sits between the two Mitsuba renders as they sit with each other.
    assert rms <= 1.1 * noise * math.sqrt(2), (rms, noise)
    # Means agree to 0.3% (no bias in the diffuse part's scale 1 / (eta^2 (1 - F_dr,int))).
    assert abs(image[mask].mean() / ref[mask].mean() - 1) < 3e-3
