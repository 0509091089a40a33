"""fresnelfit.sh at its public boundary: directions are treated as envmap.sample treats them,
and requests too large for memory are refused before anything is allocated."""

from __future__ import annotations

import math

import numpy as np
import pytest

import fresnelfit
from fresnelfit import envmap as E
from fresnelfit import sh


def test_non_unit_directions_are_normalized():
    """(0, 0, 5) is the direction +z: Y_10 there is sqrt(3 / (4 pi)), not five times that."""
    y = np.asarray(sh.basis(np.array([0.0, 0.0, 5.0]), 1))
    np.testing.assert_allclose(y, [0.5 / math.sqrt(math.pi), 0, math.sqrt(3 / (4 * math.pi)), 0])
    rng = np.random.default_rng(7)
    d = rng.normal(size=(50, 3))
    scale = rng.uniform(0.01, 100, size=(50, 1))
    unit = d / np.linalg.norm(d, axis=1, keepdims=True)
    # float32: normalizing a scaled vector rounds differently from normalizing it in float64
    # by a few ulps of each component; band-4 values are O(1), so 1e-6 absolute.
    np.testing.assert_allclose(sh.basis(d * scale, 4), sh.basis(unit, 4), atol=1e-6)


@pytest.mark.parametrize(
    ("directions", "match"),
    [
        (np.zeros(3), "non-zero"),
        (np.array([[0.0, 1.0, 0.0], [np.nan, 0.0, 1.0]]), "finite"),
        (np.array([np.inf, 0.0, 0.0]), "finite"),
        (np.ones((4, 2)), r"\[\.\.\., 3\]"),
    ],
)
def test_bad_directions_raise(directions, match):
    with pytest.raises(ValueError, match=match):
        sh.basis(directions, 2)
    with pytest.raises(ValueError, match=match):
        sh.evaluate(np.ones((9, 1)), directions)


def test_too_many_bands_are_refused_before_allocating():
    m = E.LatLong(np.ones((8, 16, 3), np.float32))
    with pytest.raises(fresnelfit.RequestTooLargeError, match=r"needs about .* use fewer bands"):
        sh.project(m, 100_000)
    with pytest.raises(fresnelfit.RequestTooLargeError, match="SH basis to band 100000"):
        sh.basis(np.ones((10, 3)), 100_000)
