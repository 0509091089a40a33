"""Synthetic fitting datasets with ground truth (:mod:`fresnelfit.dataset` folders).

:func:`sphere` renders a sphere of a known material under the bundled real HDR probe (the
Courtyard, resampled to a small cube so that the exact Phong sum stays cheap) from several
views, optionally adds Gaussian noise, and writes the folder ``fresnelfit fit`` reads, with the
truth in ``scene.json``.  The images are rendered with the environment exactly as
:func:`fresnelfit.dataset.read` rebuilds it from the folder, so a noise-free dataset is fitted
to the truth up to float32 rounding.
"""

from __future__ import annotations

import math
from importlib.resources import as_file, files
from pathlib import Path

import jax
import numpy as np

from fresnelfit import camera, dataset, render, shading
from fresnelfit import mesh as _mesh

from . import environments
from ._random import numpy_rng

__all__ = ["orbit_cameras", "sphere"]

PROBE = "data/courtyard.exr"


def orbit_cameras(
    views: int, *, distance: float = 2.8, elevation: float = 0.2, fov_y: float = 0.75
) -> list[camera.Camera]:
    """``views`` cameras looking at the origin from ``distance``, spread in azimuth over a
    half turn starting at +Z, at ``elevation`` (radians) above the horizon (GL: y up)."""
    cams = []
    for i in range(views):
        phi = math.pi * i / max(views, 1)
        eye = distance * np.array(
            [
                math.cos(elevation) * math.sin(phi),
                math.sin(elevation),
                math.cos(elevation) * math.cos(phi),
            ]
        )
        cams.append(
            camera.Camera(
                camera.look_at(eye, (0, 0, 0), (0, 1, 0)), camera.perspective(fov_y, 1, 0.1, 10)
            )
        )
    return cams


def sphere(
    path,
    truth: shading.Material,
    *,
    views: int = 3,
    resolution: int = 64,
    cube: int = 16,
    shader: str = "coated",
    noise: float = 0.0,
    key: jax.Array | None = None,
    guess: shading.Material | None = None,
    supersample: int = 1,
    overwrite: bool = False,
) -> Path:
    """Write a dataset of a unit sphere (``uv_sphere(32, 64)``) of material ``truth`` seen by
    :func:`orbit_cameras` ``(views)`` at ``resolution`` squared pixels, under the bundled probe
    resampled to a ``6 x cube^2`` cube, shaded by ``"coated"`` or ``"plastic"``.  ``noise``:
    the standard deviation of added Gaussian noise as a fraction of the mean covered pixel
    value, drawn from ``key``.  Returns the folder's path."""
    if not noise >= 0:
        raise ValueError(f"noise must be >= 0; got {noise!r}")
    if shader not in ("coated", "plastic"):
        raise ValueError(f"shader must be 'coated' or 'plastic'; got {shader!r}")
    for name, value in (("views", views), ("resolution", resolution), ("cube", cube)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive integer; got {value!r}")
    mesh_spec = {"generator": "uv_sphere", "args": {"n_lat": 32, "n_lon": 64}}
    options = {"resample": {"kind": "cube", "resolution": int(cube), "supersample": 2}}
    sph = _mesh.uv_sphere(32, 64)
    cams = orbit_cameras(views)
    with as_file(files("fresnelfit").joinpath(PROBE)) as probe:
        # The probe as fresnelfit.dataset.read rebuilds it from `options` (read, resample).
        env = shading.Environment(environments.probe(None, "cube", int(cube)))
        shade = {"coated": shading.Coated, "plastic": shading.Plastic}[shader](truth, env)
        scene = render.Scene(sph, shade)
        images = [
            np.asarray(render.render(scene, c, (resolution, resolution), supersample=supersample))
            for c in cams
        ]
        if noise > 0:
            rng = numpy_rng(jax.random.PRNGKey(0) if key is None else key)
            sigma = noise * float(np.mean([im[im.sum(-1) > 0].mean() for im in images]))
            images = [im + rng.normal(0.0, sigma, im.shape).astype(np.float32) for im in images]
        return dataset.write(
            path,
            images,
            cams,
            mesh=mesh_spec,
            environment=probe,
            environment_options=options,
            shader=shader,
            supersample=supersample,
            truth=truth,
            guess=guess,
            overwrite=overwrite,
        )
