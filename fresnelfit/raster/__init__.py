"""A differentiable software rasterizer in JAX, split as nvdiffrast splits it.

:func:`rasterize` decides visibility (discrete: which triangle covers each pixel, with a
z-buffer and a watertight fill rule) and returns :class:`Fragments` whose perspective-correct
barycentrics are differentiable in the vertex positions; :func:`interpolate` turns them into
per-pixel attributes, differentiable in the attributes and, through the barycentrics, in the
positions.  Images have row 0 at the top (NDC y = +1).
"""

from .interpolate import interpolate as interpolate
from .rasterize import Fragments as Fragments
from .rasterize import capacities as capacities
from .rasterize import rasterize as rasterize

__all__ = ["Fragments", "capacities", "interpolate", "rasterize"]
