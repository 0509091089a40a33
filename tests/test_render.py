"""fresnelfit.render: views and reflection maps rendered from a reflector agree with ray casting.

The scene is a room (the inside of an axis-aligned box, each wall a tessellated plane) shaded by
a smooth function of the world position; the reference casts rays from the reflector's centre
against the box analytically (float64) and evaluates the same function at the hit point.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from fresnelfit import envmap, mesh, render

HALF = np.array([4.0, 3.0, 5.0])  # the room's half extents
CENTER = np.array([0.6, -0.4, 0.3])


def colour(p):
    return jnp.stack(
        [
            0.5 + 0.4 * jnp.sin(0.9 * p[..., 0] + 0.4 * p[..., 1]),
            0.5 + 0.4 * jnp.cos(0.7 * p[..., 2] - 0.5 * p[..., 0]),
            0.3 + 0.05 * (p[..., 1] + p[..., 2]),
        ],
        -1,
    )


def shader(inputs):
    return colour(inputs.position)


def room(n):
    """The six walls, n x n cells each (vertices duplicated along the room's edges)."""
    # plane() lies in xz facing +y; rotate it onto each wall.
    rots = {
        "+y": np.diag([1.0, 1, 1]),
        "-y": np.diag([1.0, -1, -1]),
        "+x": np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]]),
        "-x": np.array([[0.0, -1, 0], [-1, 0, 0], [0, 0, -1]]),
        "+z": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
        "-z": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
    }
    verts, faces, offset = [], [], 0
    for r in rots.values():
        p = np.asarray(mesh.plane((2, 2), (n, n)).vertices, np.float64)
        f = np.asarray(mesh.plane((2, 2), (n, n)).faces)
        p = p + np.array([0, 1, 0])  # the plane y = 1 of the unit cube [-1, 1]^3
        p = (p @ r.T) * HALF
        verts.append(p)
        faces.append(f + offset)
        offset += len(p)
    m = mesh.Mesh(np.concatenate(verts).astype(np.float32), np.concatenate(faces))
    return render.Scene(m, shader, np.zeros((len(m.vertices), 1)))


def cast(d):
    """Analytic ray casting from CENTER inside the box: hit points and the distance from the
    hit to the nearest room edge (where a texel footprint straddles two walls)."""
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    t = np.min(np.where(d != 0, (np.sign(d) * HALF - CENTER) / np.where(d != 0, d, 1), np.inf), -1)
    hit = CENTER + t[:, None] * d
    gap = np.sort(HALF - np.abs(hit), axis=-1)[:, 1]  # second-smallest: distance to an edge
    return hit, gap


def directions(n, seed):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def room_scene():
    return room(8)


def test_render_cube_matches_ray_casting(room_scene):
    cube = render.render_cube(room_scene, CENTER, 64)
    assert isinstance(cube, envmap.CubeMap) and cube.resolution == (64, 64)
    d = directions(2000, 0)
    hit, gap = cast(d)
    want = np.asarray(colour(jnp.asarray(hit)))
    got = np.asarray(cube.sample(d))
    away = gap > 0.3  # texels near a room edge blend two walls
    # Bilinear lookup of a smooth field sampled at texel centres: error ~ h^2 |f''| / 8, with
    # |f''| up to ~0.4 per unit^2 and h up to 2 / 64 * 5 * 2 = 0.3 world units per texel (a
    # far wall seen near a cube face's corner, where texels stretch 2x): ~5e-3.
    np.testing.assert_allclose(got[away], want[away], atol=8e-3)
    assert np.median(np.abs(got[away] - want[away])) < 1e-3
    # Nearest lookups hit a texel whose centre ray is within half a texel: the error is the
    # field's change over that, and no face is mirrored or swapped (that would be O(1)).
    near = np.asarray(cube.sample(d, filter="nearest"))
    assert np.max(np.abs(near[away] - want[away])) < 0.08


def test_render_dual_paraboloid_error_falls_with_tessellation():
    d = directions(2000, 1)
    hit, gap = cast(d)
    want = np.asarray(colour(jnp.asarray(hit)))
    away = gap > 0.3
    errors = []
    for n in (2, 8, 32):
        dp = render.render_dual_paraboloid(room(n), CENTER, 96)
        assert isinstance(dp, envmap.DualParaboloid)
        got = np.asarray(dp.sample(d))
        errors.append(np.median(np.abs(got[away] - want[away])))
    # The per-vertex transform bends nothing: long edges cut the paraboloid's curve as chords,
    # so coarse walls are visibly wrong; the error falls as the cells shrink, towards the
    # texel-sampling floor.
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 5e-3 and errors[0] > 4 * errors[2]


def test_render_view_and_validation(room_scene):
    from fresnelfit import camera

    ahead = CENTER + np.array([0, 0, -1])
    cam = camera.Camera.look_at(CENTER, ahead, (0, 1, 0), np.pi / 2, 1.0, 0.01, 50)
    img = render.render(room_scene, cam, (33, 33))
    # The centre pixel looks straight down -Z at the wall z = -5.
    want = np.asarray(colour(jnp.asarray([CENTER[0], CENTER[1], -HALF[2]])))
    np.testing.assert_allclose(np.asarray(img[16, 16]), want, atol=1e-5)
    with pytest.raises(TypeError, match="Scene"):
        render.render_cube(room_scene.mesh, CENTER, 8)
    with pytest.raises(ValueError, match="center"):
        render.render_cube(room_scene, [0, 0], 8)
    with pytest.raises(ValueError, match="near"):
        render.render_dual_paraboloid(room_scene, CENTER, 8, near=0.0)
    with pytest.raises(ValueError, match="attributes"):
        render.Scene(room_scene.mesh, attributes=np.zeros((3, 1)))


# ---- malformed inputs (issue 10) ---------------------------------------------------------------


@pytest.fixture(scope="module")
def small_scene():
    """A unit box seen from +z: small, so the 8 x 8 and 8 x 12 renders compile quickly."""
    from fresnelfit import camera

    box = mesh.box()
    colours = np.asarray(box.vertices) + 0.5  # in [0, 1]
    cam8 = camera.Camera.look_at((0.3, 0.4, 3.0), (0.0, 0.0, 0.0), fov_y=0.8)
    cam12 = camera.Camera.look_at((0.3, 0.4, 3.0), (0.0, 0.0, 0.0), fov_y=0.8, aspect=1.5)
    return box, colours, cam8, cam12


def scalar_shader(inputs):  # returns [H, W]: one channel without its axis
    return inputs.attributes[..., 0]


def int_shader(inputs):
    return (inputs.attributes * 255).astype(jnp.int32)


@pytest.mark.parametrize("resolution", [(8, 8), (8, 12)])
def test_shader_output_of_wrong_shape_names_the_shader(small_scene, resolution):
    # Before: an (8, 8, 8) image at 8 x 8 (broadcast silently) and a bare broadcasting error
    # at 8 x 12.
    box, colours, cam8, cam12 = small_scene
    cam = cam8 if resolution == (8, 8) else cam12
    scene = render.Scene(box, scalar_shader, colours)
    h, w = resolution
    with pytest.raises(
        ValueError,
        match=rf"shader 'scalar_shader' must return shape \[H, W, C\] = \[{h}, {w}, C\].*"
        rf"got \[{h}, {w}\]",
    ):
        render.render(scene, cam, resolution)


def test_shader_output_must_be_a_floating_array(small_scene):
    box, colours, cam8, _ = small_scene
    # Before: an int32 image whose background 0.5 was truncated to 0.
    with pytest.raises(TypeError, match="shader 'int_shader' must return floating-point"):
        render.render(render.Scene(box, int_shader, colours), cam8, (8, 8), background=0.5)
    with pytest.raises(TypeError, match=r"must return an array of shape \[H, W, C\]"):
        render.render(render.Scene(box, lambda inputs: None, colours), cam8, (8, 8))
    # The default shader returns the attributes: K = 0 columns are no image.
    with pytest.raises(ValueError, match=r"the default shader.*C >= 1"):
        render.render(render.Scene(box, attributes=np.zeros((box.num_vertices, 0))), cam8, (8, 8))


def test_render_checks_camera_background_and_resolution(small_scene):
    box, colours, cam8, _ = small_scene
    scene = render.Scene(box, attributes=colours)
    img = render.render(scene, cam8, (8, 8), background=(0.0, 0.25, 1.0))
    assert img.shape == (8, 8, 3) and img.dtype == jnp.float32
    corner = np.asarray(img[0, 0])  # the box does not reach the corner
    np.testing.assert_array_equal(corner, [0.0, 0.25, 1.0])
    with pytest.raises(TypeError, match=r"camera must be a fresnelfit\.camera\.Camera; got nd"):
        render.render(scene, np.eye(4), (8, 8))
    with pytest.raises(ValueError, match=r"background must be a scalar, \[C\] = \[3\]"):
        render.render(scene, cam8, (8, 8), background=[0.0, 1.0])
    with pytest.raises(ValueError, match="background must be finite"):
        render.render(scene, cam8, (8, 8), background=np.nan)
    with pytest.raises(TypeError, match="background must be real numbers"):
        render.render(scene, cam8, (8, 8), background="black")
    with pytest.raises(ValueError, match="shape must be"):
        render.render(scene, cam8, (8, 0))
    with pytest.raises(TypeError, match="unexpected keyword argument 'cull'"):
        render.render(scene, cam8, (8, 8), cull=True)


def test_scene_attributes_must_be_finite_real_numbers(small_scene):
    box = small_scene[0]
    v = box.num_vertices
    with pytest.raises(ValueError, match="attributes must be finite"):
        render.Scene(box, attributes=np.full((v, 3), np.nan))
    with pytest.raises(ValueError, match=r"attributes must be finite.*float32's range"):
        render.Scene(box, attributes=np.full((v, 3), 1e39))  # inf once stored as float32
    with pytest.raises(TypeError, match="attributes must be real numbers; got dtype complex"):
        render.Scene(box, attributes=np.ones((v, 3), complex))  # before: imaginary parts dropped
    with pytest.raises(TypeError, match="attributes must be real numbers"):
        render.Scene(box, attributes=np.ones((v, 3), bool))
    with pytest.raises(
        TypeError, match=r"shader must be a fresnelfit\.shading shader or a callable"
    ):
        render.Scene(box, "phong", np.ones((v, 3)))
    assert render.Scene(box, attributes=np.ones((v, 2), np.int64)).attributes.dtype == jnp.float32


def test_reflection_map_arguments(small_scene):
    scene = render.Scene(small_scene[0], attributes=small_scene[1])
    for bad in (True, 0, 4.0, "8"):
        with pytest.raises(ValueError, match="size must be a positive int"):
            render.render_cube(scene, (0.0, 0.0, 0.0), bad)
    with pytest.raises(TypeError, match="near must be a real number"):
        render.render_cube(scene, (0.0, 0.0, 0.0), 4, near="a")
    with pytest.raises(ValueError, match=r"far .* must be finite"):
        render.render_dual_paraboloid(scene, (0.0, 0.0, 0.0), 4, far=np.nan)
    with pytest.raises(ValueError, match="need 0 < near < far"):
        render.render_cube(scene, (0.0, 0.0, 0.0), 4, near=2.0, far=1.0)
    with pytest.raises(TypeError, match="center must be real numbers"):
        render.render_cube(scene, ("a", "b", "c"), 4)


def test_huge_images_are_refused_before_allocating(small_scene, monkeypatch):
    from fresnelfit._validate import RequestTooLargeError

    box, colours, cam8, _ = small_scene
    scene = render.Scene(box, attributes=colours)
    # Before: an OverflowError from inside a jitted function (int32 sizes), or an XLA
    # RESOURCE_EXHAUSTED after minutes.
    with pytest.raises(RequestTooLargeError, match=r"at 1000000 x 1000000 pixels needs about"):
        render.render(scene, cam8, (10**6, 10**6))
    with pytest.raises(RequestTooLargeError):
        render.render_cube(scene, (0.0, 0.0, 0.0), 10**6)
    monkeypatch.setenv("FRESNELFIT_MEMORY_LIMIT", str(2**20))  # 1 MiB: 8 x 8 still fits
    assert render.render(scene, cam8, (8, 8)).shape == (8, 8, 3)
    with pytest.raises(RequestTooLargeError, match=r"smaller (image )?shape"):
        render.render(scene, cam8, (512, 512))


def test_the_views_of_a_cube_share_one_compiled_rasterizer(room_scene):
    """render_cube rasterizes its six faces with one capacity (raster.capacities over the
    faces): one compilation of the rasterizer, not one per face's own need; and the shared
    capacity is the largest single face's, with the same fragments as each face's own."""
    import importlib

    from fresnelfit import camera, raster

    rast = importlib.import_module("fresnelfit.raster.rasterize")._rasterize
    before = rast._cache_size()
    render.render_cube(room_scene, CENTER, 72)  # a size no other test here uses
    assert rast._cache_size() == before + 1
    proj = camera.perspective(np.pi / 2, 1.0, 0.01, 100.0)
    faces = room_scene.mesh.faces
    clips = [
        camera.Camera(camera.cube_face_view(k, np.asarray(CENTER)), proj).project(
            room_scene.mesh.vertices
        )
        for k in range(6)
    ]
    single = [raster.capacities(c, faces, (72, 72)) for c in clips]
    assert len({p for p, _ in single}) > 1  # the faces do need different capacities
    shared = raster.capacities(jnp.stack(clips), faces, (72, 72))
    assert shared == (max(p for p, _ in single), max(c for _, c in single))
    own = raster.rasterize(clips[0], faces, (72, 72))
    big = raster.rasterize(
        clips[0], faces, (72, 72), max_tile_pairs=shared[0], max_clipped_triangles=shared[1]
    )
    np.testing.assert_array_equal(np.asarray(own.triangle_id), np.asarray(big.triangle_id))
    np.testing.assert_array_equal(np.asarray(own.barycentrics), np.asarray(big.barycentrics))
    with pytest.raises(ValueError, match="one row per view"):
        raster.capacities(jnp.stack(clips), faces, (72, 72), clip_distance=jnp.ones((2, 8)))
