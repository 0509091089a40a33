"""Every JAX result that has a GL counterpart, compared against it: ``fresnelfit crosscheck``.

:func:`run` computes each quantity twice, once with fresnelfit's JAX code and once with the
OpenGL reference of :mod:`fresnelfit.gl` on a headless EGL context (Mesa's llvmpipe without a
GPU, the vendor's driver with one), and returns a :class:`Report`: one :class:`Check` per
quantity with the largest absolute difference, the PSNR (peak = the largest magnitude of the
JAX result), the statistic the tolerance bounds, the tolerance, and pass or fail.  With
``out``, the GL, JAX and difference images of every failed check are written there as PNGs
(and the arrays as ``.npz``), all or nothing.

    report = fresnelfit.gl.crosscheck.run(out="crosscheck-failures")
    print(report.to_markdown())
    assert report.passed

What is compared (each GL path against the JAX module it checks):

* Fresnel (exact, s/p, Schlick, conductor) on a grid: ``fresnel.glsl`` in a fragment shader
  and through transform feedback, against :mod:`fresnelfit.fresnel`;
* every map kind's lookups, nearest and linear, and the cube's trilinear ones: ``samplerCube``
  (seamless, ``glGenerateMipmap``) and ``sampler2DArray`` at the GLSL libraries' texture
  coordinates, against :mod:`fresnelfit.envmap`;
* coverage, depth and normals of meshes seen by cameras: an FBO with integer ids and float32
  depth, against :mod:`fresnelfit.raster`;
* shaded images (``Coated`` with exact, Schlick and conductor Fresnel, mirror and glossy;
  ``Plastic``; supersampled) and per-pixel shading: ``shading.glsl`` with a ``samplerCube``,
  the chain in its mip levels and SH in a uniform block, against :mod:`fresnelfit.shading` and
  :func:`fresnelfit.render.render`;
* cube maps of the demo room from a reflector, face by face, by FBO cube faces and by
  copy-to-texture, and their GL mip chain: against :func:`fresnelfit.render.render_cube` and
  ``with_mipmaps(weighting="box")``;
* dual-paraboloid maps by the paraboloid vertex shader with ``gl_ClipDistance``: against
  :func:`fresnelfit.render.render_dual_paraboloid`;
* a dynamic reflection: a GL-rendered cube sampled by GL's mirror shader, against JAX sampling
  the same texels.

**Tolerances** (the comments of ``fresnelfit/gl/_checks.py``, where the comparisons are written,
say why each is what it is).  Both sides compute in float32, so smooth quantities agree to a few
float32 ulps of their magnitude; what is not smooth is bounded by a share of samples instead: a
rasterized edge, a nearest-texel choice or a silhouette can go to different sides in the two
pipelines when a sample is within rounding error of it (GL's fill rule and snapping differ from
fresnelfit's; ``fresnelfit.gl.raster``).  Texture filtering on GPUs computes bilinear weights in
fixed point (8 fractional bits is common), so linear lookups are allowed ``2^-8`` of the local
texel range where llvmpipe itself agrees to ~1e-5.  Those GPU bounds are 6 to 10,000 times what
llvmpipe, where CI runs, differs by, so each check has two tolerances (:data:`TOLERANCES`):
``"llvmpipe"``, about 3 times the largest value measured there, when ``GL_RENDERER`` names
Mesa's llvmpipe, and ``"gpu"`` for every other renderer, unknown ones included
(:func:`tolerance_set`); the report names the set.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from importlib.resources import as_file, files
from pathlib import Path

from .. import envmap, io
from ._checks import GROUPS, _Collector
from ._report import Check, Report, write_failures
from ._tolerances import TOLERANCES, tolerance_set
from .context import create_context, gl_info

__all__ = ["TOLERANCES", "Check", "Report", "run", "tolerance_set"]


def _probe() -> envmap.LatLong:
    """The bundled courtyard probe, resampled to a 64 x 128 lat-long map."""
    with as_file(files("fresnelfit").joinpath("data/courtyard.exr")) as path:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", io.NegativeRadianceWarning)
            probe = io.read_envmap(path)
    return envmap.resample(probe, "latlong", (64, 128))


def run(ctx=None, *, out=None, progress: Callable[[str], None] | None = None) -> Report:
    """Run every comparison (module docstring) and return a :class:`Report`.

    **Arguments:** ``ctx``: a context from :func:`fresnelfit.gl.create_context` (a new one,
    released afterwards, if ``None``); ``out``: a folder for the images and arrays of failed
    checks (nothing is written when all pass); ``progress``: called with each group's name.

    The tolerances are the set :func:`tolerance_set` picks for the context's renderer
    (``Report.tolerances`` names it).

    **Raises:** :class:`~fresnelfit.gl.context.GLUnavailableError` when no context can be made.
    """
    own = ctx is None
    if own:
        ctx = create_context()
    try:
        probe = _probe()
        info = gl_info(ctx)
        tolerances = tolerance_set(info)
        col = _Collector()
        for name, fn, needs_probe in GROUPS:
            if progress is not None:
                progress(name)
            fn(ctx, col, TOLERANCES[tolerances], *((probe,) if needs_probe else ()))
        report = Report(col.checks, info, tolerances=tolerances)
        if out is not None and col.failed_arrays:
            report.written = write_failures(col.failed_arrays, Path(out))
        return report
    finally:
        if own:
            ctx.release()
