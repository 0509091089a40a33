"""GL rendering (fresnelfit.gl.render, fresnelfit.gl.framebuffer): render to texture by both of
the lecture's methods, the paraboloid vertex shader, GL mipmaps, the feedback-loop guard, the
completeness check, state restoration, and camera views against fresnelfit.render.  (The
cube, paraboloid and dynamic-reflection comparisons with the JAX renderer are rows of
``fresnelfit crosscheck``, run by tests/test_gl_crosscheck.py.)

Independent references: a "direction-coded" sphere around the centre (each vertex's attribute
is its own unit direction from the centre), so a correct reflection map holds, at every texel,
that texel's direction (``texel_directions()``, the maps' own inverse lookup: closed forms),
up to the error of interpolating directions linearly across a triangle; 2x2 box averages in
NumPy for the mip chain; the JAX renderer for shaded views.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import data_synth
from fresnelfit import camera, envmap, fresnel, lighting, mesh, render, shading
from fresnelfit.gl import GLError
from fresnelfit.gl import framebuffer as glfb
from fresnelfit.gl import render as glr

CENTRE = np.array([0.25, -0.5, 0.3])
# uv_sphere(64, 128) of radius 8: triangles span at most 2 pi / 128 = 0.049 rad, and a unit
# vector interpolated linearly across such a chord is short by at most (0.049)^2 / 8 = 3e-4
# and off in direction by less; the sphere is not centred on CENTRE, which skews triangles
# by |CENTRE| / 8 < 0.1 at most.  5e-3 bounds both with margin.
DIRECTION_TOL = 5e-3


@pytest.fixture(scope="module")
def coded():
    """A large sphere whose per-vertex attributes are the unit directions from CENTRE."""
    m = mesh.uv_sphere(64, 128, 8.0)
    d = np.asarray(m.vertices, np.float64) - CENTRE
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return render.Scene(m, attributes=d.astype(np.float32))


@pytest.fixture(scope="module")
def room():
    return data_synth.room(tessellation=8)


@pytest.mark.parametrize("method", glr.METHODS)
def test_cube_faces_hold_their_texel_directions(ctx, coded, method):
    n = 32
    faces = glr.render_cube(ctx, coded, CENTRE, n, method=method)
    assert faces.shape == (6, n, n, 3) and faces.dtype == np.float32
    want = np.asarray(envmap.CubeMap(np.zeros((6, n, n, 1), np.float32)).texel_directions())
    want = want / np.linalg.norm(want, axis=-1, keepdims=True)
    got = faces / np.linalg.norm(faces, axis=-1, keepdims=True)
    # A face mirrored or rotated, or rows flipped, puts directions 90 to 180 degrees off.
    assert np.max(np.abs(got - want)) < DIRECTION_TOL


def test_fbo_and_copy_give_the_same_texels(ctx, room):
    with glr.GLRenderer(ctx, room.scene) as r:
        a = r.render_cube(CENTRE, 32, method="fbo")
        b = r.render_cube(CENTRE, 32, method="copy")
    # Both draw the same pixels; the copy is exact for float32 targets.
    np.testing.assert_array_equal(a, b)


def test_dual_paraboloid_holds_its_texel_directions(ctx, coded):
    n = 48
    halves = glr.render_dual_paraboloid(ctx, coded, CENTRE, n)
    assert halves.shape == (2, n, n, 3)
    zeros = np.zeros((n, n, 1), np.float32)
    want = np.asarray(envmap.DualParaboloid(zeros, zeros).texel_directions())
    # Texels inside each half's disk (outside it the rim clip leaves the clear colour).
    u = (np.arange(n) + 0.5) / n * 2 - 1
    inside = (u[:, None] ** 2 + u[None, :] ** 2) < 0.9**2
    got = halves / np.maximum(np.linalg.norm(halves, axis=-1, keepdims=True), 1e-30)
    assert np.max(np.abs(got - want)[:, inside]) < DIRECTION_TOL
    # Rim clipping: nothing drawn outside the disk but the background (0).
    outside = (u[:, None] ** 2 + u[None, :] ** 2) > 1.1**2
    assert np.all(halves[:, outside] == 0)


def test_gl_mipmaps_are_box_averages(ctx, room):
    levels = glr.render_cube(ctx, room.scene, CENTRE, 16, mipmaps=True)
    assert [lv.shape[1] for lv in levels] == [16, 8, 4, 2, 1]
    for above, below in itertools.pairwise(levels):
        f, n = above.shape[0], above.shape[1] // 2
        box = above.reshape(f, n, 2, n, 2, 3).astype(np.float64).mean(axis=(2, 4))
        # glGenerateMipmap on a power-of-two float texture: the mean of 2x2 texels (float32
        # rounding of the radiance up to 20: 4e-6).
        np.testing.assert_allclose(below, box, atol=1e-5, rtol=0)


def test_feedback_loop_is_refused_before_drawing(ctx, room):
    with glr.GLRenderer(ctx, room.scene) as r:
        tex = r.render_cube_texture(CENTRE, 16)
    try:
        before = glr.read_cube(tex, 3)[0]
        sphere = mesh.uv_sphere(8, 16)
        env = lighting.Environment(envmap.CubeMap(before))
        mirror = shading.Material(0.0, 1.0, None, fresnel.Schlick(1.0))
        scene = render.Scene(sphere, shading.Coated(mirror, env))
        with glr.GLRenderer(ctx, scene, environment=tex) as m:
            with pytest.raises(ValueError, match="feedback loop"):
                m.render_cube_texture(CENTRE, 16, into=tex)
        np.testing.assert_array_equal(glr.read_cube(tex, 3)[0], before)  # nothing drawn
    finally:
        tex.release()
    assert ctx.error == "GL_NO_ERROR"


def test_camera_view_with_supersampling_and_background(ctx):
    rng = np.random.default_rng(5)
    cube = envmap.CubeMap(rng.uniform(0.1, 2.0, (6, 16, 16, 3)).astype(np.float32))
    material = shading.Material(np.array([0.5, 0.3, 0.2]), 1.0, None, fresnel.Dielectric(1.5))
    scene = render.Scene(
        mesh.uv_sphere(24, 48), shading.Coated(material, lighting.Environment(cube))
    )
    cam = camera.Camera(
        camera.look_at((0.3, 0.4, 3.0), (0, 0, 0), (0, 1, 0)), camera.perspective(0.8, 1.5, 0.1, 10)
    )
    # A non-square image (aspect 1.5) with 3 x 3 samples per pixel and the map as background
    # (glossy chains and the other models are rows of fresnelfit crosscheck).
    got = glr.render(ctx, scene, cam, (32, 48), supersample=3, background=cube)
    want = np.asarray(render.render(scene, cam, (32, 48), supersample=3, background=cube))
    assert got.shape == (32, 48, 3)
    err = np.abs(got - want).max(-1)
    # Same float32 formulas and texture reads (1e-5 measured); silhouettes may differ.
    assert np.quantile(err, 0.99) < 1e-4
    assert np.mean(err > 1e-2) < 2e-2
    # A constant background: exactly that colour where nothing is drawn.
    got = glr.render(ctx, scene, cam, (32, 48), background=[0.25, 0.5, 1.0])
    np.testing.assert_array_equal(got[0, 0], np.float32([0.25, 0.5, 1.0]))


def test_gl_state_is_restored(ctx, room):
    import moderngl

    from fresnelfit.gl._gl import _fixed_state, _is_enabled

    gl_blend, gl_depth_test, gl_clip_distance0 = 0x0BE2, 0x0B71, 0x3000

    marker = ctx.simple_framebuffer((4, 4))
    try:
        marker.use()
        ctx.enable_only(moderngl.BLEND)
        state = _fixed_state()
        glr.render_cube(ctx, room.scene, CENTRE, 8, method="copy")
        glr.render_dual_paraboloid(ctx, room.scene, CENTRE, 8)
        assert ctx.fbo is marker
        assert _fixed_state() == state
        assert _is_enabled(gl_blend)
        assert not _is_enabled(gl_depth_test) and not _is_enabled(gl_clip_distance0)
        assert ctx.error == "GL_NO_ERROR"
    finally:
        ctx.enable_only(moderngl.NOTHING)
        ctx.detect_framebuffer(0).use()
        marker.release()


def test_incomplete_render_target_names_status_and_attachment(ctx):
    # A cube texture of 32 with no storage for level 1: attaching level 1 (16 x 16, the target's
    # size) is an attachment with no image, GL_FRAMEBUFFER_INCOMPLETE_ATTACHMENT.
    cube = ctx.texture_cube((32, 32), 4, dtype="f4")
    try:
        with glfb.RenderTarget(ctx, 16) as target:
            with pytest.raises(GLError, match=r"INCOMPLETE.*colour 0"):
                target.attach_cube_face(cube, 2, level=1)
            with pytest.raises(ValueError, match="16x16"):
                target.attach_cube_face(cube, 0, level=0)  # 32 x 32: not the target's size
            with pytest.raises(ValueError, match="face must be"):
                target.attach_cube_face(cube, 6)
            target.attach_own_texture()  # usable again
            assert glfb.framebuffer_status(target.fbo) == "GL_FRAMEBUFFER_COMPLETE"
    finally:
        cube.release()
    assert ctx.error == "GL_NO_ERROR"


def test_what_gl_cannot_render_is_refused(ctx, room):
    sphere = mesh.uv_sphere(8, 16)
    cube = envmap.CubeMap(np.ones((6, 8, 8, 3), np.float32))
    latlong = envmap.LatLong(np.ones((8, 16, 3), np.float32))
    material = shading.Material(0.5)
    with pytest.raises(TypeError, match="Scene"):
        glr.GLRenderer(ctx, sphere)
    with pytest.raises(TypeError, match="no GL counterpart"):
        glr.GLRenderer(ctx, render.Scene(sphere, lambda inputs: inputs.normal))
    with pytest.raises(ValueError, match="CubeMap"):
        glr.GLRenderer(
            ctx, render.Scene(sphere, shading.Coated(material, lighting.Environment(latlong)))
        )
    with pytest.raises(ValueError, match=r"irradiance=SHIrradiance\(bands\)"):
        env = lighting.Environment(cube, irradiance=lighting.BruteIrradiance())
        glr.GLRenderer(ctx, render.Scene(sphere, shading.Coated(material, env)))
    with pytest.raises(ValueError, match=r"specular=ChainPhong\(\)"):
        glossy = shading.Material(0.5, 1.0, 16.0)
        glr.GLRenderer(
            ctx, render.Scene(sphere, shading.Coated(glossy, lighting.Environment(cube)))
        )
    with pytest.raises(ValueError, match="CubeMap"):
        glr.GLRenderer(ctx, room.scene, background=latlong)
    with pytest.raises(ValueError, match="background"):
        glr.GLRenderer(ctx, room.scene, background=np.zeros((4, 4, 3)))
    with glr.GLRenderer(ctx, room.scene) as r:
        with pytest.raises(ValueError, match="method"):
            r.render_cube(CENTRE, 8, method="blit")
        with pytest.raises(ValueError, match="near"):
            r.render_cube(CENTRE, 8, near=0.0)
        with pytest.raises(ValueError, match="center"):
            r.render_dual_paraboloid((0, 0), 8)
    with pytest.raises(ValueError, match="released"):
        r.render_cube(CENTRE, 8)
    assert ctx.error == "GL_NO_ERROR"
