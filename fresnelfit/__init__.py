"""fresnelfit: differentiable reflection mapping and Fresnel reflectance in JAX.

Modules: :mod:`~fresnelfit.fresnel` (Fresnel reflectance), :mod:`~fresnelfit.envmap` (the five
environment-map parameterizations), :mod:`~fresnelfit.io` (EXR/HDR/PNG files), :mod:`~fresnelfit.sh`
(spherical harmonics), :mod:`~fresnelfit.prefilter` (prefiltered and irradiance maps),
:mod:`~fresnelfit.camera` and :mod:`~fresnelfit.mesh` (OpenGL cameras, triangle meshes),
:mod:`~fresnelfit.raster` (the differentiable rasterizer), :mod:`~fresnelfit.render` (views and
reflection maps), :mod:`~fresnelfit.study` (accuracy
studies) and :mod:`~fresnelfit.gl` (the OpenGL reference, imported on demand).
"""

from importlib.metadata import PackageNotFoundError, version

from . import camera as camera
from . import envmap as envmap
from . import fresnel as fresnel
from . import io as io
from . import mesh as mesh
from . import prefilter as prefilter
from . import raster as raster
from . import render as render
from . import sh as sh
from . import shading as shading
from . import study as study
from ._validate import RequestTooLargeError as RequestTooLargeError

try:
    __version__ = version("fresnelfit")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+unknown"

__all__ = [
    "RequestTooLargeError",
    "__version__",
    "camera",
    "envmap",
    "fresnel",
    "io",
    "mesh",
    "prefilter",
    "raster",
    "render",
    "sh",
    "shading",
    "study",
]
