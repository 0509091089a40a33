"""fresnelfit: differentiable reflection mapping and Fresnel reflectance in JAX.

Modules: :mod:`~fresnelfit.fresnel` (Fresnel formulas and models), :mod:`~fresnelfit.envmap`
(the five environment-map parameterizations), :mod:`~fresnelfit.io` (EXR/HDR/PNG files),
:mod:`~fresnelfit.sh` (spherical harmonics), :mod:`~fresnelfit.prefilter` (prefiltered and
irradiance maps), :mod:`~fresnelfit.lighting` (an environment and its irradiance and specular
strategies), :mod:`~fresnelfit.camera` and :mod:`~fresnelfit.mesh` (OpenGL cameras, triangle
meshes), :mod:`~fresnelfit.raster` (the differentiable rasterizer), :mod:`~fresnelfit.shading`
(per-pixel shading), :mod:`~fresnelfit.render` (the pipeline's stages: view samples, shade,
resolve; reflection maps), :mod:`~fresnelfit.scenes` (the demo room),
:mod:`~fresnelfit.studies` (the accuracy study), and, imported on demand,
:mod:`~fresnelfit.fit` (fitting materials to images), :mod:`~fresnelfit.studies.bias` (one
Fresnel model fitted to another's images), :mod:`~fresnelfit.io.dataset` (fitting datasets on
disk) and :mod:`~fresnelfit.gl` (the OpenGL reference).

Importing fresnelfit turns on JAX's persistent compilation cache in a per-user folder
(:mod:`fresnelfit._cache`: ``FRESNELFIT_CACHE_DIR`` moves it, ``FRESNELFIT_CACHE_DIR=off``
disables it), so a new process or kernel reuses what an earlier one compiled.
"""

from importlib.metadata import PackageNotFoundError, version

from . import _cache
from . import camera as camera
from . import envmap as envmap
from . import fresnel as fresnel
from . import io as io
from . import lighting as lighting
from . import mesh as mesh
from . import prefilter as prefilter
from . import raster as raster
from . import render as render
from . import sh as sh
from . import shading as shading
from . import studies as studies
from ._validate import RequestTooLargeError as RequestTooLargeError

_cache.enable()  # before anything is compiled (nothing is at import)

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
    "lighting",
    "mesh",
    "prefilter",
    "raster",
    "render",
    "sh",
    "shading",
    "studies",
]
