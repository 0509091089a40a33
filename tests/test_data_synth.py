"""data_synth generators: ground truth is what they claim, noise has the stated statistics."""

from __future__ import annotations

import fresnel_reference as ref
import jax
import numpy as np
import pytest

import data_synth


def test_reflectance_curves_clean_is_exact_fresnel():
    data = data_synth.reflectance_curves(jax.random.key(0), ior=[1.33, 1.5, 2.4], n_angles=50)
    assert data.cos_theta.shape == data.reflectance.shape == (3, 50)
    assert data.cos_theta.dtype == np.float32
    np.testing.assert_array_equal(data.reflectance, data.clean)  # noise_std = 0
    want = ref.dielectric(np.asarray(data.cos_theta), np.asarray(data.ior)[:, None])
    np.testing.assert_allclose(data.clean, want, atol=1e-6)  # float32 evaluation, see fresnel
    # Stratified angles: one per equal step of theta in [0, 90) degrees.
    theta = np.degrees(np.arccos(np.asarray(data.cos_theta)))
    np.testing.assert_array_equal(
        np.floor(theta / (90 / 50)), np.broadcast_to(np.arange(50), (3, 50))
    )


def test_reflectance_curves_noise_statistics_and_determinism():
    key = jax.random.key(7)
    data = data_synth.reflectance_curves(key, ior=np.full(40, 1.5), n_angles=250, noise_std=0.01)
    resid = np.asarray(data.reflectance - data.clean)
    # 10^4 Gaussian samples: the sample std is within 5% of 0.01 with overwhelming probability
    # (its relative standard error is 1/sqrt(2 * 10^4) = 0.7%) and the mean within 5 sigma.
    assert np.std(resid) == pytest.approx(0.01, rel=0.05)
    assert abs(np.mean(resid)) < 5 * 0.01 / np.sqrt(resid.size)
    again = data_synth.reflectance_curves(key, ior=np.full(40, 1.5), n_angles=250, noise_std=0.01)
    np.testing.assert_array_equal(again.reflectance, data.reflectance)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"ior": [1.5, -1.0]}, "ior must be"),
        ({"ior": 1.5, "n_angles": 0}, "n_angles"),
        ({"ior": 1.5, "noise_std": -0.1}, "noise_std"),
        ({"ior": 1.5, "ior_outside": 0.0}, "ior_outside"),
    ],
)
def test_reflectance_curves_rejects_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        data_synth.reflectance_curves(jax.random.key(0), **kwargs)


def _cast_room(r, origin, dirs):
    """Ray casting against the room (inside) and its boxes and panels (outside), float64:
    the radiance seen along each ray and whether the hit is within 0.05 of a silhouette or
    crease (where a texel's centre ray may legitimately pick the neighbour)."""
    n = len(dirs)
    best_t = np.full(n, np.inf)
    colour = np.zeros((n, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        # Room walls: leave the box [-half, half].
        t_wall = (np.sign(dirs) * r.half - origin) / dirs
        axis = np.argmin(np.where(np.isfinite(t_wall), t_wall, np.inf), axis=1)
        t = t_wall[np.arange(n), axis]
        face = 2 * axis + (dirs[np.arange(n), axis] < 0)
        best_t, colour = t, r.wall_colours[face]
        for centre, size, c in r.boxes + r.panels:
            lo, hi = centre - size, centre + size
            t0, t1 = (lo - origin) / dirs, (hi - origin) / dirs
            tn = np.max(np.minimum(t0, t1), axis=1)
            tf = np.min(np.maximum(t0, t1), axis=1)
            hit = (tn <= tf) & (tn > 0) & (tn < best_t)
            best_t = np.where(hit, tn, best_t)
            colour = np.where(hit[:, None], c, colour)
    point = origin + best_t[:, None] * dirs
    # Distance to the nearest edge of any box face, in world units (second-smallest margin).
    near_edge = np.zeros(n, bool)
    for centre, size in [(np.zeros(3), r.half)] + [(b[0], b[1]) for b in r.boxes + r.panels]:
        margin = np.sort(np.abs(np.abs(point - centre) - size), axis=1)[:, 1]
        inside = np.all(np.abs(point - centre) <= size + 1e-6, axis=1)
        near_edge |= inside & (margin < 0.05)
    return colour, near_edge


def test_room_bakes_into_a_cube_map_that_matches_ray_casting():
    from fresnelfit import render

    r = data_synth.room(jax.random.PRNGKey(3), n_boxes=3, tessellation=2)
    origin = np.array([0.5, 0.2, -0.4])
    cube = render.render_cube(r.scene, origin, 48)
    dirs = np.asarray(cube.texel_directions(), np.float64).reshape(-1, 3)
    want, edge = _cast_room(r, origin, dirs)
    got = np.asarray(cube.faces, np.float64).reshape(-1, 3)
    same = np.all(np.abs(got - want) <= 1e-5 * np.maximum(1, want), axis=1)  # float32 sums
    # Constant colours: every texel whose centre ray is clear of silhouettes and creases is
    # exactly the colour of the surface the ray hits.
    assert same[~edge].all(), f"{np.sum(~same[~edge])} texels differ away from edges"
    assert edge.mean() < 0.1
    assert np.any(np.all(got == 20.0, axis=1))  # the emissive panels are seen
