"""The redesign's seams: the render stages composed equal render, the registries name each
concept once, a new lighting strategy slots in without a new option, and one shader protocol."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from fresnelfit import camera, envmap, fresnel, lighting, mesh, prefilter, render, shading
from fresnelfit.io import _scene_json

SHAPE = (12, 16)


@pytest.fixture(scope="module")
def setup():
    rng = np.random.default_rng(3)
    cube = envmap.CubeMap(rng.uniform(0.2, 1.5, (6, 8, 8, 3)).astype(np.float32))
    env = lighting.Environment(cube, specular=lighting.ChainPhong(4))
    material = shading.Material(0.4, 1.0, 30.0, fresnel.Dielectric(1.6))
    scene = render.Scene(mesh.uv_sphere(8, 16), shading.Coated(material, env))
    cam = camera.Camera.look_at((0.3, 0.2, 2.6), (0, 0, 0), fov_y=0.9)
    return scene, cam, cube


K = 2  # the supersampling of the shared samples


@pytest.fixture(scope="module")
def samples(setup):
    """The scene's view samples, supersampled: both tests below use these (one rasterizer
    program for the module instead of one per sample grid)."""
    scene, cam, _ = setup
    return render.view_samples(scene, cam, SHAPE, supersample=K)


def test_the_stages_composed_are_render_and_render_buffers(setup, samples):
    scene, cam, cube = setup
    k = K
    assert samples.shape == SHAPE and samples.mask.shape == (k * SHAPE[0], k * SHAPE[1])
    shaded = render.shade(samples, scene.shader)
    # The same operations in another compiled program (render's one, fused): a few ulps.
    for background in (0.25, cube):
        np.testing.assert_allclose(
            np.asarray(render.resolve(shaded, background)),
            np.asarray(render.render(scene, cam, SHAPE, supersample=k, background=background)),
            rtol=1e-6,
            atol=1e-6,
        )
    got = render.resolve(shaded, cube, buffers=True)
    want = render.render_buffers(scene, cam, SHAPE, supersample=k, background=cube)
    for name in render.RenderOutput._fields:
        np.testing.assert_allclose(
            np.asarray(getattr(got, name)), np.asarray(getattr(want, name)), atol=1e-6, err_msg=name
        )
    # Covered samples only (what a fit shades), resolved back onto the grid: the same image.
    few = render.covered(samples, bucket=128)
    assert few.view.shape[0] % 128 == 0 and few.view.shape[0] >= int(np.sum(samples.mask))
    np.testing.assert_allclose(
        np.asarray(render.resolve(render.shade(few, scene.shader), 0.25)),
        np.asarray(render.resolve(shaded, 0.25)),
        rtol=1e-6,
        atol=1e-6,
    )


def test_one_shader_protocol(setup, samples):
    """A plain function of ShadingInputs and an environment shader are called the same way;
    the environment shader's per-pixel math is radiance(view, normal)."""
    scene, _, _ = setup
    own = render.shade(samples, lambda inputs: 0.5 * (inputs.normal + 1)).colour
    np.testing.assert_allclose(np.asarray(own), 0.5 * (np.asarray(samples.normal) + 1), atol=1e-7)
    shader = scene.shader
    np.testing.assert_array_equal(
        np.asarray(shader(samples.inputs)),
        np.asarray(shader.radiance(samples.view, samples.normal)),
    )
    with pytest.raises(ValueError, match="needs normals"):
        shader(shading.ShadingInputs(samples.position, None, None, samples.view))


def test_each_fresnel_model_has_one_name_and_is_its_formula():
    c = jnp.linspace(0.0, 1.0, 11)
    assert sorted(fresnel.MODELS) == sorted(cls.name for cls in fresnel.MODELS.values())
    cases = {
        "dielectric": (fresnel.exact, (1.6, 1.1)),
        "schlick": (fresnel.schlick, (0.05,)),
        "schlick_transmitted": (fresnel.schlick_ior, (1.0, 1.5)),
        "conductor": (fresnel.conductor, (0.2, 3.0, 1.0)),
        "f82_tint": (fresnel.f82_tint, (0.9, 0.8)),
    }
    for name, (formula, values) in cases.items():
        params = dict(zip(fresnel.MODELS[name].parameters, values, strict=True))
        model = fresnel.from_name(name, **params)
        np.testing.assert_array_equal(np.asarray(model(c)), np.asarray(formula(c, *values)))
    np.testing.assert_allclose(np.asarray(fresnel.from_name("constant", f=0.3)(c)), 0.3, rtol=1e-7)
    with pytest.raises(ValueError, match="must be one of"):
        fresnel.from_name("exact")
    with pytest.raises(ValueError, match=r"takes the parameters \['ior', 'k', 'ior_outside'\]"):
        fresnel.from_name("conductor", eta=0.2, k=3.0)
    # eta is the relative IOR wherever it appears
    assert float(fresnel.Dielectric(1.5, 1.25).eta) == pytest.approx(1.2)


def test_a_dataset_names_models_by_the_registry():
    m = shading.Material(0.3, 1.0, 20.0, fresnel.Conductor([0.2, 0.9, 1.1], [3.9, 2.4, 2.2]))
    d = _scene_json.material_to_json(m)
    assert d["fresnel"]["model"] == "conductor" and set(d["fresnel"]) == {
        "model",
        "ior",
        "k",
        "ior_outside",
    }
    back = _scene_json.material_from_json(d)
    np.testing.assert_array_equal(np.asarray(back.fresnel.ior), np.asarray(m.fresnel.ior))
    d["fresnel"]["eta"] = d["fresnel"].pop("ior")
    with pytest.raises(ValueError, match="a conductor's real index is ior"):
        _scene_json.material_from_json(d)


class _ConstantLobe(lighting.AbstractSpecular):
    """A strategy written outside fresnelfit: the map's mean radiance for every lobe."""

    def init(self, map):
        return map.mean_radiance()

    def specular(self, map, state, r, exponent):
        return jnp.broadcast_to(state, (*jnp.shape(r)[:-1], state.shape[-1]))


def test_a_new_specular_strategy_slots_in(setup):
    _, _, cube = setup
    env = lighting.Environment(cube, specular=_ConstantLobe())
    r = jnp.asarray([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(
        np.asarray(env.specular(r, 10.0)),
        np.broadcast_to(np.asarray(cube.mean_radiance()), (2, 3)),
        rtol=1e-6,
    )
    assert env.with_lookups(r) is env  # a strategy that tabulates nothing
    exact = lighting.Environment(cube)
    tabled = exact.with_lookups(r)
    assert isinstance(tabled.specular_state, prefilter.PhongTable)
    np.testing.assert_allclose(
        np.asarray(tabled.specular(r, 25.0)), np.asarray(exact.specular(r, 25.0)), rtol=1e-5
    )
    # The strategies are static options: an environment goes through filter_jit as data.
    out = eqx.filter_jit(lambda e, x: e.specular(x, 10.0))(env, r)
    assert out.shape == (2, 3)
