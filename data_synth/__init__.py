"""Synthetic data with known ground truth for fresnelfit's tests, notebooks and benchmarks.

Each generator takes a JAX PRNG ``key`` first and keyword-only options, and returns the data
together with the parameters that produced it.
"""

from .fresnel_curves import ReflectanceCurves as ReflectanceCurves
from .fresnel_curves import reflectance_curves as reflectance_curves

__all__ = ["ReflectanceCurves", "reflectance_curves"]
