"""Shaded rendering speed (issue 11): the cost of shading, and fresnelfit against Mitsuba 3.

Part 1, the cost of shading.  A 256^2 view of a 20k-triangle sphere (``mesh.icosphere(5)``,
20,480 faces) from (0, 0, 3) under a 6 x 128^2 cube environment (a real probe resampled, its
``PrefilteredChain`` and SH irradiance precomputed once:
``Environment(map, specular=ChainPhong())``),
material ``Coated(Material(0.5, 1.0, 64.0, Dielectric(1.5)))``.  Measured, each a ``jax.jit``
of the whole call (so the rasterizer's capacities are fixed, as in a fitting loop):

* (a) rasterize + interpolate (positions and normals) of the same view: the peer;
* (b) ``render`` with the coated shader: the target is (b) <= 1.5 (a);
* (c) forward + backward of ``mean((render - target)^2)`` with respect to (ior, exponent, kd):
  the target is (c) <= 3 (b).

Part 2, fresnelfit vs Mitsuba 3 on the mirror sphere of ``tests/data/mitsuba`` (128^2, the
same triangles, the same lat-long map in Mitsuba's grid).  "Converged" is fresnelfit with
32 x 32 samples per pixel (the box integral of the pixel by a 1024-point product rule; Mitsuba's
images converge to the same integral, its 4096-sample image is within 2e-4 median of it).  For
Mitsuba at 16 to 4096 samples per pixel (``scalar_rgb``, rendered in this run when Mitsuba is
installed: ``pip install .[reference]``) and fresnelfit at 1 to 16 samples per axis, the RMS
distance to the converged image over the sphere's interior pixels and the wall time; the
target is fresnelfit's time to reach Mitsuba's 4096-sample error, at least 10x faster.

Each timing is the median (min, max) of ``--runs`` calls after a warm-up; first calls (trace,
compile, run) are reported separately.

    python benchmarks/bench_shading.py --results benchmarks/RESULTS.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import sys
import time
from pathlib import Path

try:
    from ._common import (
        Contention,
        first_and_runs,
        git_info,
        git_lines,
        machine_info,
        machine_line,
    )
    from ._common import write_section as _write_section
except ImportError:
    from _common import (
        Contention,
        first_and_runs,
        git_info,
        git_lines,
        machine_info,
        machine_line,
    )
    from _common import write_section as _write_section

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from fresnelfit import camera as C
from fresnelfit import envmap as E
from fresnelfit import fresnel, lighting, mesh, raster, render, shading
from fresnelfit import io as fio
from fresnelfit.raster.rasterize import _default_capacity

SECTION = "## Shaded rendering (issue 11)"
ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "mitsuba"
PROBE = ROOT / "tests" / "data" / "envmaps" / "courtyard.exr"


def part1(runs: int) -> dict:
    sphere = mesh.icosphere(5)
    cam = C.Camera.look_at((0.0, 0.0, 3.0), (0, 0, 0), fov_y=math.radians(45), near=0.5, far=10)
    res = (256, 256)
    probe = fio.read_envmap(PROBE)
    cube = E.resample(probe, "cube", 128)
    t0 = time.perf_counter()
    env = lighting.Environment(cube, specular=lighting.ChainPhong())
    jax.block_until_ready(env)
    precompute = time.perf_counter() - t0
    clip = cam.project(sphere.vertices)
    capacity = _default_capacity(clip, sphere.faces, res)  # the exact (triangle, tile) pairs

    @jax.jit
    def raster_only(verts, normals, faces):
        frags = raster.rasterize(cam.project(verts), faces, res, max_tile_pairs=capacity)
        return raster.interpolate(verts, frags, faces), raster.interpolate(normals, frags, faces)

    def material(p):
        return shading.Material(p["kd"], 1.0, p["exponent"], fresnel.Dielectric(p["ior"]))

    # Mesh and environment are arguments (traced), as in a fitting loop: closed over, XLA
    # would constant-fold the rasterizer's setup of the fixed mesh at compile time.
    @eqx.filter_jit
    def shaded_of(p, sphere, env):
        scene = render.Scene(sphere, shading.Coated(material(p), env))
        return render.render(scene, cam, res, max_tile_pairs=capacity)

    def shaded(p):
        return shaded_of(p, sphere, env)

    p0 = {"kd": jnp.float32(0.5), "exponent": jnp.float32(64.0), "ior": jnp.float32(1.5)}
    target = jnp.full((*res, 3), 0.5)

    @eqx.filter_jit
    def grad_of(p, sphere, env):
        loss = lambda q: jnp.mean((shaded_of(q, sphere, env) - target) ** 2)  # noqa: E731
        return jax.value_and_grad(loss)(p)

    def grad(p):
        return grad_of(p, sphere, env)

    out = {"triangles": int(sphere.faces.shape[0]), "resolution": res, "precompute_s": precompute}
    with Contention() as c:
        out["raster"] = first_and_runs(
            lambda: raster_only(sphere.vertices, sphere.normals, sphere.faces), runs
        )
        out["render"] = first_and_runs(lambda: shaded(p0), runs)
        out["grad"] = first_and_runs(lambda: grad(p0), runs)
    out["contention"] = str(c)
    return out


def _refs():
    """``tests/reference/make_mitsuba_refs.py``, which defines the references' scene."""
    if str(ROOT / "tests") not in sys.path:
        sys.path.insert(0, str(ROOT / "tests"))
    from reference import make_mitsuba_refs

    return make_mitsuba_refs


def _interior_rms(img, ref, mask):
    return float(np.sqrt(np.mean((np.asarray(img) - ref)[mask] ** 2)) / np.mean(ref[mask]))


def part2(runs: int, mitsuba_spp) -> dict:
    from scipy.ndimage import binary_erosion

    refs = _refs()
    meta = json.loads((DATA / "scenes.json").read_text())
    cam, res, sphere, env_map = refs.fresnelfit_view(meta, DATA)
    env = lighting.Environment(env_map)
    mirror = shading.Material(0.0, 1.0, None, fresnel.ConstantFresnel(1.0))
    scene = render.Scene(sphere, shading.Coated(mirror, env))
    conv = render.render_buffers(scene, cam, res, supersample=32, background=env_map)
    ref = np.asarray(conv.image, np.float64)
    mask = binary_erosion(np.asarray(conv.coverage) == 1, iterations=1)
    ours = {}
    for k in (1, 2, 4, 8, 16):
        fn = lambda k=k: render.render(scene, cam, res, supersample=k, background=env_map)  # noqa: E731
        first, t = first_and_runs(fn, runs)
        ours[k] = {"first_s": first, "time": t, "rms": _interior_rms(fn(), ref, mask)}
    theirs = {}
    try:
        import mitsuba as mi
    except ImportError:
        mi = None
    if mi is not None:
        mi.set_variant(refs.VARIANT)
        mscene = mi.load_dict(refs.scene_dict(mi, refs.RENDERS["mirror"][0]))
        refs.timed_render(mi, mscene, 1)
        for spp in mitsuba_spp:
            img, t = refs.timed_render(mi, mscene, spp)
            theirs[spp] = {"time_s": t, "rms": _interior_rms(img[..., :3], ref, mask)}
    return {
        "ours": ours,
        "mitsuba": theirs,
        "pixels": int(mask.sum()),
        "version": getattr(mi, "__version__", None) if mi else None,
    }


def section(r1, r2, mach, git, date, runs) -> str:
    ms = lambda s: f"{s * 1e3:.1f}"  # noqa: E731
    lines = [
        SECTION,
        "",
        f"Command: `python benchmarks/bench_shading.py --runs {runs} "
        "--results benchmarks/RESULTS.md`",
        "",
        machine_line(mach),
        f"- Date: {date}.  Contention (part 1): {r1['contention']}.",
        git_lines(git),
        "",
    ]
    a, b, c = (r1[k][1] for k in ("raster", "render", "grad"))
    lines += [
        f"Part 1: {r1['triangles']:,} triangles at {r1['resolution'][0]}^2 under a 6 x 128^2 "
        f"cube (chain and SH precomputed once in {r1['precompute_s']:.1f} s), median of {runs} "
        "(min, max) ms; first call (trace + compile + run) in s:",
        "",
        "| call | median ms | min | max | first call s |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, key in (
        ("(a) rasterize + interpolate", "raster"),
        ("(b) render, Coated shader", "render"),
        ("(c) forward + backward (ior, exponent, kd)", "grad"),
    ):
        f, t = r1[key]
        lines.append(f"| {name} | {ms(t.median)} | {ms(t.min)} | {ms(t.max)} | {f:.2f} |")
    shade = b.median / a.median
    back = c.median / b.median
    lines += [
        "",
        f"- Shading adds {100 * (shade - 1):.0f}% to (a) (target at most 50%: "
        f"**{'met' if shade <= 1.5 else 'not met'}**).",
        f"- Forward + backward is {back:.2f}x forward (target at most 3x: "
        f"**{'met' if back <= 3 else 'not met'}**).",
        "",
    ]
    lines += [
        f"Part 2: the 128^2 mirror sphere, RMS distance to the converged image over "
        f"{r2['pixels']} interior pixels (relative to their mean), wall time per image:",
        "",
        "| renderer | samples per pixel | RMS | median s | first call s |",
        "|---|---:|---:|---:|---:|",
    ]
    for k, v in r2["ours"].items():
        lines.append(
            f"| fresnelfit | {k * k} ({k}x{k}) | {v['rms']:.2e} | {v['time'].median:.3f} "
            f"| {v['first_s']:.2f} |"
        )
    for spp, v in r2["mitsuba"].items():
        lines.append(
            f"| Mitsuba {r2['version']} scalar_rgb | {spp} | {v['rms']:.2e} | {v['time_s']:.3f} | |"
        )
    if r2["mitsuba"]:
        top = max(r2["mitsuba"])
        goal = r2["mitsuba"][top]["rms"]
        hit = [(k, v) for k, v in r2["ours"].items() if v["rms"] <= goal]
        if hit:
            k, v = hit[0]
            speed = r2["mitsuba"][top]["time_s"] / v["time"].median
            lines += [
                "",
                f"- Mitsuba at {top} spp: RMS {goal:.2e} in {r2['mitsuba'][top]['time_s']:.1f} s; "
                f"fresnelfit reaches it at {k}x{k} samples in {v['time'].median:.2f} s: "
                f"**{speed:.0f}x faster** (target at least 10x: "
                f"**{'met' if speed >= 10 else 'not met'}**).",
            ]
        else:
            lines += [
                "",
                f"- fresnelfit did not reach Mitsuba's {top}-spp RMS {goal:.2e} at 16x16.",
            ]
    else:
        lines += ["", "- Mitsuba not installed: part 2 compares fresnelfit's sample counts only."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--mitsuba-spp", type=int, nargs="*", default=[16, 64, 256, 1024, 4096])
    ap.add_argument("--results", type=Path)
    args = ap.parse_args(argv)
    r1 = part1(args.runs)
    r2 = part2(max(3, args.runs // 2), args.mitsuba_spp)
    text = section(
        r1,
        r2,
        machine_info(),
        git_info("fresnelfit", "benchmarks/bench_shading.py"),
        dt.date.today().isoformat(),
        args.runs,
    )
    print(text)
    if args.results:
        _write_section(args.results, SECTION, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
