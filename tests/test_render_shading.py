"""Shaded rendering: environment shaders in scenes, supersampling, backgrounds, buffers.

References are independent of the renderer: ray-sphere intersection in float64 NumPy, the
Fresnel functions evaluated in NumPy, closed-form coverage of a half-plane, float64 finite
differences.  Small fixed sizes (a 32 x 32 view of a 2k-triangle sphere, 6 x 8^2 maps) keep
compilation to a few seconds per structure; each structure is built once per module.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fresnelfit import camera as C
from fresnelfit import envmap as E
from fresnelfit import fresnel, lighting, mesh, render, shading
from fresnelfit import io as fio

RES = (32, 32)
EYE = np.array([0.0, 0.0, 3.0])
FOV = math.radians(45)


@pytest.fixture(scope="module")
def sphere():
    return mesh.uv_sphere(24, 48)


@pytest.fixture(scope="module")
def cam():
    return C.Camera.look_at(EYE, (0, 0, 0), (0, 1, 0), fov_y=FOV, near=0.5, far=10.0)


def smooth_cube(n=8, seed=0):
    """A smooth, positive RGB cube map: a constant plus band-1 and band-2 terms."""
    rng = np.random.default_rng(seed)
    d = np.asarray(E.CubeMap(np.zeros((6, n, n, 1), np.float32)).texel_directions(), np.float64)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    a, b = rng.normal(size=(3, 3)), rng.normal(size=(3, 3, 3))
    lin = np.einsum("...i,ci->...c", d, a)
    quad = np.einsum("...i,...j,cij->...c", d, d, b)
    img = 1.5 + 0.3 * lin + 0.15 * quad
    assert img.min() > 0.2
    return E.CubeMap(img.astype(np.float32))


@pytest.fixture(scope="module")
def env():
    return lighting.Environment(smooth_cube())


def _scene(sphere, env, **material):
    return render.Scene(sphere, shading.Coated(shading.Material(**material), env))


# ---- geometry: the mirror sphere ---------------------------------------------------------------


def _ray_sphere(cam, res):
    """Float64 hits of the pixel-centre rays with the unit sphere: (hit mask, points, normals,
    unit directions toward the eye)."""
    d = np.asarray(cam.ray_directions(res), np.float64)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    b = d @ EYE
    disc = b * b - (EYE @ EYE - 1)
    hit = disc > 0
    t = -b - np.sqrt(np.where(hit, disc, 0))
    p = EYE + t[..., None] * d
    return hit, p, p / np.linalg.norm(p, axis=-1, keepdims=True), -d


def test_mirror_sphere_reflects_along_the_analytic_direction(sphere, cam, env):
    scene = _scene(sphere, env, kd=0.0, fresnel=fresnel.ConstantFresnel(1.0))
    out = render.render_buffers(scene, cam, RES)
    hit, p, n, v = _ray_sphere(cam, RES)
    r = 2 * np.sum(n * v, -1, keepdims=True) * n - v
    # Interior pixels facing the eye (n . v > 0.5; silhouettes are tessellation-limited).
    inner = hit & (np.sum(n * v, -1) > 0.5) & (np.asarray(out.coverage) == 1)
    assert inner.sum() > 300
    # The bound: a uv sphere's triangle lies inside the sphere by at most its sagitta
    # 1 - cos(a), a = the largest vertex-to-centroid angle (< pi / 24 here); the interpolated
    # normal of a sphere mesh is exactly the radial direction of the triangle point, so the
    # normal is off by at most (sagitta) tan(incidence) / cos(incidence) <= 4 sagitta
    # (n . v > 0.5), the reflection by twice that.
    sagitta = 1 - math.cos(math.pi / 24)
    bound = 2 * 4 * sagitta
    err = np.arccos(np.clip(np.sum(np.asarray(out.reflection, np.float64) * r, -1), -1, 1))
    assert err[inner].max() < bound, (err[inner].max(), bound)
    # ... and the image is the environment along the rendered reflection (float32 lookups).
    expect = np.asarray(env.radiance(np.asarray(out.reflection)[inner]))
    np.testing.assert_allclose(np.asarray(out.image)[inner], expect, rtol=1e-5, atol=1e-6)
    # The buffers agree with the analytic geometry to the same bound.
    np.testing.assert_allclose(np.asarray(out.view)[inner], v[inner], atol=1e-5)
    np.testing.assert_allclose(np.asarray(out.position)[inner], p[inner], atol=2 * sagitta)
    assert np.arccos(np.clip(np.sum(np.asarray(out.normal) * n, -1), -1, 1))[inner].max() < bound


# ---- the white furnace and the Fresnel term --------------------------------------------------

FRESNELS = {
    "dielectric": lambda: fresnel.Dielectric(1.5),
    "schlick": lambda: fresnel.Schlick(0.04),
    "conductor": lambda: fresnel.Conductor([0.2, 0.9, 1.1], [3.9, 2.4, 2.2]),
    "f82": lambda: fresnel.F82Tint([0.9, 0.7, 0.5], [0.8, 0.9, 1.0]),
    "schlick_transmitted": lambda: fresnel.SchlickTransmitted(1.0, 1.5),  # leaving glass
}


@pytest.fixture(scope="module")
def furnace():
    return lighting.Environment(E.CubeMap(np.ones((6, 8, 8, 3), np.float32)))


@pytest.mark.parametrize("name", sorted(FRESNELS))
def test_white_furnace(sphere, cam, furnace, name):
    fres = FRESNELS[name]()
    out = render.render_buffers(
        render.Scene(sphere, shading.Coated(shading.Material(1.0, 1.0, None, fres), furnace)),
        cam,
        RES,
    )
    full = np.asarray(out.coverage) == 1
    # kd = ks = 1 under radiance 1: (1 - F) E / pi + F = 1 exactly up to SH irradiance of a
    # constant (exact for band 0) and float32 rounding.
    np.testing.assert_allclose(np.asarray(out.image)[full], 1.0, atol=2e-6)
    # kd = 0 gives F itself, computed here in NumPy from the rendered normal and view.
    img = render.render(
        render.Scene(sphere, shading.Coated(shading.Material(0.0, 1.0, None, fres), furnace)),
        cam,
        RES,
    )
    cos = np.clip(np.sum(np.asarray(out.normal, np.float64) * np.asarray(out.view), -1), 0, 1)
    expect = _numpy_fresnel(name, cos[full])
    # float32 Fresnel formulas near 0.6: a few dozen ulps (measured up to 2.7e-6).
    np.testing.assert_allclose(np.asarray(img)[full], expect, atol=5e-6)
    fresnel = np.broadcast_to(np.asarray(out.fresnel)[full], expect.shape)  # [P, 1] if scalar
    np.testing.assert_allclose(fresnel, expect, atol=5e-6)


def _numpy_fresnel(name, c):
    """The models' formulas in float64 NumPy, written out here (``[P, 3]``)."""
    c = c[:, None]
    if name == "dielectric":
        ct = np.sqrt(1 - (1 - c * c) / 1.5**2)
        rs = (c - 1.5 * ct) / (c + 1.5 * ct)
        rp = (1.5 * c - ct) / (1.5 * c + ct)
        return np.broadcast_to(0.5 * (rs * rs + rp * rp), (len(c), 3))
    if name == "schlick":
        return np.broadcast_to(0.04 + 0.96 * (1 - c) ** 5, (len(c), 3))
    if name == "schlick_transmitted":  # from glass (1.5) into air: the transmitted cosine
        r0 = ((1.5 - 1) / 2.5) ** 2
        ct2 = 1 - 1.5**2 * (1 - c * c)
        f = r0 + (1 - r0) * (1 - np.sqrt(np.maximum(ct2, 0))) ** 5
        return np.broadcast_to(np.where(ct2 <= 0, 1.0, f), (len(c), 3))  # TIR beyond 41.8 deg
    if name == "conductor":
        eta, k = np.array([0.2, 0.9, 1.1]), np.array([3.9, 2.4, 2.2])
        n2 = (eta + 1j * k) ** 2
        s2 = 1 - c * c
        ct = np.sqrt(n2 - s2)
        rs = (c - ct) / (c + ct)
        rp = (n2 * c - ct) / (n2 * c + ct)
        return 0.5 * (abs(rs) ** 2 + abs(rp) ** 2)
    if name == "f82":  # Kutz et al.: Schlick minus a (1 - c) (1 - c)^6 term fixed at cos = 1/7
        f0, tint = np.array([0.9, 0.7, 0.5]), np.array([0.8, 0.9, 1.0])
        cb = 1 / 7
        schlick = lambda x: f0 + (1 - f0) * (1 - x) ** 5  # noqa: E731
        a = schlick(cb) * (1 - tint) / (cb * (1 - cb) ** 6)
        return schlick(c) - a * c * (1 - c) ** 6
    raise KeyError(name)


def test_fresnel_switch_identity(sphere, cam, env):
    """Exact and Schlick renders differ by exactly (ks S - kd E / pi)(F_exact - F_schlick)."""
    kd, ks, s = 0.6, 0.8, 40.0
    exact = render.render_buffers(_scene(sphere, env, kd=kd, ks=ks, exponent=s), cam, RES)
    schlick = render.render_buffers(
        _scene(sphere, env, kd=kd, ks=ks, exponent=s, fresnel=fresnel.Schlick.from_ior(1.5)),
        cam,
        RES,
    )
    full = np.asarray(exact.coverage) == 1
    spec = np.asarray(env.specular(np.asarray(exact.reflection)[full], s))
    irr = np.asarray(env.irradiance(np.asarray(exact.normal)[full]))
    df = (np.asarray(exact.fresnel) - np.asarray(schlick.fresnel))[full]
    assert np.abs(df).max() > 0.01  # the two models differ on this view
    diff = (np.asarray(exact.image) - np.asarray(schlick.image))[full]
    # float32 shading of values near 2: a few ulps.
    np.testing.assert_allclose(diff, (ks * spec - kd * irr / math.pi) * df, atol=5e-6)


# ---- supersampling, background, buffers ---------------------------------------------------------


def test_supersample_coverage_of_a_half_plane():
    # One big triangle whose edge x = 0.3 y + 0.11 (NDC, orthographic) cuts the pixels: the
    # coverage of each pixel is the fraction of its k x k sub-pixel centres left of the edge,
    # counted here in NumPy.
    k, res = 4, (8, 8)
    verts = np.array([[0.11 - 0.3 * 3, -3, 0], [0.11 + 0.3 * 3, 3, 0], [-5, 0, 0]], np.float32)
    tri = mesh.Mesh(verts, np.array([[0, 1, 2]]))
    cam = C.Camera(np.eye(4), C.orthographic(-1, 1, -1, 1, -1, 1))
    out = render.render_buffers(
        render.Scene(tri, attributes=np.ones((3, 1))), cam, res, supersample=k
    )
    h, w = res
    i, j = np.meshgrid(np.arange(k * h), np.arange(k * w), indexing="ij")
    x = -1 + (2 * j + 1) / (k * w)
    y = 1 - (2 * i + 1) / (k * h)
    inside = (x < 0.3 * y + 0.11).astype(float).reshape(h, k, w, k).mean((1, 3))
    assert 0 < inside.mean() < 1 and np.any((inside > 0) & (inside < 1))
    np.testing.assert_array_equal(np.asarray(out.coverage), inside)
    # The image (attribute 1, background 0) is the coverage; a constant background b gives
    # coverage + b (1 - coverage).
    np.testing.assert_allclose(np.asarray(out.image)[..., 0], inside, atol=1e-7)
    img = render.render(
        render.Scene(tri, attributes=np.ones((3, 1))), cam, res, supersample=k, background=0.25
    )
    np.testing.assert_allclose(np.asarray(img)[..., 0], inside + 0.25 * (1 - inside), atol=1e-7)


def test_environment_background_along_the_camera_rays(sphere, cam, env):
    out = render.render_buffers(_scene(sphere, env, kd=0.5), cam, RES, background=env.map)
    empty = np.asarray(out.coverage) == 0
    assert empty.sum() > 200
    rays = cam.ray_directions(RES)
    np.testing.assert_allclose(
        np.asarray(out.image)[empty], np.asarray(env.map.sample(rays))[empty], rtol=1e-6
    )
    # An Environment works the same; a map with other channels is refused.
    img = render.render(_scene(sphere, env, kd=0.5), cam, RES, background=env)
    np.testing.assert_array_equal(np.asarray(img), np.asarray(out.image))
    grey = E.CubeMap(np.ones((6, 4, 4, 1), np.float32))
    with pytest.raises(ValueError, match="background map has 1 channels; the shader returns 3"):
        render.render(_scene(sphere, env, kd=0.5), cam, RES, background=grey)


def test_bad_arguments(sphere, cam, env):
    scene = _scene(sphere, env, kd=0.5)
    for bad in (0, 65):
        with pytest.raises(ValueError, match="supersample must be an int from 1 to 64"):
            render.render(scene, cam, RES, supersample=bad)
    for bad in (2.0, True, "2"):
        with pytest.raises(TypeError, match="supersample must be an int"):
            render.render(scene, cam, RES, supersample=bad)
    for shape in ((32, 3), (64, 64, 3), (2,)):  # [W, C], [kH, kW, C], wrong channels
        for k in (1, 2):
            with pytest.raises(ValueError, match="background must be a scalar, \\[C\\] = \\[3\\]"):
                render.render(scene, cam, RES, supersample=k, background=np.zeros(shape))
    no_normals = mesh.Mesh(sphere.vertices, sphere.faces)
    with pytest.raises(ValueError, match="Coated shades with the surface normal"):
        render.Scene(no_normals, scene.shader)
    with pytest.raises(ValueError, match="needs a shader or per-vertex attributes"):
        render.Scene(sphere)
    with pytest.raises(TypeError, match=r"attributes go third: Scene\(mesh, shader, attributes\)"):
        render.Scene(sphere, np.ones((sphere.num_vertices, 3)))
    with pytest.raises(ValueError, match="background must be finite"):
        render.render(scene, cam, RES, background=np.nan)


# ---- differentiability, compilation, batches ---------------------------------------------------


def _loss_fn(sphere, cam, env, target, fresnel_of, res=(16, 16)):
    def loss(p):
        mat = shading.Material(p["kd"], p["ks"], p["exponent"], fresnel_of(p))
        img = render.render(render.Scene(sphere, shading.Coated(mat, env)), cam, res)
        return jnp.mean((img - target) ** 2)

    return loss


@pytest.mark.x64
@pytest.mark.parametrize("model", ["exact", "schlick"])
def test_gradients_match_float64_finite_differences(sphere, cam, model):
    # Shading in float64 (x64: the material leaves are float64, the rasterized geometry
    # float32), so that central differences with h = 1e-5 are accurate to ~1e-9.
    env = lighting.Environment(smooth_cube(), specular=lighting.ExactPhong())
    target = 0.8 * jnp.ones((16, 16, 3))
    p0 = {"kd": 0.4, "ks": 0.9, "exponent": 30.0}
    if model == "exact":
        p0["ior"] = 1.6
        fresnel_of = lambda p: fresnel.Dielectric(p["ior"])  # noqa: E731
    else:
        p0["r0"] = 0.05
        fresnel_of = lambda p: fresnel.Schlick(p["r0"])  # noqa: E731
    p0 = {k: jnp.float64(v) for k, v in p0.items()}
    loss = _loss_fn(sphere, cam, env, target, fresnel_of)
    g = jax.grad(loss)(p0)
    for name in p0:
        # Shading in float64: h = 1e-5, agreement to 1e-5 (the central difference's truncation
        # error h^2 f''' / 6 is far below).  The exact Phong lobe sums the float32 map in
        # float32, so its exponent derivative is checked with h = 1% of s (truncation error
        # ~1e-4 relative) to 2e-3.
        h, rtol = (0.01 * float(p0[name]), 2e-3) if name == "exponent" else (1e-5, 1e-5)
        up = dict(p0, **{name: p0[name] + h})
        dn = dict(p0, **{name: p0[name] - h})
        fd = (float(loss(up)) - float(loss(dn))) / (2 * h)
        assert np.isfinite(float(g[name]))
        np.testing.assert_allclose(float(g[name]), fd, rtol=rtol, atol=1e-12, err_msg=name)


@pytest.mark.x64
def test_gradient_wrt_environment_texels(sphere, cam):
    # The image is linear in the texels (radiance, the normalized exact lobe, brute
    # irradiance), so with a linear loss a central difference is exact for any step: a step of
    # 1 keeps float32 rounding of the maps (stored float32) and of the sum (~1e-4 of ~1) small.
    # Checked on a block of texels (face +Z, rows 2-3, columns 2-3).
    cube = smooth_cube()
    base = jnp.asarray(cube.levels[0], jnp.float64)
    weights = jnp.asarray(np.random.default_rng(1).uniform(0, 1, (16, 16, 3)))

    def loss(block):
        faces = base.at[4, 2:4, 2:4, :].add(block)
        env = lighting.Environment(
            E.CubeMap(faces), irradiance=lighting.BruteIrradiance(), specular=lighting.ExactPhong()
        )
        mat = shading.Material(0.5, 1.0, 20.0, fresnel.Dielectric(1.5))
        img = render.render(render.Scene(sphere, shading.Coated(mat, env)), cam, (16, 16))
        return jnp.sum(img * weights)

    z = jnp.zeros((2, 2, 3))
    g = np.asarray(jax.grad(loss)(z))
    assert np.all(np.isfinite(g)) and np.abs(g).max() > 0
    for idx in [(0, 0, 0), (1, 1, 2), (0, 1, 1)]:
        e = np.zeros((2, 2, 3))
        e[idx] = 1.0
        fd = (float(loss(z + e)) - float(loss(z - e))) / 2.0
        np.testing.assert_allclose(g[idx], fd, rtol=1e-3)


def test_changing_a_material_does_not_recompile(sphere, cam, env):
    compiles = []

    def listener(event, duration, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(event)

    scene = _scene(sphere, env, kd=0.3, ks=1.0, exponent=None)
    render.render(scene, cam, RES)  # warm: compiles what this structure needs
    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        images = []
        for kd, ior in [(0.7, 1.33), (0.1, 2.2)]:
            mat = shading.Material(kd, 1.0, None, fresnel.Dielectric(ior))
            images.append(render.render(render.Scene(sphere, shading.Coated(mat, env)), cam, RES))
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert compiles == []
    assert not np.allclose(images[0], images[1])


def test_vmap_over_materials_equals_one_by_one(sphere, cam, env):
    kds = jnp.array([0.1, 0.5, 0.9])
    iors = jnp.array([1.3, 1.5, 2.0])

    def one(kd, ior):
        mat = shading.Material(kd, 1.0, None, fresnel.Dielectric(ior))
        return render.render(render.Scene(sphere, shading.Coated(mat, env)), cam, RES)

    batch = eqx.filter_vmap(one)(kds, iors)
    for i in range(3):
        np.testing.assert_allclose(batch[i], one(kds[i], iors[i]), rtol=1e-6, atol=1e-7)


# ---- render to texture -> EXR -> environment ---------------------------------------------------


def test_baked_cube_through_exr_is_the_same_environment(tmp_path, sphere, env):
    # A coated sphere baked into a cube map from a point beside it, then used as the
    # environment of a mirror: the same image from the in-memory map and from the map
    # written to OpenEXR and read back (float32 EXR is lossless).
    scene = _scene(sphere, env, kd=0.5, exponent=10.0)
    baked = render.render_cube(scene, (0.0, 0.0, 2.5), 8, background=env.map)
    [path] = fio.write_envmap(tmp_path / "baked.exr", baked)
    back = fio.read_envmap(path)
    np.testing.assert_array_equal(np.asarray(back.levels[0]), np.asarray(baked.levels[0]))
    cam = C.Camera.look_at((0.0, 0.0, -3.0), (0, 0, 0), fov_y=FOV)
    mirror = shading.Material(0.0, 1.0, None, fresnel.ConstantFresnel(1.0))
    imgs = [
        render.render(
            render.Scene(sphere, shading.Coated(mirror, lighting.Environment(m))), cam, RES
        )
        for m in (baked, back)
    ]
    np.testing.assert_array_equal(np.asarray(imgs[0]), np.asarray(imgs[1]))
    assert float(jnp.std(imgs[0])) > 0.01  # the baked map is not uniform


def test_png_of_a_render(tmp_path, sphere, cam, env):
    from PIL import Image

    img = np.asarray(render.render(_scene(sphere, env, kd=0.5), cam, RES, background=0.25))
    path = fio.write_png(tmp_path / "r.png", img, exposure=-1.0)
    got = np.asarray(Image.open(path), np.float64) / 255
    x = np.clip(img * 0.5, 0, 1)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    assert np.abs(got - srgb).max() <= 0.5 / 255 + 1e-9  # rounding to 8 bits
    with pytest.raises(ValueError, match="image must have shape"):
        fio.write_png(tmp_path / "bad.png", np.zeros((2, 2, 2, 3)))
    with pytest.raises(ValueError, match="a PNG needs 1, 3 or 4 channels; got 2"):
        fio.write_png(tmp_path / "bad.png", np.zeros((2, 2, 2)))
    with pytest.raises(ValueError, match="exposure must be within"):
        fio.write_png(tmp_path / "bad.png", img, exposure=1e6)
    assert not (tmp_path / "bad.png").exists()


def test_vmap_over_cameras_equals_one_by_one(sphere, env):
    eyes = jnp.array([[0.0, 0.0, 3.0], [0.5, 0.8, 2.6]])
    scene = _scene(sphere, env, kd=0.5, exponent=None)

    def one(eye):
        cam = C.Camera.look_at(eye, (0, 0, 0), (0, 1, 0), fov_y=FOV, near=0.5, far=10.0)
        return render.render(scene, cam, (16, 16))

    batch = eqx.filter_vmap(one)(eyes)
    for i in range(2):
        # (a traced camera rasterizes with the traced-capacity defaults; same pixels)
        np.testing.assert_allclose(batch[i], one(eyes[i]), rtol=1e-5, atol=1e-6)
