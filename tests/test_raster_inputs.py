"""fresnelfit.raster at its public boundary (issue 10): malformed concrete arguments raise a
ValueError or TypeError naming the argument and what was expected; under ``jit`` only shapes
are checked, and out-of-range indices give NaN or undrawn triangles instead of clamped values.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fresnelfit import raster
from fresnelfit._validate import RequestTooLargeError

V = np.float32([[-0.8, -0.8, 0.0, 1.0], [0.8, -0.8, 0.0, 1.0], [0.0, 0.8, 0.0, 1.0]])
F = np.array([[0, 1, 2]], np.int32)
RES = (8, 8)
ATTR = np.float32([[1.0, 0.0], [0.0, 2.0], [0.5, -1.0]])


@pytest.fixture(scope="module")
def fragments():
    return raster.rasterize(V, F, RES)


# ---- interpolate -------------------------------------------------------------------------------


def test_fewer_attribute_rows_than_vertices_is_an_error(fragments):
    # Before: JAX clamped the gather, and the last row stood in for the missing vertex.
    with pytest.raises(ValueError, match=r"rows of attributes .* it has 2.*faces\[0, 2\] = 2"):
        raster.interpolate(ATTR[:2], fragments, F)


def test_triangle_ids_beyond_the_faces_are_an_error():
    v2 = np.concatenate([V, V * np.float32([0.5, 0.5, 1, 1])])
    two = raster.rasterize(v2, np.array([[0, 1, 2], [3, 4, 5]]), RES)
    assert int(np.asarray(two.triangle_id).max()) == 1
    with pytest.raises(ValueError, match=r"triangle_id holds 1, outside \[-1, 0\]"):
        raster.interpolate(ATTR, two, F)  # the faces of another rasterization


@pytest.mark.parametrize(
    "attributes, faces, exc, match",
    [
        (ATTR[:, 0], F, ValueError, r"attributes must have shape \[V, K\]"),
        (np.full((3, 2), np.nan), F, ValueError, r"attributes must be finite; 3 of 3 rows"),
        (np.array([[1e39, 0.0]] * 3), F, ValueError, "attributes must lie within float32"),
        (ATTR.astype(complex), F, TypeError, "attributes must be an array of real numbers"),
        (ATTR > 0, F, TypeError, "attributes must be an array of real numbers"),
        ("colours", F, TypeError, "attributes must be an array of real numbers"),
        (np.zeros((0, 2)), F, ValueError, "at least one row"),
        (ATTR, F.astype(np.float32), TypeError, "faces must hold integers"),
        (ATTR, F.astype(bool), TypeError, "faces must hold integers"),
        (ATTR, F[0], ValueError, r"faces must have shape \[F, 3\]"),
        (ATTR, np.zeros((0, 3), int), ValueError, "faces must not be empty"),
        (ATTR, [[0, 1, -1]], ValueError, r"faces\[0, 2\] = -1"),
    ],
)
def test_interpolate_rejects_malformed_arguments(fragments, attributes, faces, exc, match):
    with pytest.raises(exc, match=match):
        raster.interpolate(attributes, fragments, faces)


def test_interpolate_rejects_what_is_not_fragments(fragments):
    with pytest.raises(TypeError, match="fragments must be the Fragments"):
        raster.interpolate(ATTR, (fragments.triangle_id, fragments.barycentrics), F)
    bad = raster.Fragments(fragments.triangle_id, fragments.barycentrics[:4], fragments.depth)
    with pytest.raises(ValueError, match=r"barycentrics \[H, W, 3\]"):
        raster.interpolate(ATTR, bad, F)


def test_integer_attributes_are_interpolated_as_floats(fragments):
    # Before: the barycentrics were cast to the attributes' integer dtype (truncated to 0).
    ints = np.array([[0], [10], [20]])
    got = raster.interpolate(ints, fragments, F)
    assert got.dtype == jnp.float32
    np.testing.assert_allclose(got, raster.interpolate(ints.astype(np.float32), fragments, F))
    assert float(got.max()) > 5


def test_out_of_range_indices_under_jit_give_nan_not_clamped_values(fragments):
    # Values cannot be checked under jit; an index past the attributes (here one row short)
    # yields NaN at the pixels that use it, never another vertex's attributes.
    interp = jax.jit(raster.interpolate)
    out = np.asarray(interp(jnp.asarray(ATTR[:2]), fragments, jnp.asarray(F)))
    covered = np.asarray(fragments.mask)
    assert np.isnan(out[covered]).all() and (out[~covered] == 0).all()
    ok = np.asarray(interp(jnp.asarray(ATTR), fragments, jnp.asarray(F)))
    assert np.isfinite(ok).all()


# ---- rasterize ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "clip, faces, kwargs, exc, match",
    [
        ("abc", F, {}, TypeError, "clip_positions must be an array of real numbers"),
        (V.astype(int), F, {}, TypeError, "clip_positions must be floating point"),
        (V[:, :3], F, {}, ValueError, r"clip_positions must have shape \[V, 4\]"),
        (V[:0], F, {}, ValueError, "clip_positions must not be empty"),
        (np.where(V == 1, np.inf, V), F, {}, ValueError, "clip_positions must be finite; 3 of 3"),
        (V.astype(np.float64) * 1e300, F, {}, ValueError, "clip_positions must lie within float32"),
        (V, F.astype(bool), {}, TypeError, "faces must hold integers"),
        (V, [[0, 1], [2]], {}, TypeError, "faces must be an integer array"),
        (V, [[0, 1, 3]], {}, ValueError, r"faces must index the vertices of clip_positions"),
        (V, F, {"clip_distance": np.zeros(2)}, ValueError, r"clip_distance must have shape \[V\]"),
        (V, F, {"clip_distance": np.full(3, np.nan)}, ValueError, "clip_distance must be finite"),
        (V, F, {"clip_distance": list("abc")}, TypeError, "clip_distance must be an array of real"),
        (V, F, {"max_tile_pairs": True}, ValueError, "max_tile_pairs must be a positive int"),
        (V, F, {"max_tile_pairs": 2.5}, ValueError, "max_tile_pairs must be a positive int"),
        (V, F, {"max_clipped_triangles": -1}, ValueError, "max_clipped_triangles must be an int"),
    ],
)
def test_rasterize_rejects_malformed_arguments(clip, faces, kwargs, exc, match):
    with pytest.raises(exc, match=match):
        raster.rasterize(clip, faces, RES, **kwargs)


def test_numpy_integer_capacities_are_accepted():
    fr = raster.rasterize(V, F, RES, max_tile_pairs=np.int64(64), max_clipped_triangles=np.int32(0))
    assert np.asarray(fr.mask).sum() > 10


def test_huge_requests_are_refused_before_allocating(monkeypatch):
    # Before: an OverflowError from inside jit (int32 sizes) or XLA RESOURCE_EXHAUSTED.
    with pytest.raises(RequestTooLargeError, match=r"at 200000 x 200000 pixels needs about"):
        raster.rasterize(V, F, (200000, 200000))
    with pytest.raises(RequestTooLargeError, match="10000000000 triangle-tile pairs"):
        raster.rasterize(V, F, RES, max_tile_pairs=10**10)
    monkeypatch.setenv("FRESNELFIT_MEMORY_LIMIT", str(2**20))  # 1 MiB
    assert np.asarray(raster.rasterize(V, F, RES).mask).any()  # a few KiB: fits
    with pytest.raises(RequestTooLargeError, match=r"smaller (image )?shape"):
        raster.rasterize(V, F, (1024, 1024))
    fr = raster.rasterize(V, F, RES)
    with pytest.raises(RequestTooLargeError, match="interpolating 100000 attributes"):
        raster.interpolate(np.zeros((3, 100000), np.float32), fr, F)


def test_under_jit_out_of_range_faces_and_non_finite_corners_are_not_drawn():
    faces = np.array([[0, 1, 2], [0, 1, 7], [0, 1, -1]], np.int32)
    v = np.concatenate([V, [[np.nan, 0, 0, 1]]]).astype(np.float32)
    faces_nan = np.array([[0, 1, 2], [0, 1, 3]], np.int32)
    draw = jax.jit(lambda c, f: raster.rasterize(c, f, RES).triangle_id)
    ids = np.asarray(draw(jnp.asarray(V), jnp.asarray(faces)))
    assert set(np.unique(ids)) == {-1, 0}
    ids = np.asarray(draw(jnp.asarray(v), jnp.asarray(faces_nan)))
    assert set(np.unique(ids)) == {-1, 0}
    # The same triangle alone, eagerly.
    np.testing.assert_array_equal(ids, np.asarray(raster.rasterize(V, F, RES).triangle_id))


def test_concrete_arguments_closed_over_by_a_caller_jit():
    # Checks and default capacities run on concrete values even inside a caller's jit (they
    # used to hit a ConcretizationTypeError: the checks computed with traced jnp ops).
    attr = jnp.asarray(ATTR)

    @jax.jit
    def image(scale):
        fr = raster.rasterize(V, F, RES)  # V and F: constants of this trace
        return raster.interpolate(attr * scale, fr, F)

    np.testing.assert_allclose(
        image(2.0), 2 * raster.interpolate(ATTR, raster.rasterize(V, F, RES), F), rtol=1e-6
    )
