"""The GL cross-check's tolerances (:mod:`fresnelfit.gl.crosscheck`): two sets, one measured on
Mesa's llvmpipe (where CI runs) and one for GPU drivers, chosen by ``GL_RENDERER``."""

from __future__ import annotations

__all__ = ["TOLERANCES", "describe", "tolerance_set"]

# Each check's (llvmpipe, gpu) tolerance, by quantity (less what varies: the method, the kind,
# the scene).  The gpu ones are explained where they are used.  llvmpipe's are ~3x the largest
# value measured there (comment; Mesa 22.3.6, LLVM 15, with the seeds below and 3 other sets,
# which moved the random-direction checks by up to 1.6x): room for another seed and LLVM's code
# generation, tight enough that 5x the measured error fails.  Where a share of samples measured
# 0, 2 samples are allowed (a sample within rounding of an edge is legitimate).
_TOLERANCE_TABLE = {
    # Fresnel, max |d| (1 ulp of 1 is 6e-8)
    "Fresnel exact": (4e-7, 2e-6),  # 1.19e-7
    "Fresnel exact, glass/water to air": (1e-6, 2e-6),  # 3.58e-7
    "Fresnel schlick": (2.4e-7, 2e-6),  # 0 (the same multiplications): 2 ulps of 1
    "Fresnel conductor": (7e-7, 2e-6),  # 2.38e-7
    "Fresnel s/p": (6e-7, 2e-6),  # 1.79e-7
    # Lookups: nearest, the share of the 8192 that differ; linear, max |d| / the map's peak
    # and (typical) p99 |d| / its mean
    "lookups (nearest)": (2.5e-4, 1e-3),  # 0 for every kind: 2 lookups
    "latlong lookups (linear)": (4e-5, 1 / 256),  # 1.44e-5
    "latlong lookups (linear), typical": (6e-4, 2e-3),  # 1.95e-4
    "cube lookups (linear)": (4e-6, 1 / 256),  # 1.36e-6
    "cube lookups (linear), typical": (1e-5, 2e-3),  # 3.01e-6
    "dual_paraboloid lookups (linear)": (6e-6, 1 / 256),  # 2.07e-6
    "dual_paraboloid lookups (linear), typical": (4e-5, 2e-3),  # 1.43e-5
    "sphere lookups (linear)": (6e-6, 1 / 256),  # 1.89e-6
    "sphere lookups (linear), typical": (2e-5, 2e-3),  # 6.20e-6
    "hemisphere lookups (linear)": (4e-5, 1 / 256),  # 1.24e-5
    "hemisphere lookups (linear), typical": (1.6e-4, 2e-3),  # 5.32e-5
    "cube trilinear lookups (GL mipmaps)": (2.5e-6, 1 / 128),  # 7.5e-7
    "cube trilinear lookups (GL mipmaps), typical": (5e-6, 2e-3),  # 1.43e-6
    # Rasterization: coverage, the share of the ~4500 covered pixels; depth, normals: max |d|
    "coverage": (5e-4, 5e-3),  # 0: 2 pixels
    "depth": (6e-7, 2e-6),  # 1.79e-7
    "normals": (3e-5, 1e-4),  # 9.82e-6
    # Shaded images / their mean: p99 |d| and the share of the 64^2 pixels beyond 1e-2;
    # shade(v, n) / its mean: max |d|
    "rendered": (2e-5, 2e-3),  # 6.20e-6
    "rendered, silhouette": (5e-4, 1e-2),  # 0: 2 pixels
    "Coated exact glossy: shade(v, n)": (3e-5, 1 / 256),  # 1.05e-5
    "Coated Schlick glossy: shade(v, n)": (3e-5, 1 / 256),  # 9.54e-6
    "Coated conductor glossy: shade(v, n)": (5e-5, 1 / 256),  # 1.53e-5
    "Plastic exact mirror: shade(v, n)": (1e-4, 1 / 256),  # 3.24e-5
    # Reflection maps: the share of the 64^2 texels beyond 1e-3 (or 1e-2), the chain's max |d|
    "room cube face": (7.5e-4, 1.5e-2),  # 1 texel (+Z and -Z): 3 texels
    "room cube: FBO vs copy-to-texture": (0.0, 0.0),  # 0: the same pixels
    "room cube mip chain (glGenerateMipmap)": (3e-6, 2e-5),  # 9.54e-7
    "room dual paraboloid": (5e-4, 1.5e-2),  # 0: 2 texels
    "dynamic reflection (GL cube in GL shading)": (5e-4, 1e-2),  # 0: 2 pixels
}

#: The tolerance of each check by set (``"llvmpipe"``, ``"gpu"``), keyed by quantity.
TOLERANCES: dict[str, dict[str, float]] = {
    name: {key: pair[i] for key, pair in _TOLERANCE_TABLE.items()}
    for i, name in enumerate(("llvmpipe", "gpu"))
}

_SET_MEANING = {
    "llvmpipe": "measured on Mesa's llvmpipe, ~3x its errors",
    "gpu": "GL_RENDERER is not llvmpipe: the looser bounds of GPU drivers",
}


def tolerance_set(gl: dict) -> str:
    """The key of :data:`TOLERANCES` for a context's :func:`~fresnelfit.gl.context.gl_info`:
    ``"llvmpipe"`` when its ``renderer`` (``GL_RENDERER``) names Mesa's llvmpipe, else
    ``"gpu"`` (GPU drivers and any renderer not known)."""
    renderer = str(gl.get("renderer") or "").strip().lower()
    return "llvmpipe" if renderer.startswith("llvmpipe") else "gpu"


def describe(name: str) -> str:
    """What tolerance set ``name`` is, in words (the report's second line)."""
    return _SET_MEANING[name]
