"""GL render to texture and shaded rendering against JAX (issue 12).

Part 1, the lecture's two render-to-texture methods.  The demo room (``data_synth.room``,
tessellation 8) rendered from (0.5, -0.5, 0.3) into a 6 x 256^2 float32 cube texture:

* FBO: each face attached in turn to the framebuffer (``glFramebufferTexture2D``);
* copy-to-texture: each face drawn into a 2D texture, then ``glCopyTexSubImage2D`` into the face;

timed to ``ctx.finish()`` (the cube stays on the GPU, as when it is sampled next), and with the
six faces read back to NumPy; JAX's ``render.render_cube`` of the same cube for comparison.

Part 2, a 512^2 shaded view: a 20k-triangle sphere (``mesh.icosphere(5)``) under a 6 x 128^2
cube of the bundled probe, ``Coated(Material(0.5, 1.0, 64.0, Dielectric(1.5)))`` with the
prefiltered chain and SH irradiance: GL (``GLRenderer.render``: draw and read back), JAX forward
(``render.render`` under ``jit``), JAX forward + backward (``value_and_grad`` of an image loss in
(kd, exponent, ior)).

Each timing is the median (min, max) of ``--runs`` calls after a first call, which is reported
separately (JAX: trace + compile + run; GL: shader compile + upload + draw).

    python benchmarks/bench_gl_render.py --results benchmarks/RESULTS.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import time
import warnings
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

import data_synth
from fresnelfit import camera as C
from fresnelfit import envmap as E
from fresnelfit import fresnel, gl, lighting, mesh, render, shading
from fresnelfit import io as fio
from fresnelfit.gl import render as glr
from fresnelfit.raster.rasterize import _default_capacity

SECTION = "## GL render to texture and shaded rendering (issue 12)"
ROOT = Path(__file__).resolve().parents[1]
PROBE = ROOT / "fresnelfit" / "data" / "courtyard.exr"
CENTRE = (0.5, -0.5, 0.3)


def part1(ctx, runs: int, n: int) -> dict:
    room = data_synth.room(tessellation=8)
    out = {"triangles": int(room.scene.mesh.faces.shape[0]), "size": n}
    with glr.GLRenderer(ctx, room.scene) as r, Contention() as c:
        cube = ctx.texture_cube((n, n), 4, dtype="f4")
        try:
            for method in glr.METHODS:

                def draw(method=method):
                    r.render_cube_texture(CENTRE, n, method=method, into=cube)
                    ctx.finish()

                out[f"{method}_draw"] = first_and_runs(draw, runs)
                out[f"{method}_read"] = first_and_runs(
                    lambda method=method: r.render_cube(CENTRE, n, method=method), runs
                )
        finally:
            cube.release()
        out["jax"] = first_and_runs(lambda: render.render_cube(room.scene, CENTRE, n).faces, runs)
        a = r.render_cube(CENTRE, n, method="fbo")
        b = r.render_cube(CENTRE, n, method="copy")
    out["identical"] = bool(np.array_equal(a, b))
    ref = np.asarray(render.render_cube(room.scene, CENTRE, n).faces)
    out["share_vs_jax"] = float(np.mean(np.abs(a - ref).max(-1) > 1e-3))
    out["contention"] = str(c)
    return out


def part2(ctx, runs: int, n: int) -> dict:
    sphere = mesh.icosphere(5)
    cam = C.Camera.look_at((0.0, 0.0, 3.0), (0, 0, 0), fov_y=math.radians(45), near=0.5, far=10)
    res = (n, n)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fio.NegativeRadianceWarning)
        probe = fio.read_envmap(PROBE)
    cube = E.resample(probe, "cube", 128)
    env = lighting.Environment(cube, specular=lighting.ChainPhong())
    capacity = _default_capacity(cam.project(sphere.vertices), sphere.faces, res)

    def material(p):
        return shading.Material(p["kd"], 1.0, p["exponent"], fresnel.Dielectric(p["ior"]))

    @eqx.filter_jit
    def shaded_of(p, sphere, env):
        scene = render.Scene(sphere, shading.Coated(material(p), env))
        return render.render(scene, cam, res, max_tile_pairs=capacity)

    target = jnp.full((*res, 3), 0.5)

    @eqx.filter_jit
    def grad_of(p, sphere, env):
        loss = lambda q: jnp.mean((shaded_of(q, sphere, env) - target) ** 2)  # noqa: E731
        return jax.value_and_grad(loss)(p)

    p0 = {"kd": jnp.float32(0.5), "exponent": jnp.float32(64.0), "ior": jnp.float32(1.5)}
    scene = render.Scene(sphere, shading.Coated(material(p0), env))
    out = {"triangles": int(sphere.faces.shape[0]), "size": n}
    with Contention() as c:
        t0 = time.perf_counter()
        renderer = glr.GLRenderer(ctx, scene)
        image = renderer.render(cam, res)
        out["gl_first_s"] = time.perf_counter() - t0
        try:
            out["gl"] = first_and_runs(lambda: renderer.render(cam, res), runs)[1]
        finally:
            renderer.release()
        out["jax"] = first_and_runs(lambda: shaded_of(p0, sphere, env), runs)
        out["grad"] = first_and_runs(lambda: grad_of(p0, sphere, env), runs)
    ref = np.asarray(shaded_of(p0, sphere, env))
    out["p99_vs_jax"] = float(np.quantile(np.abs(image - ref).max(-1), 0.99) / np.mean(ref))
    out["contention"] = str(c)
    return out


def section(r1, r2, mach, git, info, date, runs) -> str:
    ms = lambda s: f"{s * 1e3:.1f}"  # noqa: E731

    def row(name, first, t):
        return f"| {name} | {ms(t.median)} | {ms(t.min)} | {ms(t.max)} | {first:.2f} |"

    n = r1["size"]
    lines = [
        SECTION,
        "",
        f"Command: `python benchmarks/bench_gl_render.py --runs {runs} "
        "--results benchmarks/RESULTS.md`",
        "",
        machine_line(mach),
        f"- GL: {info['renderer']}, OpenGL {info['version']}.",
        f"- Date: {date}.  Contention: part 1 {r1['contention']}; part 2 {r2['contention']}.",
        git_lines(git),
        "",
        f"Part 1: the demo room ({r1['triangles']:,} triangles) into a 6 x {n}^2 float32 cube, "
        f"median of {runs} runs (ms; first call in s):",
        "",
        "| method | median ms | min | max | first call s |",
        "|---|---:|---:|---:|---:|",
        row("GL FBO cube faces, to ctx.finish()", *r1["fbo_draw"]),
        row("GL copy-to-texture, to ctx.finish()", *r1["copy_draw"]),
        row("GL FBO cube faces + read back", *r1["fbo_read"]),
        row("GL copy-to-texture + read back", *r1["copy_read"]),
        row("JAX render.render_cube", *r1["jax"]),
        "",
        f"- FBO and copy-to-texture texels identical: {'yes' if r1['identical'] else 'NO'}; GL vs "
        f"JAX: {r1['share_vs_jax']:.3%} of the texels differ by more than 1e-3 (edge texels).",
        f"- Copy-to-texture minus FBO: {ms(r1['copy_draw'][1].median - r1['fbo_draw'][1].median)} "
        f"ms per cube ({r1['copy_draw'][1].median / r1['fbo_draw'][1].median:.2f}x the FBO path); "
        f"the FBO runs themselves spread over "
        f"{ms(r1['fbo_draw'][1].max - r1['fbo_draw'][1].min)} ms.",
        "",
        f"Part 2: a {r2['size']}^2 view of a {r2['triangles']:,}-triangle sphere, Coated glossy "
        "(chain + SH) under a 6 x 128^2 cube:",
        "",
        "| renderer | median ms | min | max | first call s |",
        "|---|---:|---:|---:|---:|",
        row("GL (draw + read back)", r2["gl_first_s"], r2["gl"]),
        row("JAX forward (jit)", *r2["jax"]),
        row("JAX forward + backward (jit)", *r2["grad"]),
        "",
        f"- GL vs JAX: 99th percentile of |difference| {r2['p99_vs_jax']:.2g} of the image mean.",
        f"- JAX forward / GL: {r2['jax'][1].median / r2['gl'].median:.1f}x; forward + backward / "
        f"forward: {r2['grad'][1].median / r2['jax'][1].median:.2f}x.",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=7)
    p.add_argument("--cube", type=int, default=256)
    p.add_argument("--size", type=int, default=512)
    p.add_argument("--results", type=Path, help="write the section into this RESULTS.md")
    args = p.parse_args()
    ctx = gl.create_context()
    info = gl.gl_info(ctx)
    r1 = part1(ctx, args.runs, args.cube)
    r2 = part2(ctx, args.runs, args.size)
    date = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    text = section(r1, r2, machine_info(), git_info(), info, date, args.runs)
    print(text)
    if args.results is not None:
        _write_section(args.results, SECTION, text)


if __name__ == "__main__":
    main()
