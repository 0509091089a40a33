"""A fit under a real probe at full resolution (issue 24): Blender's ``city`` (1024 x 512
texels, a sun holding most of its energy) lights a 16k-triangle glossy coated sphere; IOR,
exponent and albedo are recovered from one small view.

The view is small (40^2) so that the test is cheap; the probe is not shrunk, which is the
point: before the frequency-space table the exact specular sum cost one term per (sample,
texel) pair at each iteration.  The observed image is rendered by ``render.render`` with the
exact Phong sum over every texel (no table), an independent evaluation of the definition;
the fit's table is the :class:`~fresnelfit.prefilter.SpectralTable`, whose error bound is
checked in ``test_prefilter_spectral.py``.  The exponent starts 2.5x too low, so the first
table (made for exponents within a factor of 2 of the start) has too few bands where the
solve ends, and the fit tabulates again there.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from fresnelfit import camera, fit, fresnel, lighting, mesh, prefilter, raster, render, shading
from fresnelfit import io as fio

PROBE = Path(__file__).parent / "data" / "envmaps" / "city.exr"
TRUTH = {"ior": 1.6, "exponent": 100.0, "kd": (0.3, 0.2, 0.1)}


@pytest.fixture(scope="module")
def scene():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fio.NegativeRadianceWarning)
        probe = fio.read_envmap(PROBE)
    assert probe.resolution == (512, 1024)
    env = lighting.Environment(probe)
    sphere = mesh.uv_sphere(64, 128)  # 16,128 triangles
    cam = camera.Camera(
        camera.look_at((0.4, 0.6, 2.8), (0, 0, 0), (0, 1, 0)), camera.perspective(0.75, 1, 0.1, 10)
    )
    truth = shading.Material(TRUTH["kd"], 1.0, TRUTH["exponent"], fresnel.Dielectric(TRUTH["ior"]))
    # The definition itself: every texel summed at every sample (no table).
    brute = lighting.Environment(probe, specular=lighting.ExactPhong(tables=False))
    image = np.asarray(
        render.render(render.Scene(sphere, shading.Coated(truth, brute)), cam, (40, 40))
    )
    return env, sphere, cam, image


def test_render_under_the_full_probe_goes_through_the_table_within_its_bound(scene, monkeypatch):
    """render's default (ExactPhong under a map this large, for a view with enough samples)
    shades the covered samples through a spectral table made at their reflection directions:
    the image is the sum over every texel's within the table's bound."""
    env, sphere, cam, image = scene
    # A view this small costs less summed over every texel than tabulated (render's rule:
    # TABLE_TERMS); the test lowers the threshold to see the table's route at this size.
    fragments = raster.rasterize(cam.project(sphere.vertices), sphere.faces, (40, 40))
    assert render.image._terms(fragments, env.map) < render.image.TABLE_TERMS
    monkeypatch.setattr(render.image, "TABLE_TERMS", 0)
    made = []
    real = prefilter.spectral_table
    monkeypatch.setattr(prefilter, "spectral_table", lambda *a: made.append(a[2:]) or real(*a))
    truth = shading.Material(TRUTH["kd"], 1.0, TRUTH["exponent"], fresnel.Dielectric(TRUTH["ior"]))
    got = np.asarray(render.render(render.Scene(sphere, shading.Coated(truth, env)), cam, (40, 40)))
    assert made == [(TRUTH["exponent"], TRUTH["exponent"])]
    # The specular part is F (<= 1) times the prefiltered value, whose error is below QUOTED
    # of the map's mean plus the value (the bound, checked in test_prefilter_spectral.py);
    # the brute image's own float32 sums over 512k texels add about 1e-6 relative.
    omega = np.asarray(env.map.solid_angles())[..., None]
    mean = np.sum(omega * np.abs(np.asarray(env.map.levels[0])), axis=(0, 1, 2)) / (4 * np.pi)
    tol = prefilter.spectral.QUOTED * (mean + np.abs(image)) + 1e-5 * np.abs(image)
    assert np.all(np.abs(got - image) <= tol), float(np.max(np.abs(got - image) / tol))
    assert np.max(np.abs(got - image)) > 0  # two different computations


def test_fit_under_a_full_resolution_probe_is_exact(scene, monkeypatch):
    env, sphere, cam, image = scene
    guess = shading.Material((0.39, 0.26, 0.13), 1.0, 40.0, fresnel.Dielectric(1.78))
    # The fit's table is the frequency-space one (the probe has 512k texels).
    _, problem, _ = fit._problem._prepare(
        None,
        image,
        sphere,
        cam,
        env,
        guess,
        ("ior", "exponent", "kd"),
        shading.Coated,
        None,
        None,
        None,
        1,
    )
    table = problem.environment.specular_state
    assert isinstance(table, prefilter.SpectralTable)
    # Its bands do not reach the truth: the fit must tabulate again.
    assert prefilter.spectral.tail(TRUTH["exponent"], table.num_bands) > (
        prefilter.spectral.TRUNCATION_TOL
    )
    made = []
    real = prefilter.spectral_table

    def counted(*args, **kw):
        made.append(args[2:])
        return real(*args, **kw)

    monkeypatch.setattr(prefilter, "spectral_table", counted)
    r = fit.fit(image, sphere, cam, env, guess, free=("ior", "exponent", "kd"), max_steps=100)
    assert len(made) == 2, made  # the start's range, then the range around where it ended
    assert r.converged, r.result
    # The tolerances (relative): IOR 1e-4, exponent 1e-3, kd 1e-4.  Noise-free, the
    # only differences between the model and the observed image are the table's (bounded,
    # below 5e-5 of the map's mean plus the value) and float32 rounding.
    assert abs(r.params["ior"] / TRUTH["ior"] - 1) < 1e-4
    assert abs(r.params["exponent"] / TRUTH["exponent"] - 1) < 1e-3
    np.testing.assert_allclose(r.params["kd"], TRUTH["kd"], rtol=1e-4)
