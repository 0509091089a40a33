"""Synthetic data with known ground truth for fresnelfit's tests, notebooks and benchmarks.

Each generator takes a JAX PRNG ``key`` first and keyword-only options, and returns the data
together with the parameters that produced it: reflectance curves, the room scene (re-exported
from :mod:`fresnelfit.scenes`), procedural environments (:mod:`data_synth.environments`),
fitting datasets (:mod:`data_synth.datasets`) and whole collections of them
(:mod:`data_synth.make`, ``python -m data_synth make``).
"""

from fresnelfit.scenes import Room as Room
from fresnelfit.scenes import room as room

from .fresnel_curves import ReflectanceCurves as ReflectanceCurves
from .fresnel_curves import reflectance_curves as reflectance_curves

__all__ = ["ReflectanceCurves", "Room", "reflectance_curves", "room"]
