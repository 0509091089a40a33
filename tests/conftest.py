"""Shared test configuration.

* The suite runs in JAX's default float32 mode, as users do.  A test that needs JAX to compute a
  float64 reference (or to run fresnelfit on float64 input) is marked ``@pytest.mark.x64``; it then
  runs inside ``jax.enable_x64(True)`` and nowhere else.  References that need no JAX are computed
  in NumPy float64 or mpmath.
* Hypothesis: no deadline (the first call of a shape compiles), a moderate example count; the
  ``ci`` profile (selected with HYPOTHESIS_PROFILE=ci) draws more examples.
"""

from __future__ import annotations

import os

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, settings


def _enable_x64():
    """``jax.enable_x64(True)``: a context manager (``jax.experimental`` in older releases)."""
    if hasattr(jax, "enable_x64"):
        return jax.enable_x64(True)
    from jax.experimental import enable_x64

    return enable_x64()


@pytest.fixture(autouse=True)
def _x64_for_marked_tests(request):
    """Run tests marked ``x64`` with 64-bit JAX; every other test sees the float32 default."""
    if request.node.get_closest_marker("x64") is None:
        assert not jax.config.jax_enable_x64, "64-bit mode leaked out of an x64 test"
        yield
        return
    with _enable_x64():
        yield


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
