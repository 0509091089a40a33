"""Synthetic fitting datasets with ground truth (:mod:`fresnelfit.io.dataset` folders).

:func:`sphere` renders a sphere of a known material under the bundled real HDR probe (the
Courtyard, resampled to a small cube so that the exact Phong sum stays cheap) from several
views, optionally adds Gaussian noise, and writes the folder ``fresnelfit fit`` reads, with the
truth in ``scene.json``.  The images are rendered with the environment exactly as
:func:`fresnelfit.io.dataset.read` rebuilds it from the folder, so a noise-free dataset is fitted
to the truth up to float32 rounding.  :func:`collection_sample` writes one sample of a
:mod:`data_synth.make` collection the same way (a procedural environment, a sphere or a torus,
the JAX or the GL renderer).
"""

from __future__ import annotations

import json
import math
import tempfile
from importlib.resources import as_file, files
from pathlib import Path

import jax
import numpy as np

from fresnelfit import camera, fresnel, lighting, render, shading
from fresnelfit import io as fio
from fresnelfit import mesh as _mesh
from fresnelfit.io import dataset

from . import environments
from ._random import numpy_rng

__all__ = [
    "COLLECTION_OBJECTS",
    "collection_differences",
    "collection_draw",
    "collection_sample",
    "orbit_cameras",
    "sphere",
]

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
        # The probe as fresnelfit.io.dataset.read rebuilds it from `options` (read, resample).
        env = lighting.Environment(environments.probe(None, "cube", int(cube)))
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


#: A collection's objects (:mod:`data_synth.make`): the ``scene.json`` mesh object and the
#: cameras' distance from the origin.
COLLECTION_OBJECTS = {
    "sphere": ({"generator": "uv_sphere", "args": {"n_lat": 32, "n_lon": 64}}, 2.8),
    "torus": (
        {
            "generator": "torus",
            "args": {"major": 0.75, "minor": 0.32, "n_major": 64, "n_minor": 32},
        },
        3.2,
    ),
}


def collection_draw(key: jax.Array, envs, objects, views: int) -> tuple:
    """One sample of a :mod:`data_synth.make` collection drawn from ``key`` (that module's
    ``DISTRIBUTIONS``): ``(environment name, object name, material, cameras, environment
    key)``."""
    rng = numpy_rng(key)
    env = envs[int(rng.integers(len(envs)))]
    obj = objects[int(rng.integers(len(objects)))]
    ior = float(rng.uniform(1.3, 2.5))
    exponent = float(math.exp(rng.uniform(math.log(10.0), math.log(300.0))))
    kd = float(rng.uniform(0.1, 0.7))
    cams = []
    for _ in range(views):
        az, el = rng.uniform(0, 2 * math.pi), rng.uniform(0.1, 0.6)
        r = COLLECTION_OBJECTS[obj][1]
        eye = r * np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
        cams.append(
            camera.Camera(
                camera.look_at(eye, (0, 0, 0), (0, 1, 0)), camera.perspective(0.75, 1, 0.1, 10)
            )
        )
    material = shading.Material(kd, 1.0, exponent, fresnel.Dielectric(ior))
    return env, obj, material, cams, jax.random.fold_in(key, 1)


def collection_sample(
    folder,
    env_name: str,
    env_key: jax.Array,
    mesh_spec: dict,
    material: shading.Material,
    cameras: list[camera.Camera],
    *,
    renderer: str,
    resolution: int,
    cube: int,
    noise: float,
    ctx=None,
) -> Path:
    """Write the dataset folder of one :mod:`data_synth.make` sample: the environment
    ``env_name`` drawn from ``env_key`` as a ``6 x cube^2`` cube strip, the mesh of the
    ``scene.json`` generator ``mesh_spec`` in ``material`` (coated), seen by ``cameras`` at
    ``resolution`` squared pixels, rendered by ``renderer`` (``"gl"``: in the GL context
    ``ctx``, the specular term from the prefiltered chain, as the scene then says), each view
    with the mask of the pixels the object covers fully, and Gaussian noise of ``noise`` times
    the mean covered pixel value.  Returns ``folder``."""
    options = {"layout": "cube_strip", **({"specular": "chain"} if renderer == "gl" else {})}
    env_map = environments.make(env_name, env_key, "cube", cube)
    folder = Path(folder)
    with tempfile.TemporaryDirectory(dir=folder.parent, prefix=".env.") as tmp:
        env_file = Path(tmp) / "environment.exr"
        fio.write_envmap(env_file, env_map, options["layout"])
        # Render with the map exactly as fresnelfit.io.dataset.read will rebuild it.
        env_read = fio.read_envmap(env_file, options["layout"])
        specular = lighting.ChainPhong() if renderer == "gl" else lighting.ExactPhong()
        env = lighting.Environment(env_read, specular=specular)
        geometry = getattr(_mesh, mesh_spec["generator"])(**mesh_spec["args"])
        scene = render.Scene(geometry, shading.Coated(material, env))
        images, masks = [], []
        for cam in cameras:
            images.append(_render(renderer, ctx, scene, cam, resolution))
            s = render.view_samples(scene, cam, (resolution, resolution))
            masks.append(np.asarray(s.mask))
        if noise > 0:
            images = _add_noise(images, masks, noise, env_key, folder.name)
        return dataset.write(
            folder,
            images,
            cameras,
            mesh=mesh_spec,
            environment=env_file,
            environment_options=options,
            truth=material,
            masks=masks,
        )


def _render(renderer, ctx, scene, cam, resolution):
    if renderer == "gl":
        from fresnelfit.gl import render as glrender

        return np.asarray(glrender.render(ctx, scene, cam, (resolution, resolution)), np.float32)
    return np.asarray(render.render(scene, cam, (resolution, resolution)), np.float32)


def _add_noise(images, masks, noise, env_key, name):
    """Gaussian noise of ``noise`` times the mean covered pixel value (the mean over the views
    that cover any pixel of the per-view means)."""
    covered = [im[m].mean() for im, m in zip(images, masks, strict=True) if m.any()]
    if not covered:  # no scale for the noise (make's lower bound on the resolution rules this out)
        raise ValueError(f"{name}: the object covers no pixel fully; raise the resolution")
    sigma = noise * float(np.mean(covered))
    rng = numpy_rng(jax.random.fold_in(env_key, 7))
    return [im + rng.normal(0, sigma, im.shape).astype(np.float32) for im in images]


def collection_differences(scene: dict, mesh_spec: dict, material, views: int, renderer: str):
    """The fields of ``scene`` (a parsed ``scene.json``) that differ from what
    :func:`collection_sample` writes for these (the truth field by field, the mesh, the number
    of views, the environment's ``specular``), as ``[(field, (in scene, written)), ...]``."""
    views_, env = scene.get("views"), scene.get("environment")
    got = {
        **_leaves("truth", scene.get("truth")),
        "mesh": scene.get("mesh"),
        "number of views": len(views_) if isinstance(views_, list) else views_,
        "environment.specular": env.get("specular") if isinstance(env, dict) else env,
    }
    want = {  # as it reads back from scene.json
        **_leaves("truth", json.loads(json.dumps(dataset.material_to_json(material)))),
        "mesh": mesh_spec,
        "number of views": views,
        "environment.specular": "chain" if renderer == "gl" else None,
    }
    keys = dict.fromkeys([*want, *got])
    return [(k, (got.get(k), want.get(k))) for k in keys if got.get(k) != want.get(k)]


def _leaves(name: str, x) -> dict:
    """``x`` as ``{"name.key.key": leaf}`` (``{name: x}`` unless a non-empty object)."""
    if not (isinstance(x, dict) and x):
        return {name: x}
    return {k: v for key, value in x.items() for k, v in _leaves(f"{name}.{key}", value).items()}
