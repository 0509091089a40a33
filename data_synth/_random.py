"""The one way data_synth turns a JAX PRNG key into a NumPy generator (the generators draw in
NumPy, so the same key gives the same data on every backend)."""

from __future__ import annotations

import jax
import numpy as np


def numpy_rng(key: jax.Array) -> np.random.Generator:
    """A NumPy generator seeded with the words of ``key`` (a JAX PRNG key)."""
    return np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel().tolist())
