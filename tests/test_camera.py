"""Cameras: gluLookAt, gluPerspective and glOrtho matrices, the Camera value, the image convention.

References are written out independently here (NumPy, float64, in the form the GLU/GL manuals give
them: gluLookAt as a rotation times a translation); the image convention is checked from its
definition (pixel (i, j) centre at x = -1 + (2j + 1)/W, y = 1 - (2i + 1)/H, row 0 at the top).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from fresnelfit import camera
from fresnelfit.camera import Camera

# ---- independent references ----------------------------------------------------------------


def glu_perspective(fov_y, aspect, near, far):
    f = math.cos(fov_y / 2) / math.sin(fov_y / 2)
    return np.array(
        [
            [f / aspect, 0, 0, 0],
            [0, f, 0, 0],
            [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)],
            [0, 0, -1, 0],
        ]
    )


def gl_ortho(l, r, b, t, n, f):  # noqa: E741
    return np.array(
        [
            [2 / (r - l), 0, 0, -(r + l) / (r - l)],
            [0, 2 / (t - b), 0, -(t + b) / (t - b)],
            [0, 0, -2 / (f - n), -(f + n) / (f - n)],
            [0, 0, 0, 1],
        ]
    )


def glu_look_at(eye, target, up):
    """As the GLU manual: M = [s; u; -f] (rows), then glTranslated(-eye)."""
    eye, target, up = (np.asarray(a, np.float64) for a in (eye, target, up))
    f = (target - eye) / np.linalg.norm(target - eye)
    s = np.cross(f, up / np.linalg.norm(up))
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    t = np.eye(4)
    t[:3, 3] = -eye
    return m @ t


def pixel_centre_ndc(i, j, h, w):
    return -1 + (2 * j + 1) / w, 1 - (2 * i + 1) / h


def homog(p):
    return np.append(np.asarray(p, np.float64), 1.0)


# ---- strategies ----------------------------------------------------------------------------

coord = st.floats(-10, 10, allow_nan=False, width=64)
vec3 = st.tuples(coord, coord, coord).map(np.array)


@st.composite
def cameras(draw):
    """A float64 perspective camera: eye, target, up (not near-parallel), fov, aspect, near, far."""
    eye = draw(vec3)
    offset = draw(vec3)
    assume(np.linalg.norm(offset) > 0.1)
    up = draw(vec3)
    assume(np.linalg.norm(up) > 0.1)
    sin = np.linalg.norm(np.cross(offset, up)) / (np.linalg.norm(offset) * np.linalg.norm(up))
    assume(sin > 0.05)
    fov = draw(st.floats(0.2, 2.8))
    aspect = draw(st.floats(0.3, 3.0))
    near = draw(st.floats(0.01, 1.0))
    far = near * draw(st.floats(2.0, 1000.0))
    return eye, eye + offset, up, fov, aspect, near, far


def f64(x):
    return np.asarray(x, np.float64)


# ---- perspective / orthographic --------------------------------------------------------------


@pytest.mark.parametrize(
    "fov_y, aspect, near, far",
    [(math.pi / 3, 1.0, 0.1, 100.0), (0.3, 16 / 9, 1.0, 2.0), (2.5, 0.5, 1e-3, 1e5)],
)
def test_perspective_is_glu_perspective(fov_y, aspect, near, far):
    m = camera.perspective(fov_y, aspect, near, far)
    assert m.dtype == jnp.float32 and m.shape == (4, 4)
    ref = glu_perspective(fov_y, aspect, near, far)
    np.testing.assert_allclose(m, ref, rtol=2e-6, atol=1e-7)
    # Without x64, float64 arguments are computed in float32 too (JAX's default).
    m64 = camera.perspective(*(np.float64(x) for x in (fov_y, aspect, near, far)))
    assert m64.dtype == jnp.float32
    np.testing.assert_allclose(m64, ref, rtol=2e-6, atol=1e-7)


@pytest.mark.x64  # float64 arguments keep float64 only with x64 on
@pytest.mark.parametrize(
    "fov_y, aspect, near, far",
    [(math.pi / 3, 1.0, 0.1, 100.0), (0.3, 16 / 9, 1.0, 2.0), (2.5, 0.5, 1e-3, 1e5)],
)
def test_perspective_in_float64_is_glu_perspective(fov_y, aspect, near, far):
    m64 = camera.perspective(*(np.float64(x) for x in (fov_y, aspect, near, far)))
    assert m64.dtype == jnp.float64
    np.testing.assert_allclose(m64, glu_perspective(fov_y, aspect, near, far), rtol=1e-14, atol=0)
    # Python scalars never promote, even with x64 on.
    assert camera.perspective(fov_y, aspect, near, far).dtype == jnp.float32


@pytest.mark.x64  # checks to 1e-12: float64 computation
def test_perspective_depth_range_and_centre():
    near, far = 0.5, 20.0
    m = np.asarray(camera.perspective(np.float64(1.1), np.float64(1.7), np.float64(near), far))
    rng = np.random.default_rng(3)
    for z, ndc_z in ((-near, -1.0), (-far, 1.0)):
        for x, y in rng.uniform(-0.2, 0.2, (5, 2)):
            c = m @ np.array([x * near, y * near, z, 1.0])
            np.testing.assert_allclose(c[2] / c[3], ndc_z, atol=1e-12)
            np.testing.assert_allclose(
                camera.ndc_to_depth(c[2] / c[3]), (ndc_z + 1) / 2, atol=1e-12
            )
    c = m @ np.array([0.0, 0.0, -3.0, 1.0])  # straight ahead
    np.testing.assert_allclose(c[:2] / c[3], [0, 0], atol=1e-15)
    assert c[3] == pytest.approx(3.0)  # w is the distance along the view axis
    # The frustum's top edge at the near plane maps to NDC y = 1.
    c = m @ np.array([0.0, near * math.tan(1.1 / 2), -near, 1.0])
    np.testing.assert_allclose(c[1] / c[3], 1.0, rtol=1e-12)


@pytest.mark.parametrize(
    "args, message",
    [
        ((0.0, 1.0, 0.1, 10.0), "fov_y"),
        ((math.pi, 1.0, 0.1, 10.0), "fov_y"),
        ((1.0, 0.0, 0.1, 10.0), "aspect"),
        ((1.0, 1.0, 0.0, 10.0), "near"),
        ((1.0, 1.0, -1.0, 10.0), "near"),
        ((1.0, 1.0, 1.0, 1.0), "far must be greater than near"),
        ((1.0, 1.0, 2.0, 1.0), "far must be greater than near"),
        ((1.0, 1.0, 0.1, math.inf), "far"),
        ((math.nan, 1.0, 0.1, 10.0), "fov_y"),
        (((1.0, 2.0), 1.0, 0.1, 10.0), "fov_y must be a scalar"),
    ],
)
def test_perspective_rejects_invalid_arguments(args, message):
    with pytest.raises(ValueError, match=message):
        camera.perspective(*args)


def test_orthographic_is_gl_ortho_and_maps_the_box_to_the_cube():
    args = (-2.0, 3.0, -1.0, 0.5, 0.25, 7.0)
    m = camera.orthographic(*args)
    assert m.dtype == jnp.float32
    np.testing.assert_allclose(m, gl_ortho(*args), rtol=1e-6, atol=1e-7)
    m64 = np.asarray(camera.orthographic(*(np.float64(a) for a in args)))
    l, r, b, t, n, f = args  # noqa: E741
    for x, nx in ((l, -1), (r, 1)):
        for y, ny in ((b, -1), (t, 1)):
            for z, nz in ((-n, -1), (-f, 1)):
                np.testing.assert_allclose(m64 @ [x, y, z, 1], [nx, ny, nz, 1], atol=1e-14)


@pytest.mark.parametrize("equal", ["left", "bottom", "near"])
def test_orthographic_rejects_empty_boxes(equal):
    args = {"left": -1.0, "right": 1.0, "bottom": -1.0, "top": 1.0, "near": 0.1, "far": 10.0}
    pair = {"left": "right", "bottom": "top", "near": "far"}[equal]
    args[pair] = args[equal]
    with pytest.raises(ValueError, match=f"{equal} and {pair} must differ"):
        camera.orthographic(**args)


# ---- look_at ---------------------------------------------------------------------------------


@pytest.mark.x64  # checks to 1e-12: float64 computation
@given(cameras())
def test_look_at_matches_glu_and_maps_eye_and_target(cam):
    eye, target, up = cam[:3]
    v = np.asarray(camera.look_at(f64(eye), f64(target), f64(up)))
    np.testing.assert_allclose(v, glu_look_at(eye, target, up), atol=1e-12)
    np.testing.assert_allclose(v @ homog(eye), [0, 0, 0, 1], atol=1e-12)
    dist = np.linalg.norm(target - eye)
    np.testing.assert_allclose(v @ homog(target), [0, 0, -dist, 1], atol=1e-11 * (1 + dist))
    r = v[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-13)
    assert np.linalg.det(r) == pytest.approx(1.0)
    assert (r @ up)[1] > 0  # up lands in the upper half of the eye's YZ plane
    assert (r @ up)[0] == pytest.approx(0, abs=1e-12 * np.linalg.norm(up))


def test_look_at_float32_default_and_python_scalars_do_not_promote():
    v = camera.look_at((1.0, 2.0, 3.0), (0.0, 0.0, 0.0))
    assert v.dtype == jnp.float32
    np.testing.assert_allclose(v, glu_look_at((1, 2, 3), (0, 0, 0), (0, 1, 0)), atol=1e-6)
    # Without x64 a float64 argument is computed in float32 (JAX's default) ...
    assert camera.look_at(f64([1, 2, 3]), (0.0, 0.0, 0.0)).dtype == jnp.float32


@pytest.mark.x64
def test_look_at_keeps_float64_with_x64():
    # ... and with x64 on it keeps float64; Python scalars still do not promote.
    assert camera.look_at(f64([1, 2, 3]), (0.0, 0.0, 0.0)).dtype == jnp.float64
    assert camera.look_at((1.0, 2.0, 3.0), (0.0, 0.0, 0.0)).dtype == jnp.float32


@pytest.mark.parametrize(
    "eye, target, up, message",
    [
        ((1.0, 2.0, 3.0), (1.0, 2.0, 3.0), (0, 1, 0), "eye and target must differ"),
        ((0.0, 0.0, 0.0), (0.0, 5.0, 0.0), (0, 1, 0), "parallel"),
        ((0.0, 0.0, 0.0), (0.0, -5.0, 0.0), (0, 2, 0), "parallel"),
        ((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0, 0, 0), "up must be a non-zero"),
        ((0.0, 0.0), (0.0, 0.0, -1.0), (0, 1, 0), r"eye must be a point of shape \[3\]"),
        ((0.0, 0.0, math.nan), (0.0, 0.0, -1.0), (0, 1, 0), "eye must be finite"),
    ],
)
def test_look_at_rejects_degenerate_input(eye, target, up, message):
    with pytest.raises(ValueError, match=message):
        camera.look_at(eye, target, up)


def test_look_at_accepts_up_not_perpendicular_to_the_view():
    v = camera.look_at(f64([0, 0, 0]), f64([0, -1, -1]), f64([0, 1, 0]))
    np.testing.assert_allclose(v, glu_look_at((0, 0, 0), (0, -1, -1), (0, 1, 0)), atol=1e-15)


# ---- Camera ----------------------------------------------------------------------------------


def make_camera(cam):
    return Camera.look_at(*(f64(x) for x in cam))


@pytest.mark.x64  # checks to 1e-10: float64 computation
@given(cameras())
def test_camera_round_trips_and_eye(cam):
    c = make_camera(cam)
    eye, target, up, fov, aspect, near, far = cam
    np.testing.assert_allclose(
        c.world_to_clip, glu_perspective(fov, aspect, near, far) @ glu_look_at(eye, target, up),
        rtol=1e-10, atol=1e-10,
    )  # fmt: skip
    np.testing.assert_allclose(c.eye, eye, atol=1e-10 * (1 + np.abs(eye).max()))
    rng = np.random.default_rng(0)
    p = rng.uniform(-5, 5, (16, 3))
    clip = np.asarray(c.project(p))
    assert clip.shape == (16, 4)
    back = clip @ np.asarray(c.clip_to_world).T
    np.testing.assert_allclose(back[:, :3] / back[:, 3:], p, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(c.clip_to_world @ c.world_to_clip, np.eye(4), atol=1e-7)


def test_project_batches_and_keeps_float32():
    c = Camera.look_at((0.0, 1.0, 5.0), (0.0, 0.0, 0.0), fov_y=1.0, aspect=1.5)
    assert c.view.dtype == jnp.float32 and c.projection.dtype == jnp.float32
    p = np.random.default_rng(1).normal(size=(2, 3, 3)).astype(np.float32)
    clip = c.project(p)
    assert clip.shape == (2, 3, 4) and clip.dtype == jnp.float32
    ph = np.append(p, np.ones((2, 3, 1)), axis=-1)
    ref = np.einsum("ij,abj->abi", np.asarray(c.world_to_clip, np.float64), ph)
    np.testing.assert_allclose(clip, ref, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match=r"points must have shape \[\.\.\., 3\]"):
        c.project(np.zeros((4, 2)))


@pytest.mark.parametrize(
    "view, projection, message",
    [
        (np.eye(3), np.eye(4), "view must be a 4x4 matrix"),
        (np.eye(4), np.zeros((4, 4)), "projection must be invertible"),
        (np.diag([1.0, 1, 1, 2]), np.eye(4), r"view must be an affine .*last row \(0, 0, 0, 1\)"),
        (np.full((4, 4), np.nan), np.eye(4), "view must be finite"),
    ],
)
def test_camera_rejects_invalid_matrices(view, projection, message):
    with pytest.raises(ValueError, match=message):
        Camera(view, projection)


# ---- the image convention --------------------------------------------------------------------


def test_ray_directions_row_0_is_the_top_and_column_0_the_left():
    c = Camera.look_at((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), fov_y=1.2, aspect=2.0)
    d = np.asarray(c.ray_directions((6, 8)))
    assert d.shape == (6, 8, 3) and d.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1, atol=1e-6)
    assert np.all(d[0, :, 1] > d[-1, :, 1])  # level camera: the first row looks up
    assert np.all(d[0, :, 1] > 0) and np.all(d[-1, :, 1] < 0)
    assert np.all(d[:, 0, 0] < 0) and np.all(d[:, -1, 0] > 0)  # column 0 at NDC x = -1: left
    # The top-left ray leaves through the top-left corner region of the frustum.
    ty, tx = math.tan(0.6), 2.0 * math.tan(0.6)
    x, y = pixel_centre_ndc(0, 0, 6, 8)
    ref = np.array([x * tx, y * ty, -1.0])
    np.testing.assert_allclose(d[0, 0], ref / np.linalg.norm(ref), atol=1e-6)


@pytest.mark.x64  # checks to 1e-14: float64 computation
@pytest.mark.parametrize("resolution", [(5, 7), (1, 1), (9, 3)])
def test_centre_pixel_ray_is_the_view_direction(resolution):
    eye, target = f64([1.0, -2.0, 0.5]), f64([-3.0, 4.0, 2.0])
    c = Camera.look_at(eye, target, f64([0, 0, 1]), 0.9, 1.3, 0.1, 50.0)
    d = np.asarray(c.ray_directions(resolution))
    h, w = resolution
    forward = (target - eye) / np.linalg.norm(target - eye)
    np.testing.assert_allclose(d[h // 2, w // 2], forward, atol=1e-14)


@pytest.mark.x64  # checks to 1e-8 in NDC for far / near up to 1000: float64 computation
@given(cameras(), st.integers(0, 6), st.integers(0, 10), st.floats(0.05, 20.0))
def test_points_along_a_ray_project_onto_its_pixel_centre(cam, i, j, t):
    h, w = 7, 11
    c = make_camera(cam)
    d = np.asarray(c.ray_directions((h, w)))
    eye, near = cam[0], cam[5]
    clip = np.asarray(c.project(eye + (near + t) * d[i, j]))
    assert clip[3] > 0
    np.testing.assert_allclose(clip[:2] / clip[3], pixel_centre_ndc(i, j, h, w), atol=1e-8)
    px = np.asarray(camera.ndc_to_pixel(clip[:2] / clip[3], (h, w)))
    np.testing.assert_allclose(px, [j + 0.5, i + 0.5], atol=1e-7)  # (x, y) = (column, row)
    assert tuple(np.floor(px).astype(int)) == (j, i)


def test_ray_directions_float32_far_from_the_origin():
    # Directions are computed in eye space (no cancellation against the eye position) and from
    # the near plane to mid-depth (far / near = 1e8 > 1 / eps: the far plane is degenerate).
    eye = np.array([1e4, 2e4, -3e4], np.float32)
    c = Camera.look_at(eye, eye + np.float32([0, 0, -1]), fov_y=1.0, near=1e-3, far=1e5)
    d = np.asarray(c.ray_directions((3, 3)))
    np.testing.assert_allclose(d[1, 1], [0, 0, -1], atol=1e-6)
    x, y = pixel_centre_ndc(0, 2, 3, 3)
    ref = np.array([x * math.tan(0.5), y * math.tan(0.5), -1.0])
    np.testing.assert_allclose(d[0, 2], ref / np.linalg.norm(ref), atol=2e-6)


def test_orthographic_rays_are_all_the_view_direction():
    view = camera.look_at(f64([0, 5, 0]), f64([0, 0, 0]), f64([0, 0, -1]))
    c = Camera(view, camera.orthographic(-2.0, 2.0, -1.0, 1.0, 0.5, 10.0))
    d = np.asarray(c.ray_directions((4, 5)))
    np.testing.assert_allclose(d, np.broadcast_to([0, -1, 0], (4, 5, 3)), atol=1e-6)


@pytest.mark.x64  # float64 conversions checked to 1e-15
def test_pixel_and_ndc_conversions_are_inverse_and_follow_the_convention():
    h, w = 4, 6
    i, j = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    centres = np.stack([j + 0.5, i + 0.5], -1).astype(np.float64)  # (x, y) = (column, row)
    ndc = np.asarray(camera.pixel_to_ndc(centres, (h, w)))
    np.testing.assert_allclose(ndc[..., 0], -1 + (2 * j + 1) / w, atol=1e-15)
    np.testing.assert_allclose(ndc[..., 1], 1 - (2 * i + 1) / h, atol=1e-15)
    np.testing.assert_allclose(camera.ndc_to_pixel(ndc, (h, w)), centres, atol=1e-14)
    # Image corners: NDC (-1, 1) is the top-left corner (0, 0), (1, -1) the bottom-right (W, H).
    corners = camera.ndc_to_pixel(f64([[-1, 1], [1, -1]]), (h, w))
    np.testing.assert_allclose(corners, [[0, 0], [w, h]])
    assert camera.pixel_to_ndc([0.5, 0.5], (h, w)).dtype == jnp.float32


@pytest.mark.parametrize("resolution", [(0, 4), (4,), (2.0, 3), "64x64", (True, 2)])
def test_resolution_must_be_two_positive_integers(resolution):
    c = Camera.look_at((0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="shape must be"):
        c.ray_directions(resolution)
    with pytest.raises(ValueError, match="shape must be"):
        camera.ndc_to_pixel([0.0, 0.0], resolution)


# ---- transformations ---------------------------------------------------------------------------


def test_camera_works_under_jit_vmap_and_grad():
    def loss(eye):
        c = Camera.look_at(eye, jnp.zeros(3), fov_y=1.0)
        clip = c.project(jnp.array([0.3, 0.2, -0.1]))
        return jnp.sum(clip[:2] / clip[3]) + jnp.sum(c.ray_directions((3, 3))[0, 0])

    eye = jnp.array([1.0, 2.0, 3.0], jnp.float32)
    g = jax.jit(jax.grad(loss))(eye)
    assert g.dtype == jnp.float32 and np.all(np.isfinite(g)) and np.any(g != 0)
    # Against central differences (float32: step 1e-3, truncation ~1e-6, rounding ~1e-4).
    loss32 = jax.jit(loss)
    fd = [(loss32(eye + 1e-3 * k) - loss32(eye - 1e-3 * k)) / 2e-3 for k in np.eye(3, dtype="f4")]
    np.testing.assert_allclose(g, fd, rtol=2e-3, atol=2e-3)
    # Stacked cameras: a pytree that vmaps.
    eyes = jnp.array([[0.0, 0.0, 2.0], [0.0, 0.0, 4.0]])
    cams = jax.vmap(lambda e: Camera.look_at(e, jnp.zeros(3)))(eyes)
    np.testing.assert_allclose(jax.vmap(lambda c: c.eye)(cams), eyes, atol=1e-6)


def test_traced_degenerate_look_at_gives_zero_rows_and_finite_gradients():
    fn = jax.jit(lambda e: camera.look_at(e, jnp.zeros(3), jnp.array([0.0, 1.0, 0.0])))
    v = fn(jnp.array([0.0, 3.0, 0.0]))  # up parallel to the view direction
    np.testing.assert_array_equal(v[0, :3], 0)
    g = jax.grad(lambda e: jnp.sum(fn(e)))(jnp.array([0.0, 3.0, 0.0]))
    assert np.all(np.isfinite(g))


# ---- arguments that float32 cannot hold, degenerate in float32, too large ------------------


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: camera.perspective(1.0, 1.0, 0.1, 1e39), "far must be representable in float32"),
        (lambda: camera.perspective(1.0, 1.0, 1e-50, 1.0), "near must be representable"),
        (lambda: camera.look_at((1e39, 0.0, 0.0), (0.0, 0.0, 0.0)), "eye must be representable"),
        (lambda: Camera(np.diag([1e39, 1, 1, 1]), np.eye(4)), "view must be representable"),
        (
            lambda: Camera.look_at((0.0, 0.0, 1.0), (0.0, 0.0, 0.0)).project([[1e39, 0.0, 0.0]]),
            "points must be representable",
        ),
        # Distinct in float64, equal in float32 (the dtype computed in without x64).
        (lambda: camera.look_at(f64([1, 0, 0]), f64([1 + 1e-12, 0, 0])), "eye and target"),
        (lambda: camera.perspective(1.0, 1.0, 1.0, f64(1 + 1e-12)), "far must be greater"),
        (lambda: camera.orthographic(-1.0, 1.0, -1.0, 1.0, 0.1, f64(0.1 + 1e-12)), "near and far"),
        (lambda: camera.perspective(60.0, 1.0, 0.1, 10.0), r"fov_y \(radians\)"),  # degrees
        (lambda: camera.perspective(1.0, 1.0, True, 10.0), "near must be a real number"),
    ],
)
def test_arguments_float32_cannot_represent_are_refused(call, message):
    # Before: 1e39 became inf and 1e-50 became 0 silently (NaN or singular matrices), and two
    # points equal in float32 gave a view matrix with zero rows.
    with pytest.raises((ValueError, TypeError), match=message):
        call()


def test_ray_directions_refuse_images_too_large_for_memory(monkeypatch):
    from fresnelfit._validate import RequestTooLargeError

    c = Camera.look_at((0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
    with pytest.raises(RequestTooLargeError, match=r"ray directions for 1000000 x 1000000"):
        c.ray_directions((10**6, 10**6))
    monkeypatch.setenv("FRESNELFIT_MEMORY_LIMIT", str(2**20))  # 1 MiB
    with pytest.raises(RequestTooLargeError, match=r"smaller (image )?shape"):
        c.ray_directions((1000, 1000))
    assert c.ray_directions((8, 8)).shape == (8, 8, 3)  # 16 KiB: fits


def test_pixel_and_ndc_conversions_in_float32():
    # The float32 counterpart of the x64 test above (float32 rounding: 2^-23 of the values).
    h, w = 4, 6
    i, j = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    centres = np.stack([j + 0.5, i + 0.5], -1)
    ndc = np.asarray(camera.pixel_to_ndc(centres, (h, w)))
    assert ndc.dtype == np.float32
    np.testing.assert_allclose(ndc[..., 0], -1 + (2 * j + 1) / w, atol=2e-7)
    np.testing.assert_allclose(ndc[..., 1], 1 - (2 * i + 1) / h, atol=2e-7)
    np.testing.assert_allclose(camera.ndc_to_pixel(ndc, (h, w)), centres, atol=1e-6)
