"""fresnelfit: differentiable reflection mapping and Fresnel reflectance in JAX."""

from importlib.metadata import PackageNotFoundError, version

from . import fresnel as fresnel

try:
    __version__ = version("fresnelfit")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__", "fresnel"]
