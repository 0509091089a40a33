"""The room scene, :mod:`fresnelfit.scenes` (its home since the product's own cross-check draws
it); re-exported here so ``data_synth.room`` and ``data_synth.scenes.room`` keep working."""

from fresnelfit.scenes import Room, room

__all__ = ["Room", "room"]
