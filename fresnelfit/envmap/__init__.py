"""Environment maps: five parameterizations of radiance over the sphere of directions.

``LatLong`` (cylindrical), ``Hemisphere``, ``SphereMap`` (GL_SPHERE_MAP), ``CubeMap`` (GL faces,
seamless filtering) and ``DualParaboloid`` (the lecture's matrix formulation) share one base,
:class:`AbstractEnvMap`, and one sampling core; ``resample`` converts any map into any other and
``from_function`` tabulates a radiance function.  ``LatLong`` maps hold fresnelfit's texel grid, or
Mitsuba 3's or OpenEXR's (:data:`LATLONG_CONVENTIONS`), sampled natively.  See the README's
Conventions section for every formula.
"""

from . import lights as lights
from ._base import AbstractEnvMap as AbstractEnvMap
from ._base import TexCoords as TexCoords
from .convert import KINDS as KINDS
from .convert import from_function as from_function
from .convert import map_class as map_class
from .convert import resample as resample
from .cube import FACE_NAMES as FACE_NAMES
from .cube import CubeMap as CubeMap
from .dual_paraboloid import DualParaboloid as DualParaboloid
from .dual_paraboloid import paraboloid_matrices as paraboloid_matrices
from .hemisphere import Hemisphere as Hemisphere
from .latlong import CONVENTIONS as LATLONG_CONVENTIONS
from .latlong import LatLong as LatLong
from .lights import DiskLight as DiskLight
from .lights import RectLight as RectLight
from .lights import draw_lights as draw_lights
from .sphere import SphereMap as SphereMap

__all__ = [
    "FACE_NAMES",
    "KINDS",
    "LATLONG_CONVENTIONS",
    "AbstractEnvMap",
    "CubeMap",
    "DiskLight",
    "DualParaboloid",
    "Hemisphere",
    "LatLong",
    "RectLight",
    "SphereMap",
    "TexCoords",
    "draw_lights",
    "from_function",
    "lights",
    "map_class",
    "paraboloid_matrices",
    "resample",
]
