"""Make the Mitsuba 3 reference renders in ``tests/data/mitsuba/``.

Run from the repository root (needs the optional extra ``reference``:
``pip install -e .[reference]``)::

    python tests/reference/make_mitsuba_refs.py             # everything (~4 min on 2 cores)
    python tests/reference/make_mitsuba_refs.py --no-bench  # skip the spp timing series

What it writes (all read by tests that compare fresnelfit's renders against Mitsuba's):

``envmap.exr``
    A 128 x 64 lat-long RGB float32 environment, made from ``tests/data/envmaps/studio.exr`` (Poly
    Haven / Blender, CC0) by averaging 8 x 8 texel blocks (the source is 1024 x 512) and clipping
    any slightly negative (DWAB) values to 0.  The studio map already has small bright lights
    (soft boxes near the horizon, luminance up to 449 after averaging), so no light is added.  The
    file is handed to Mitsuba's ``envmap`` emitter as is, with the identity ``to_world``, so the
    map is *defined* by Mitsuba's reading of it: direction d -> u = atan2(d_x, -d_z) / (2 pi)
    (wrapped to [0, 1)), v = acos(d_y) / pi; bilinear, columns texel-centred and periodic
    (x = u W - 1/2), rows on the poles and clamped (y = v (H - 1): row 0 is +Y, row H-1 is -Y).
    ``scenes.json`` records this as the grid convention ``"mitsuba"``.
``sphere.ply``
    ``fresnelfit.mesh.uv_sphere(64, 128)`` (radius 1 at the origin, 16128 triangles) as binary
    little-endian PLY with per-vertex positions and normals (float32) and triangle faces.
    Mitsuba's ``ply`` shape (``face_normals`` false) uses these normals, interpolated across each
    triangle (the script checks that the loaded normals equal the file's).
``mirror.exr``, ``fresnel.exr``, ``diffuse.exr``, ``plastic.exr``
    128 x 128 RGB float32 linear radiance, row 0 at the top, rendered with Mitsuba's ``path``
    integrator (``scalar_rgb`` variant) of the sphere under the environment, background visible:
    a perfect mirror (``conductor``, material ``none``), a Fresnel-only dielectric (``plastic``,
    diffuse_reflectance 0), a ``diffuse`` sphere and a ``plastic`` sphere with kd = 0.5.
``scenes.json``
    Everything needed to rebuild each scene (camera, film, sampler, BSDF parameters, files and their
    conventions), the versions used, the wall time of every render and a timing series.

The renders use a fixed sampler seed, so re-running the script on the same Mitsuba version gives the
same images (up to thread scheduling, which Mitsuba's seeding makes irrelevant for ``scalar_rgb``).
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "tests" / "data" / "mitsuba"
SOURCE_ENV = ROOT / "tests" / "data" / "envmaps" / "studio.exr"

VARIANT = "scalar_rgb"
RES = 128
SEED = 0
SAMPLER = "stratified"
# Sphere of radius 1 seen from distance 4: its silhouette spans tan(asin(1/4)) / tan(fov/2)
# = 0.2582 / 0.3839 = 67% of the width for fov 42 degrees along x.
CAMERA = {
    "type": "perspective",
    "origin": [0.0, 0.0, 4.0],
    "target": [0.0, 0.0, 0.0],
    "up": [0.0, 1.0, 0.0],
    "fov_deg": 42.0,
    "fov_axis": "x",
    "near_clip": 0.01,
    "far_clip": 1000.0,
}
SPHERE = {"generator": "fresnelfit.mesh.uv_sphere", "n_lat": 64, "n_lon": 128, "radius": 1.0}
MAX_DEPTH = 2  # camera ray + one bounce: enough for a convex object lit by an environment


def _plastic(kd: float) -> dict:
    """Mitsuba's ``plastic`` with both IORs explicit (its defaults are 1.49 and 1.000277)."""
    return {
        "type": "plastic",
        "int_ior": 1.5,
        "ext_ior": 1.0,
        "diffuse_reflectance": {"type": "rgb", "value": [kd, kd, kd]},
        "specular_reflectance": {"type": "rgb", "value": [1.0, 1.0, 1.0]},
        "nonlinear": False,
    }


# name -> (Mitsuba BSDF dict, samples per pixel)
RENDERS = {
    "mirror": ({"type": "conductor", "material": "none"}, 1024),
    "fresnel": (_plastic(0.0), 1024),
    "diffuse": (
        {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.5, 0.5, 0.5]}},
        4096,
    ),
    "plastic": (_plastic(0.5), 4096),
}
NOISE = {
    "mirror": "none but pixel anti-aliasing (the delta lobe is sampled exactly)",
    "fresnel": "none but pixel anti-aliasing (plastic with kd = 0 samples only its delta lobe)",
    "diffuse": "Monte Carlo (MIS of envmap and BSDF sampling)",
    "plastic": "Monte Carlo in both parts: with kd > 0 plastic samples its delta lobe with "
    "probability < 1, so reflected lights are noisy too (MIS of envmap and BSDF sampling)",
    "plastic_seed1": "as plastic, an independent render (seed 1): the difference of the two "
    "measures Mitsuba's own noise",
}
#: Independent re-renders (another sampler seed) that measure the references' noise.
TWINS = {"plastic_seed1": ("plastic", 1)}
BENCH_SPP = [16, 64, 256, 1024, 4096]


def fresnelfit_view(meta: dict, data: Path = OUT):
    """The references' camera, film resolution, sphere and map rebuilt in fresnelfit from
    ``scenes.json``: ``(Camera, (H, W), Mesh, LatLong in Mitsuba's grid)``."""
    from fresnelfit import camera, io, mesh

    cam, film, sphere = meta["camera"], meta["film"], meta["mesh"]
    if cam["fov_axis"] != "x" or film["width"] != film["height"]:
        raise ValueError("expected a square film with fov_axis 'x' (then fov_x = fov_y)")
    if meta["envmap"]["grid"] != "mitsuba":
        raise ValueError(f"expected the envmap in Mitsuba's grid; got {meta['envmap']['grid']!r}")
    return (
        camera.Camera.look_at(
            cam["origin"],
            cam["target"],
            cam["up"],
            fov_y=math.radians(cam["fov_deg"]),
            near=0.5,
            far=10.0,
        ),
        (film["height"], film["width"]),
        mesh.uv_sphere(sphere["n_lat"], sphere["n_lon"], sphere["radius"]),
        io.read_envmap(data / meta["envmap"]["file"], convention="mitsuba"),
    )


def make_envmap(path: Path) -> dict:
    """Area-average studio.exr (1024 x 512) down to 128 x 64 and write it as float32 ZIP EXR."""
    from fresnelfit.io import read_exr, write_exr

    src, _ = read_exr(SOURCE_ENV, channels="RGB")
    h, w, _ = src.shape
    fy, fx = h // 64, w // 128
    assert (h, w) == (64 * fy, 128 * fx), src.shape
    env = src.astype(np.float64).reshape(64, fy, 128, fx, 3).mean(axis=(1, 3))
    n_neg = int((env < 0).sum())
    env = np.maximum(env, 0.0).astype(np.float32)
    write_exr(path, env, dtype="float32", compression="zip")
    lum = env @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    j, i = np.unravel_index(np.argmax(lum), lum.shape)
    return {
        "file": path.name,
        "width": 128,
        "height": 64,
        "channels": "RGB",
        "dtype": "float32",
        "grid": "mitsuba",
        "grid_description": (
            "Mitsuba 3 envmap: u = atan2(d_x, -d_z)/(2 pi) wrapped to [0,1), v = acos(d_y)/pi; "
            "bilinear; columns texel-centred and periodic (x = u W - 1/2); rows on the poles and "
            "clamped (y = v (H - 1), row 0 = +Y, row H-1 = -Y)"
        ),
        "to_world": "identity",
        "scale": 1.0,
        "source": "tests/data/envmaps/studio.exr (Poly Haven via Blender 5.0.1, CC0 1.0)",
        "derivation": (
            f"mean over {fy}x{fx} texel blocks of the 1024x512 source, then negative values "
            f"clipped to 0 ({n_neg} values clipped); no light added (the map has small bright "
            "soft boxes)"
        ),
        "max_luminance": float(lum.max()),
        "max_luminance_texel_row_col": [int(j), int(i)],
        "p99_luminance": float(np.percentile(lum, 99)),
    }


def write_ply(path: Path, vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray) -> None:
    """Binary little-endian PLY: float x y z nx ny nz per vertex, uchar/int triangle lists."""
    v = np.concatenate([vertices, normals], axis=1).astype("<f4")
    f = np.empty(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    f["n"] = 3
    f["i"] = faces
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        "comment fresnelfit.mesh.uv_sphere(64, 128), radius 1, made by "
        "tests/reference/make_mitsuba_refs.py\n"
        f"element vertex {len(v)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property float nx\nproperty float ny\nproperty float nz\n"
        f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(v.tobytes())
        fh.write(f.tobytes())


def make_mesh(path: Path) -> dict:
    from fresnelfit.mesh import uv_sphere

    m = uv_sphere(SPHERE["n_lat"], SPHERE["n_lon"], SPHERE["radius"])
    v = np.asarray(m.vertices, np.float64)
    n = np.asarray(m.normals, np.float64)
    f = np.asarray(m.faces, np.int64)
    write_ply(path, v, n, f)
    return {
        **SPHERE,
        "file": path.name,
        "num_vertices": len(v),
        "num_faces": len(f),
        "vertex_normals": True,
        "winding": "counter-clockwise seen from outside",
        "mitsuba_shape": {"type": "ply", "face_normals": False},
    }, (v, n, f)


def scene_dict(mi, bsdf: dict) -> dict:
    c = CAMERA
    return {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": MAX_DEPTH, "hide_emitters": False},
        "sensor": {
            "type": "perspective",
            "fov": c["fov_deg"],
            "fov_axis": c["fov_axis"],
            "near_clip": c["near_clip"],
            "far_clip": c["far_clip"],
            "to_world": mi.ScalarTransform4f().look_at(
                origin=c["origin"], target=c["target"], up=c["up"]
            ),
            "sampler": {"type": SAMPLER, "sample_count": 16, "seed": SEED},
            "film": {
                "type": "hdrfilm",
                "width": RES,
                "height": RES,
                "rfilter": {"type": "box"},
                "pixel_format": "rgb",
                "component_format": "float32",
            },
        },
        "emitter": {"type": "envmap", "filename": str(OUT / "envmap.exr"), "scale": 1.0},
        "sphere": {
            "type": "ply",
            "filename": str(OUT / "sphere.ply"),
            "face_normals": False,
            "bsdf": bsdf,
        },
    }


def check_mesh(mi, scene, v, n, f) -> dict:
    """Confirm Mitsuba loaded the PLY's triangles and normals unchanged."""
    shapes = [s for s in scene.shapes() if isinstance(s, mi.Mesh)]
    assert len(shapes) == 1
    s = shapes[0]
    pos = np.array(s.vertex_positions_buffer()).reshape(-1, 3)
    nrm = np.array(s.vertex_normals_buffer()).reshape(-1, 3)
    fac = np.array(s.faces_buffer()).reshape(-1, 3)
    assert s.has_vertex_normals() and not s.has_face_normals()
    assert pos.shape == v.shape and np.array_equal(fac, f), "Mitsuba re-ordered the mesh"
    dp = float(np.abs(pos - v.astype(np.float32)).max())
    dn = float(np.abs(nrm - n.astype(np.float32)).max())
    assert dp < 1e-6 and dn < 1e-6, (dp, dn)
    return {"max_abs_position_diff": dp, "max_abs_normal_diff": dn}


def timed_render(mi, scene, spp: int, seed: int = SEED) -> tuple[np.ndarray, float]:
    t0 = time.perf_counter()
    img = mi.render(scene, spp=spp, seed=seed)
    img = np.array(img, dtype=np.float32)
    return img, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-bench", action="store_true", help="skip the spp timing series")
    ap.add_argument("--only", nargs="*", help="render only these (names from RENDERS)")
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi

    from fresnelfit.io import write_exr

    mi.set_variant(VARIANT)
    OUT.mkdir(parents=True, exist_ok=True)
    json_path = OUT / "scenes.json"
    old = json.loads(json_path.read_text()) if json_path.exists() else {}

    env_info = make_envmap(OUT / "envmap.exr")
    mesh_info, (v, n, f) = make_mesh(OUT / "sphere.ply")

    renders = dict(old.get("renders", {}))
    mesh_check = None
    names = args.only or [*RENDERS, *TWINS]
    for name in names:
        base, seed = TWINS.get(name, (name, SEED))
        bsdf, spp = RENDERS[base]
        scene = mi.load_dict(scene_dict(mi, bsdf))
        if mesh_check is None:
            mesh_check = check_mesh(mi, scene, v, n, f)
        timed_render(mi, scene, 1)  # warm-up
        img, dt = timed_render(mi, scene, spp, seed)
        write_exr(OUT / f"{name}.exr", img, dtype="float32", compression="zip")
        bsdf_json = {
            k: (val["value"] if isinstance(val, dict) and val.get("type") == "rgb" else val)
            for k, val in bsdf.items()
        }
        renders[name] = {
            "file": f"{name}.exr",
            "bsdf": bsdf_json,
            "spp": spp,
            "seed": seed,
            "noise": NOISE[name],
            "wall_time_s": round(dt, 3),
        }
        print(f"{name}: {spp} spp in {dt:.1f} s", flush=True)

    timings = dict(old.get("timings", {}))
    if not args.no_bench:
        scene = mi.load_dict(scene_dict(mi, RENDERS["mirror"][0]))
        timed_render(mi, scene, 1)
        series = {}
        for spp in BENCH_SPP:
            _, dt = timed_render(mi, scene, spp)
            series[str(spp)] = round(dt, 3)
            print(f"bench mirror {spp} spp: {dt:.2f} s", flush=True)
        timings = {
            "scene": "mirror",
            "what": "wall time of mi.render(scene, spp) + conversion to NumPy, after a 1-spp "
            "warm-up render, time.perf_counter",
            "mirror_spp_to_seconds": series,
        }
    timings["machine"] = {
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "note": "2 CPU cores shared with other work; times are indicative",
    }

    meta = {
        "description": "Mitsuba 3 reference renders of a sphere under an environment map; "
        "made by tests/reference/make_mitsuba_refs.py",
        "date": datetime.date.today().isoformat(),
        "mitsuba_version": mi.__version__,
        "drjit_version": dr.__version__,
        "python_version": sys.version.split()[0],
        "variant": VARIANT,
        "integrator": {"type": "path", "max_depth": MAX_DEPTH, "hide_emitters": False},
        "camera": CAMERA,
        "camera_ray": "film (x, y) in [0,1]^2, y down: d ~ ((2x-1) t, (1-2y) t / aspect, -1) in "
        "camera space, t = tan(fov_x/2); image right = world +X, top = +Y for this camera",
        "film": {
            "type": "hdrfilm",
            "width": RES,
            "height": RES,
            "rfilter": "box",
            "pixel_format": "rgb",
            "component_format": "float32",
            "image_layout": "img[row, col, rgb], row 0 at the top; linear radiance",
        },
        "sampler": {
            "type": SAMPLER,
            "seed": SEED,
            "note": "mi.render(scene, spp=spp, seed=seed); every spp used is a perfect square, "
            "as the stratified sampler needs",
        },
        "envmap": env_info,
        "mesh": {
            **mesh_info,
            "mitsuba_load_check": mesh_check or old.get("mesh", {}).get("mitsuba_load_check"),
        },
        "renders": renders,
        "timings": timings,
    }
    json_path.write_text(json.dumps(meta, indent=2) + "\n")
    print(f"wrote {json_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
