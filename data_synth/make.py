"""Synthetic fitting datasets in bulk: ``python -m data_synth make --out DIR --n 100 --seed 0``.

Sample ``i`` is drawn from ``jax.random.fold_in(PRNGKey(seed), i)`` alone, so the same seed
gives the same dataset byte for byte, and a run that is interrupted (or extended with a larger
``--n``) resumes where it stopped: each sample is a :mod:`fresnelfit.dataset` folder
``sample_NNNNN`` written under a temporary name and renamed when complete, and existing samples
are kept.  ``manifest.json`` (format ``fresnelfit-dataset-collection``, version 1) lists every
sample with what was drawn for it, and the distributions.

What is drawn per sample (:data:`DISTRIBUTIONS`): an environment (:mod:`data_synth.environments`,
uniformly among those asked for) as a ``6 x cube^2`` cube map, an object (a sphere or a torus),
a coated material with exact Fresnel (IOR uniform in [1.3, 2.5], Phong exponent log-uniform in
[10, 300], kd uniform in [0.1, 0.7], ks 1), and ``views`` cameras orbiting the object (azimuth
uniform, elevation uniform in [0.1, 0.6] rad, distance 2.8 for the sphere and 3.2 for the
torus).  Rendered by fresnelfit's JAX rasterizer (exact Phong sums) or by the GL reference
(``renderer="gl"``: GL shades the specular term from the prefiltered chain, so the scene says
``"specular": "chain"`` and a fit uses the same), with optional Gaussian noise of ``noise``
times the mean covered pixel value.  Each view gets a mask of the pixels the object covers
fully.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import jax
import numpy as np

from fresnelfit import camera, dataset, render, shading
from fresnelfit import io as fio
from fresnelfit import mesh as _mesh
from fresnelfit._files import write_text_atomic

from . import environments
from ._random import numpy_rng

__all__ = ["DISTRIBUTIONS", "MANIFEST", "make"]

MANIFEST = "manifest.json"
DISTRIBUTIONS = {
    "ior": "uniform(1.3, 2.5)",
    "exponent": "log-uniform(10, 300)",
    "kd": "uniform(0.1, 0.7)",
    "ks": 1.0,
    "fresnel": "exact dielectric (ior_outside 1)",
    "object": "uniform over the objects asked for (sphere: uv_sphere(32, 64); torus: torus(0.75, "
    "0.32, 64, 32))",
    "environment": "uniform over the environments asked for, as a 6 x cube^2 cube map",
    "camera": "look_at the origin, azimuth uniform(0, 2 pi), elevation uniform(0.1, 0.6) rad, "
    "distance 2.8 (sphere) or 3.2 (torus), 0.75 rad vertical field of view",
}
_OBJECTS = {
    "sphere": ({"generator": "uv_sphere", "args": {"n_lat": 32, "n_lon": 64}}, 2.8),
    "torus": (
        {
            "generator": "torus",
            "args": {"major": 0.75, "minor": 0.32, "n_major": 64, "n_minor": 32},
        },
        3.2,
    ),
}


def _draw(key, envs, objects, views):
    rng = numpy_rng(key)
    env = envs[int(rng.integers(len(envs)))]
    obj = objects[int(rng.integers(len(objects)))]
    ior = float(rng.uniform(1.3, 2.5))
    exponent = float(math.exp(rng.uniform(math.log(10.0), math.log(300.0))))
    kd = float(rng.uniform(0.1, 0.7))
    cams = []
    for _ in range(views):
        az, el = rng.uniform(0, 2 * math.pi), rng.uniform(0.1, 0.6)
        r = _OBJECTS[obj][1]
        eye = r * np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
        cams.append(
            camera.Camera(
                camera.look_at(eye, (0, 0, 0), (0, 1, 0)), camera.perspective(0.75, 1, 0.1, 10)
            )
        )
    material = shading.Material(kd, 1.0, exponent, shading.Dielectric(ior))
    return env, obj, material, cams, jax.random.fold_in(key, 1)


def _render(renderer, ctx, scene, cam, resolution):
    if renderer == "gl":
        from fresnelfit.gl import render as glrender

        return np.asarray(glrender.render(ctx, scene, cam, (resolution, resolution)), np.float32)
    return np.asarray(render.render(scene, cam, (resolution, resolution)), np.float32)


def make(
    out,
    n: int,
    seed: int = 0,
    *,
    renderer: str = "jax",
    noise: float = 0.0,
    resolution: int = 64,
    views: int = 1,
    cube: int = 16,
    environments_: tuple[str, ...] = environments.KINDS,
    objects: tuple[str, ...] = tuple(_OBJECTS),
    progress: bool = True,
) -> Path:
    """Write (or complete) the collection of ``n`` samples in folder ``out`` (module
    docstring); returns the manifest's path."""
    if renderer not in ("jax", "gl"):
        raise ValueError(f"renderer must be 'jax' or 'gl'; got {renderer!r}")
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"n must be a positive integer; got {n!r}")
    if not noise >= 0:
        raise ValueError(f"noise must be >= 0; got {noise!r}")
    for name, value in (("views", views), ("resolution", resolution), ("cube", cube)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive integer; got {value!r}")
    bad = [e for e in environments_ if e not in environments.KINDS]
    if bad or not environments_:
        raise ValueError(f"environments must be among {environments.KINDS}; got {bad}")
    bad = [o for o in objects if o not in _OBJECTS]
    if bad or not objects:
        raise ValueError(f"objects must be among {tuple(_OBJECTS)}; got {bad}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ctx = None
    if renderer == "gl":
        from fresnelfit.gl import create_context

        ctx = create_context()
    options = {"layout": "cube_strip"}
    if renderer == "gl":
        options["specular"] = "chain"
    from tqdm import tqdm

    entries = []
    root = jax.random.PRNGKey(seed)
    try:
        for i in tqdm(range(n), desc="data_synth make", unit="sample", disable=not progress):
            env_name, obj, material, cams, env_key = _draw(
                jax.random.fold_in(root, i), environments_, objects, views
            )
            folder = out / f"sample_{i:05d}"
            entries.append(
                {
                    "folder": folder.name,
                    "environment": env_name,
                    "object": obj,
                    "truth": dataset.material_to_json(material),
                }
            )
            if (folder / dataset.SCENE).is_file():  # written whole by an earlier run
                continue
            _write_sample(
                folder,
                env_name,
                env_key,
                obj,
                material,
                cams,
                renderer,
                ctx,
                noise,
                resolution,
                cube,
                options,
            )
    finally:
        if ctx is not None:
            ctx.release()
    manifest = {
        "format": "fresnelfit-dataset-collection",
        "version": 1,
        "seed": seed,
        "n": n,
        "renderer": renderer,
        "noise": noise,
        "resolution": resolution,
        "views": views,
        "cube": cube,
        "distributions": DISTRIBUTIONS,
        "samples": entries,
    }
    return write_text_atomic(out / MANIFEST, json.dumps(manifest, indent=1) + "\n")


def _write_sample(
    folder, env_name, env_key, obj, material, cams, renderer, ctx, noise, resolution, cube, options
):
    env_map = environments.make(env_name, env_key, "cube", cube)
    with tempfile.TemporaryDirectory(dir=folder.parent, prefix=".env.") as tmp:
        env_file = Path(tmp) / "environment.exr"
        fio.write_envmap(env_file, env_map, options["layout"])
        # Render with the map exactly as fresnelfit.dataset.read will rebuild it.
        env_read = fio.read_envmap(env_file, options["layout"])
        env = shading.Environment(env_read, **({"specular": "chain"} if renderer == "gl" else {}))
        mesh_spec = _OBJECTS[obj][0]
        geometry = getattr(_mesh, mesh_spec["generator"])(**mesh_spec["args"])
        scene = render.Scene(geometry, shading.Coated(material, env))
        images, masks = [], []
        for cam in cams:
            images.append(_render(renderer, ctx, scene, cam, resolution))
            s = render.view_samples(geometry, cam, (resolution, resolution), channels=3)
            masks.append(np.asarray(s.mask))
        if noise > 0:
            rng = numpy_rng(jax.random.fold_in(env_key, 7))
            sigma = noise * float(
                np.mean([im[m].mean() for im, m in zip(images, masks, strict=True)])
            )
            images = [im + rng.normal(0, sigma, im.shape).astype(np.float32) for im in images]
        dataset.write(
            folder,
            images,
            cams,
            mesh=mesh_spec,
            environment=env_file,
            environment_options={k: v for k, v in options.items()},
            truth=material,
            masks=masks,
        )
