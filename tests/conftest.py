"""Shared test configuration.

* 64-bit mode is on for the whole session so float64 references can be computed with JAX; every
  fresnelfit function still computes in float32 unless given float64 arrays, and the tests check
  that dtypes are preserved.
* Hypothesis: no deadline (the first call of a shape compiles), a moderate example count; the
  ``ci`` profile (selected with HYPOTHESIS_PROFILE=ci) draws more examples.
"""

from __future__ import annotations

import os

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, settings

jax.config.update("jax_enable_x64", True)

settings.register_profile(
    "default", deadline=None, max_examples=60, suppress_health_check=[HealthCheck.too_slow]
)
# CI draws more examples, from a fixed seed (derandomize) so that a run is reproducible and a
# failure there is one a developer can replay; local runs keep exploring new examples.
settings.register_profile(
    "ci",
    deadline=None,
    max_examples=200,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


@pytest.fixture(scope="module")
def ctx():
    """A headless OpenGL context (EGL) for one test module.

    Skips the module's GL tests with the reason when no context can be made, and fails them
    instead when FRESNELFIT_REQUIRE_GL=1 (as CI sets it).
    """
    from fresnelfit.gl.context import GLUnavailableError, create_context

    try:
        gl = create_context()
    except GLUnavailableError as err:
        if os.environ.get("FRESNELFIT_REQUIRE_GL") == "1":
            pytest.fail(f"FRESNELFIT_REQUIRE_GL=1 but no OpenGL context: {err}")
        pytest.skip(f"no headless OpenGL context: {err}")
    yield gl
    gl.release()


@pytest.fixture
def rng() -> np.random.Generator:
    """A NumPy generator with a fixed seed, fresh for each test."""
    return np.random.default_rng(20261213)
