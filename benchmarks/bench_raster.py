"""Rasterizer speed (issue 5): fresnelfit.raster under ``jax.jit`` against OpenGL and jaxrenderer.

The scene: UV spheres ``mesh.uv_sphere(n, 2 n)`` (``4 n (n - 1)`` triangles: n = 22, 71, 224
give about 2k, 20k and 200k) seen from (0.3, 0.4, 3) with a 40 degree field of view (the
sphere fills most of the view), at 128^2, 256^2 and 512^2 pixels; the attribute interpolated
is the vertex normal (3 floats).  For each (mesh, resolution) it measures, in one process:

* (a) fresnelfit forward: ``jax.jit`` of ``raster.rasterize`` + ``raster.interpolate(normals)``
  with a fixed ``max_tile_pairs``, computed once outside ``jit`` by the rasterizer's own
  ``_default_capacity(clip, faces, (H, W))`` (the exact count of (triangle, tile) pairs,
  rounded up);
* (b) fresnelfit forward + backward: ``jax.jit(jax.grad(loss, argnums=(0, 1)))`` of
  ``loss = sum(interpolated normals * fixed random weights)``, the gradient with respect to the
  clip positions and the normals;
* (c) OpenGL on the headless EGL context (Mesa's llvmpipe without a GPU): the same mesh drawn
  by the persistent :class:`fresnelfit.gl.raster.GLMeshRenderer` (index buffer uploaded once):
  the vertex upload (+ ``ctx.finish``), the draw (clear + draw + ``ctx.finish``), draw +
  read-back (``glReadPixels`` of attributes, triangle ids and depth, flipped), and a whole
  frame, upload + draw + read-back: the same work as (a), from clip positions in host memory to
  an image in host memory;
* (d) the PyPI package ``jaxrenderer`` (JAX, per-pixel over all triangles), in its own virtual
  environment (``--jaxrenderer-venv``, default ``/tmp/fresnelfit-jaxrenderer-venv``: created
  with ``python -m venv`` and ``pip install jaxrenderer`` when missing; on Python 3.11 pip
  resolves 0.3.x, 0.4.x needing 3.12), run by a small worker script in a subprocess that
  renders the same clip positions, normals and faces (passed through an ``.npz``) with
  ``renderer.render`` and a pass-through vertex shader.  Cases run from the cheapest
  (triangles x pixels) up; a case that exceeds ``--jaxrenderer-budget`` seconds (default 60,
  compile and runs together) is killed and reported "did not finish", and every case at
  least as large in both triangles and pixels is skipped.

Each timing is the median (with min and max) of ``--runs`` calls after ``--warmup`` rounds,
interleaved round by round over (a), (b) and the GL variants, each timed call directly after
an untimed call of the same variant (so asynchronous frees land on the variant that caused
them); JAX calls are timed to ``block_until_ready``, first calls (trace + compile + one run)
separately.  Coverage of (a) and (d) is checked against GL's (IoU).  Peak memory of (a) and (b)
at 200k triangles and 512^2 is measured in fresh subprocesses: the peak resident set
(``VmHWM``; ``ru_maxrss`` would include the launching process's RSS, inherited through fork +
exec, and JAX reports no memory statistics on CPU), with XLA's buffer plan for the call
(``compiled.memory_analysis()``); with ``--quick`` (or when that case is not run) the largest
case run is measured instead, and the report says so.

Targets: (a) at 20k triangles, 512^2 within 10x of llvmpipe; at least 100x faster than
jaxrenderer wherever it finishes; (b) within 3x of (a); peak memory under 2 GB.

    python benchmarks/bench_raster.py --quick               # 2k and 20k at 128^2 and 256^2
    python benchmarks/bench_raster.py --meshes 20k --resolutions 512 --runs 5
    python benchmarks/bench_raster.py --results benchmarks/RESULTS.md   # the full matrix
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib
import itertools
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

if __package__:  # imported as benchmarks.bench_raster
    from ._common import (
        Contention,
        Timing,
        format_ms,
        git_info,
        git_lines,
        machine_info,
        machine_line,
        timed,
        write_section,
    )
else:  # run as ``python benchmarks/bench_raster.py``: benchmarks/ is sys.path[0]
    from _common import (
        Contention,
        Timing,
        format_ms,
        git_info,
        git_lines,
        machine_info,
        machine_line,
        timed,
        write_section,
    )

SECTION = "## Rasterizer (issue 5)"
CODE = ("fresnelfit/raster/", "fresnelfit/gl/raster.py")

#: Mesh name -> n of ``uv_sphere(n, 2 n)`` (4 n (n - 1) triangles).
MESHES = {"2k": 22, "20k": 71, "200k": 224}
RESOLUTIONS = (128, 256, 512)
QUICK_MESHES, QUICK_RESOLUTIONS, QUICK_RUNS = ("2k", "20k"), (128, 256), 3
EYE, TARGET, FOV_Y = (0.3, 0.4, 3.0), (0.0, 0.0, 0.0), math.radians(40.0)

DEFAULT_VENV = Path("/tmp/fresnelfit-jaxrenderer-venv")
TARGET_GL_CASE, TARGET_GL_RATIO = ("20k", 512), 10.0
TARGET_JAXRENDERER_SPEEDUP = 100.0
TARGET_GRAD_RATIO = 3.0
MEMORY_CASE, TARGET_MEMORY_MB = ("200k", 512), 2048.0

GL_VARIANTS = ("gl_upload", "gl_draw", "gl_draw_read", "gl_frame")
LABELS = {
    "fwd": "fresnelfit forward",
    "grad": "fresnelfit forward + backward",
    "gl_upload": "GL upload",
    "gl_draw": "GL draw",
    "gl_draw_read": "GL draw + read-back",
    "gl_frame": "GL upload + draw + read-back",
}


def triangles(mesh: str) -> int:
    n = MESHES[mesh]
    return 4 * n * (n - 1)


# --------------------------------------------------------------------------------------------
# The scene


def scene(mesh: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(clip positions [V, 4] float32, faces [F, 3] int32, normals [V, 3] float32); square
    images only, so the clip positions do not depend on the resolution."""
    from fresnelfit import mesh as M
    from fresnelfit.camera import Camera

    n = MESHES[mesh]
    m = M.uv_sphere(n, 2 * n)
    cam = Camera.look_at(EYE, TARGET, fov_y=FOV_Y, aspect=1.0, near=0.1, far=100.0)
    clip = np.asarray(cam.project(np.asarray(m.vertices, np.float32)), np.float32)
    return clip, np.asarray(m.faces, np.int32), np.asarray(m.normals, np.float32)


def fresnelfit_functions(clip, faces, normals, res: tuple[int, int], seed: int):
    """``(fwd, grad, args, capacity, capacity_s)``: fresh jitted (a) and (b), their arguments
    on the device, the ``max_tile_pairs`` used and the seconds to compute it."""
    import jax
    import jax.numpy as jnp

    from fresnelfit import raster

    rz = importlib.import_module("fresnelfit.raster.rasterize")  # the module, not the function
    c, f, n = jnp.asarray(clip), jnp.asarray(faces), jnp.asarray(normals)
    start = time.perf_counter()
    capacity = int(rz._default_capacity(c, f, res))
    capacity_s = time.perf_counter() - start
    weights = jnp.asarray(np.random.default_rng(seed).standard_normal((*res, 3)), jnp.float32)

    def forward(c, n, f):
        fragments = raster.rasterize(c, f, res, max_tile_pairs=capacity)
        return raster.interpolate(n, fragments, f)

    def loss(c, n, f):
        return jnp.sum(forward(c, n, f) * weights)

    args = jax.block_until_ready((c, n, f))
    return jax.jit(forward), jax.jit(jax.grad(loss, argnums=(0, 1))), args, capacity, capacity_s


# --------------------------------------------------------------------------------------------
# (a) - (c) in this process


@dataclass
class Case:
    mesh: str
    res: int
    capacity: int = 0
    capacity_s: float = 0.0
    first: dict[str, float] = field(default_factory=dict)
    times: dict[str, list[float]] = field(default_factory=dict)
    iou_vs_gl: float | None = None
    grad_finite: bool | None = None
    gl_coverage: np.ndarray | None = None
    jaxrenderer: dict | None = None

    @property
    def triangles(self) -> int:
        return triangles(self.mesh)

    def stats(self, name: str) -> Timing | None:
        t = self.times.get(name)
        return Timing.of(t) if t else None

    def median(self, name: str) -> float | None:
        s = self.stats(name)
        return None if s is None else s.median


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = int((a | b).sum())
    return float((a & b).sum() / union) if union else 1.0


def run_case(mesh: str, res: int, data, ctx, runs: int, warmup: int, seed: int) -> Case:
    import jax

    clip, faces, normals = data
    case = Case(mesh, res)
    shape = (res, res)
    fwd, grad, args, case.capacity, case.capacity_s = fresnelfit_functions(
        clip, faces, normals, shape, seed
    )
    variants: dict[str, Callable[[], object]] = {
        "fwd": lambda: jax.block_until_ready(fwd(*args)),
        "grad": lambda: jax.block_until_ready(grad(*args)),
    }
    case.first["fwd"] = timed(variants["fwd"])
    case.first["grad"] = timed(variants["grad"])
    image = np.asarray(fwd(*args))
    g = grad(*args)
    case.grad_finite = bool(all(np.isfinite(np.asarray(x)).all() for x in g))
    renderer = None
    if ctx is not None:
        from fresnelfit.gl.raster import GLMeshRenderer

        start = time.perf_counter()
        renderer = GLMeshRenderer(ctx, faces, shape, channels=3)
        out = renderer.render(clip, normals)
        case.first["gl_frame"] = time.perf_counter() - start
        case.gl_coverage = out.coverage
        covered = np.any(image != 0, axis=-1)  # unit normals: non-zero exactly where covered
        case.iou_vs_gl = iou(covered, out.coverage)

        def upload():
            renderer.upload(clip, normals)
            ctx.finish()

        def draw_read():
            renderer.draw()
            renderer.read()

        variants.update(
            gl_upload=upload,
            gl_draw=renderer.draw,
            gl_draw_read=draw_read,
            gl_frame=lambda: renderer.render(clip, normals),
        )
    try:
        for _ in range(warmup):
            for call in variants.values():
                call()
        case.times = {name: [] for name in variants}
        for _ in range(runs):
            for name, call in variants.items():
                call()  # untimed: its asynchronous frees land on itself
                case.times[name].append(timed(call))
    finally:
        if renderer is not None:
            renderer.release()
    return case


# --------------------------------------------------------------------------------------------
# (d) jaxrenderer, in its own virtual environment

_PROBE = """
import importlib.metadata as md, json
names = ("jaxrenderer", "jax", "jaxlib", "jaxtyping", "numpy")
print(json.dumps({n: md.version(n) for n in names}))
"""

# Runs inside the jaxrenderer venv: python worker.py IN.npz OUT.json OUT.npz RUNS
_WORKER = '''
"""Render clip-space triangles with jaxrenderer's pipeline and time it (fresnelfit benchmark)."""
import json
import sys
import time
from functools import partial
from typing import NamedTuple

import numpy as np


def main():
    npz, out_json, out_npz, runs = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    import importlib.metadata as md

    import jax
    import jax.numpy as jnp

    update = jax.config.update

    def tolerant_update(name, value):  # jaxrenderer 0.3 sets "jax_array", gone in jax 0.4.x
        if name != "jax_array":
            update(name, value)

    jax.config.update = tolerant_update
    from jaxtyping import Array, Float
    from renderer import Buffers, Camera, render
    from renderer.shader import PerVertex, Shader

    data = np.load(npz)
    clip = jnp.asarray(data["clip"], jnp.float32)
    normals = jnp.asarray(data["normals"], jnp.float32)
    faces = jnp.asarray(data["faces"], jnp.int32)
    h, w = (int(v) for v in data["resolution"])

    class Extra(NamedTuple):
        clip: Float[Array, "vertices 4"]
        normal: Float[Array, "vertices 3"]

    class Varying(NamedTuple):
        normal: Float[Array, "3"]

    class ClipShader(Shader[Extra, Varying, Varying]):
        """gl_Position = the given clip position; the normal interpolated (smooth)."""

        @staticmethod
        @partial(jax.jit, inline=True)
        def vertex(gl_VertexID, gl_InstanceID, camera, extra):
            v = gl_VertexID
            return PerVertex(gl_Position=extra.clip[v]), Varying(extra.normal[v])

    # NDC -> pixels with the lower bound at -1/2: integer pixel coordinates are pixel centres.
    viewport = Camera.viewport_matrix(
        lowerbound=jnp.array([-0.5, -0.5], jnp.float32), dimension=jnp.array([w, h]), depth=1
    ).astype(jnp.float32)
    eye = jnp.eye(4, dtype=jnp.float32)
    camera = Camera.create(view=eye, projection=eye, viewport=viewport)
    extra = Extra(clip=clip, normal=normals)

    def buffers():  # render donates them: fresh ones for every call, made before timing
        zbuffer = jnp.ones((w, h), jnp.float32)
        return jax.block_until_ready(Buffers(zbuffer, (jnp.zeros((w, h, 3), jnp.float32),)))

    result = {"versions": {n: md.version(n) for n in ("jaxrenderer", "jax", "jaxlib")}}
    result.update(first_s=None, runs_s=[])

    def save():
        with open(out_json, "w") as f:
            json.dump(result, f)

    save()
    b = buffers()
    start = time.perf_counter()
    out = jax.block_until_ready(render(camera, ClipShader, b, faces, extra))
    result["first_s"] = time.perf_counter() - start
    save()
    zbuffer = np.asarray(out.zbuffer)  # [W, H], rows from the bottom
    np.savez(out_npz, coverage=(zbuffer < 1).T[::-1])
    for _ in range(runs):
        b = buffers()
        start = time.perf_counter()
        jax.block_until_ready(render(camera, ClipShader, b, faces, extra))
        result["runs_s"].append(time.perf_counter() - start)
        save()


main()
'''


def _tail(text: str, lines: int = 6) -> str:
    return " | ".join(line.strip() for line in text.strip().splitlines()[-lines:])


def jaxrenderer_env(venv: Path, log=print) -> dict:
    """``{"ok", "python", "versions", "created", "install_s", "reason"}``: the jaxrenderer venv,
    created and installed with pip when missing."""
    python = venv / "bin" / "python"
    env = {"ok": False, "python": str(python), "versions": {}, "created": False}
    env.update(install_s=None, reason="")

    def probe() -> dict | None:
        try:
            out = subprocess.run(
                [str(python), "-c", _PROBE], capture_output=True, text=True, timeout=60
            )
        except (OSError, subprocess.TimeoutExpired):
            return None
        return json.loads(out.stdout) if out.returncode == 0 else None

    if python.exists() and (versions := probe()):
        env.update(ok=True, versions=versions)
        return env
    log(f"jaxrenderer: creating {venv} and running `pip install jaxrenderer` there ...")
    start = time.perf_counter()
    try:
        made = subprocess.run(
            [sys.executable, "-m", "venv", str(venv)], capture_output=True, text=True, timeout=300
        )
        if made.returncode != 0:
            env["reason"] = f"`python -m venv {venv}` failed: {_tail(made.stderr)}"
            return env
        pip = subprocess.run(
            [str(python), "-m", "pip", "install", "jaxrenderer"],
            capture_output=True,
            text=True,
            timeout=1800,
        )
    except (OSError, subprocess.TimeoutExpired) as err:
        env["reason"] = f"could not create the venv or install jaxrenderer: {err}"
        return env
    env.update(created=True, install_s=time.perf_counter() - start)
    if pip.returncode != 0:
        env["reason"] = (
            f"`pip install jaxrenderer` failed (exit {pip.returncode}; is the package registry "
            f"reachable from here?): {_tail(pip.stderr or pip.stdout)}"
        )
        return env
    versions = probe()
    if not versions:
        env["reason"] = "jaxrenderer was installed but its version cannot be read"
        return env
    env.update(ok=True, versions=versions)
    return env


def run_jaxrenderer(env: dict, cases: list[Case], data: dict, runs: int, budget: float, log):
    """Fill ``case.jaxrenderer`` for each case, cheapest first (see the module docstring)."""
    failed: list[tuple[int, int]] = []  # (triangles, pixels) of cases that did not finish
    with tempfile.TemporaryDirectory(prefix="fresnelfit-jaxrenderer-") as tmp:
        worker = Path(tmp) / "worker.py"
        worker.write_text(_WORKER)
        child_env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
        child_env["JAX_PLATFORMS"] = "cpu"
        for case in sorted(cases, key=lambda c: c.triangles * c.res**2):
            size = (case.triangles, case.res**2)
            if any(size[0] >= f and size[1] >= p for f, p in failed):
                case.jaxrenderer = {"status": "skipped", "note": "a smaller case did not finish"}
                continue
            clip, faces, normals = data[case.mesh]
            tag = f"{case.mesh}-{case.res}"
            npz, out_json, out_npz = (Path(tmp) / f"{tag}{s}" for s in (".npz", ".json", "o.npz"))
            np.savez(npz, clip=clip, faces=faces, normals=normals, resolution=[case.res] * 2)
            log(f"jaxrenderer: {case.mesh} triangles, {case.res}^2 (budget {budget:g} s) ...")
            cmd = [env["python"], str(worker), str(npz), str(out_json), str(out_npz), str(runs)]
            start = time.perf_counter()
            status, note = "ok", ""
            try:
                done = subprocess.run(
                    cmd, capture_output=True, text=True, timeout=budget, env=child_env
                )
                if done.returncode != 0:
                    status, note = "failed", f"exit {done.returncode}: {_tail(done.stderr, 3)}"
            except subprocess.TimeoutExpired:
                status = "did not finish"
                note = f"killed after the {budget:g} s budget"
                failed.append(size)
            wall = time.perf_counter() - start
            result = json.loads(out_json.read_text()) if out_json.exists() else {}
            r = {"status": status, "note": note, "wall_s": wall, **result}
            if status == "did not finish" and result.get("runs_s"):
                r["note"] += f" ({len(result['runs_s'])} of {runs} runs done)"
            if out_npz.exists() and case.gl_coverage is not None:
                r["iou_vs_gl"] = iou(np.load(out_npz)["coverage"], case.gl_coverage)
            case.jaxrenderer = r


# --------------------------------------------------------------------------------------------
# Peak memory, in a fresh process


def _status_mb(key: str) -> float:
    """``VmHWM`` (peak resident set) or ``VmRSS`` of this process from /proc, in MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024  # kB
    return float("nan")


def memory_worker(mesh: str, res: int, mode: str) -> None:
    """(In a subprocess) peak memory of one jitted forward (or forward + backward) call.

    The peak is ``VmHWM``, the high-water mark of this process's own memory map.
    ``ru_maxrss`` is printed too but is not used: after fork + exec Linux reports the larger
    of the new map's peak and the launching process's RSS (here a JAX process with every
    benchmark case compiled).
    """
    import jax

    clip, faces, normals = scene(mesh)
    fwd, grad, args, capacity, _ = fresnelfit_functions(clip, faces, normals, (res, res), 0)
    jax.block_until_ready(args)
    baseline = _status_mb("VmHWM")
    fn = fwd if mode == "fwd" else grad
    start = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - start
    after_compile = _status_mb("VmHWM")
    plan = compiled.memory_analysis()
    rss_before = _status_mb("VmRSS")
    start = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    run_s = time.perf_counter() - start
    jax.block_until_ready(compiled(*args))
    mb = 1 / 2**20
    print(
        json.dumps(
            {
                "baseline_mb": baseline,
                "after_compile_mb": after_compile,
                "rss_before_run_mb": rss_before,
                "peak_mb": _status_mb("VmHWM"),
                "ru_maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                "xla_temp_mb": getattr(plan, "temp_size_in_bytes", float("nan")) * mb,
                "xla_args_mb": getattr(plan, "argument_size_in_bytes", float("nan")) * mb,
                "xla_output_mb": getattr(plan, "output_size_in_bytes", float("nan")) * mb,
                "compile_s": compile_s,
                "run_s": run_s,
                "capacity": capacity,
            }
        )
    )


def measure_memory(mesh: str, res: int, log) -> dict:
    out = {}
    for mode in ("fwd", "grad"):
        log(f"memory: {LABELS[mode]} at {mesh} triangles, {res}^2, in a subprocess ...")
        cmd = [sys.executable, str(Path(__file__).resolve()), "--memory-worker", mesh, str(res)]
        done = subprocess.run([*cmd, mode], capture_output=True, text=True, timeout=1800)
        if done.returncode != 0:
            out[mode] = {"error": f"exit {done.returncode}: {_tail(done.stderr, 3)}"}
        else:
            out[mode] = json.loads(done.stdout.strip().splitlines()[-1])
    return out


# --------------------------------------------------------------------------------------------
# Reports


def _ms(s: float | None) -> str:
    return "-" if s is None else format_ms(s)


def _ratio(a: float | None, b: float | None) -> str:
    return "-" if a is None or b is None else f"{a / b:.2f}x"


def _ok(ok: bool) -> str:
    return "met" if ok else "NOT met"


def _jr_time(case: Case) -> tuple[float | None, str]:
    r = case.jaxrenderer
    if r is None:
        return None, "-"
    if r.get("runs_s"):
        med = float(np.median(r["runs_s"]))
        return med, format_ms(med)
    if r["status"] == "skipped":
        return None, "skipped"
    return None, r["status"]


def fresnelfit_table(cases: list[Case]) -> list[str]:
    out = [
        "| mesh | triangles | pixels | max_tile_pairs | fwd median ms | min | max "
        "| fwd first call s | fwd+bwd median ms | min | max | fwd+bwd first call s "
        "| fwd+bwd / fwd | grad finite | coverage IoU vs GL |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|:---:|---:|",
    ]
    for c in cases:
        f, g = c.stats("fwd"), c.stats("grad")
        out.append(
            f"| {c.mesh} | {c.triangles:,} | {c.res}^2 | {c.capacity:,} | {_ms(f.median)} "
            f"| {_ms(f.min)} | {_ms(f.max)} | {c.first['fwd']:.2f} | {_ms(g.median)} "
            f"| {_ms(g.min)} | {_ms(g.max)} | {c.first['grad']:.2f} "
            f"| {_ratio(g.median, f.median)} | {'yes' if c.grad_finite else 'NO'} "
            f"| {'-' if c.iou_vs_gl is None else f'{c.iou_vs_gl:.4f}'} |"
        )
    return out


def peer_table(cases: list[Case]) -> list[str]:
    out = [
        "| mesh | pixels | GL upload ms | GL draw ms | GL draw + read ms "
        "| GL upload + draw + read ms | fwd / GL frame | fwd / GL draw "
        "| jaxrenderer first call s | jaxrenderer median ms | jaxrenderer / fwd "
        "| jaxrenderer IoU vs GL |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for c in cases:
        fwd = c.median("fwd")
        jr_med, jr_text = _jr_time(c)
        r = c.jaxrenderer or {}
        first = r.get("first_s")
        jr_iou = r.get("iou_vs_gl")
        out.append(
            f"| {c.mesh} | {c.res}^2 | {_ms(c.median('gl_upload'))} | {_ms(c.median('gl_draw'))} "
            f"| {_ms(c.median('gl_draw_read'))} | {_ms(c.median('gl_frame'))} "
            f"| {_ratio(fwd, c.median('gl_frame'))} | {_ratio(fwd, c.median('gl_draw'))} "
            f"| {'-' if first is None else f'{first:.2f}'} | {jr_text} "
            f"| {'-' if jr_med is None else f'{jr_med / fwd:.0f}x'} "
            f"| {'-' if jr_iou is None else f'{jr_iou:.4f}'} |"
        )
    return out


def scaling_tables(cases: list[Case]) -> list[str]:
    by = {(c.mesh, c.res): c for c in cases}
    meshes = [m for m in MESHES if any(c.mesh == m for c in cases)]
    resolutions = sorted({c.res for c in cases})
    out = []
    for name in ("fwd", "grad", "gl_frame", "jaxrenderer"):
        label = "jaxrenderer forward" if name == "jaxrenderer" else LABELS[name]
        out += [
            f"{label}, median ms (rows: triangles; columns: pixels):",
            "",
            "| triangles | " + " | ".join(f"{r}^2" for r in resolutions) + " |",
            "|---:|" + "---:|" * len(resolutions),
        ]
        for m in meshes:
            cells = []
            for r in resolutions:
                c = by.get((m, r))
                if c is None:
                    cells.append("")
                elif name == "jaxrenderer":
                    cells.append(_jr_time(c)[1])
                else:
                    cells.append(_ms(c.median(name)))
            out.append(f"| {triangles(m):,} | " + " | ".join(cells) + " |")
        out.append("")
    # Growth factors of the forward pass.
    lines = []
    for r in resolutions:
        t = [(triangles(m), by[(m, r)].median("fwd")) for m in meshes if (m, r) in by]
        for (f0, t0), (f1, t1) in itertools.pairwise(t):
            lines.append(f"{r}^2: {f0:,} -> {f1:,} triangles ({f1 / f0:.1f}x): {t1 / t0:.2f}x")
    for m in meshes:
        t = [(r, by[(m, r)].median("fwd")) for r in resolutions if (m, r) in by]
        for (r0, t0), (r1, t1) in itertools.pairwise(t):
            lines.append(
                f"{triangles(m):,} triangles: {r0}^2 -> {r1}^2 ({(r1 / r0) ** 2:.0f}x pixels): "
                f"{t1 / t0:.2f}x"
            )
    if lines:
        out += ["Forward time growth: " + "; ".join(lines) + ".", ""]
    return out


def memory_lines(mem: dict | None, case: tuple[str, int], quick_note: str) -> list[str]:
    if mem is None:
        return ["- Peak memory: not measured (`--no-memory`)."]
    out = []
    for mode in ("fwd", "grad"):
        m = mem[mode]
        if "error" in m:
            out.append(f"- Peak memory, {LABELS[mode]}: failed ({m['error']}).")
            continue
        out.append(
            f"- Peak memory, {LABELS[mode]}, {case[0]} triangles ({triangles(case[0]):,}) at "
            f"{case[1]}^2{quick_note}, in a fresh process: peak RSS (`VmHWM`) "
            f"**{m['peak_mb']:.0f} MB**; after imports, scene and `max_tile_pairs` = "
            f"{m['capacity']:,}: {m['baseline_mb']:.0f} MB; after compiling "
            f"({m['compile_s']:.1f} s): {m['after_compile_mb']:.0f} MB; resident before the "
            f"call {m['rss_before_run_mb']:.0f} MB; XLA's buffer plan for the call: "
            f"temporaries {m['xla_temp_mb']:.0f} MB, arguments {m['xla_args_mb']:.1f} MB, "
            f"outputs {m['xla_output_mb']:.1f} MB; one call {m['run_s'] * 1e3:.0f} ms "
            f"(`ru_maxrss` {m['ru_maxrss_mb']:.0f} MB includes the launching process's RSS "
            "through fork + exec, so it is not used)."
        )
    return out


def targets(cases: list[Case], mem: dict | None, mem_case, jr_env: dict | None) -> list[str]:
    by = {(c.mesh, c.res): c for c in cases}
    out = []
    c = by.get(TARGET_GL_CASE)
    if c is None or c.median("gl_frame") is None:
        why = "case not run" if c is None else "no GL"
        out.append(
            f"- forward at {TARGET_GL_CASE[0]} triangles, {TARGET_GL_CASE[1]}^2 within "
            f"{TARGET_GL_RATIO:g}x of llvmpipe: **not measured** ({why})."
        )
    else:
        fwd, frame, draw = c.median("fwd"), c.median("gl_frame"), c.median("gl_draw")
        out.append(
            f"- forward at {c.triangles:,} triangles, {c.res}^2 within {TARGET_GL_RATIO:g}x of "
            f"llvmpipe: **{_ok(fwd / frame <= TARGET_GL_RATIO)}** ({fwd / frame:.2f}x GL's "
            f"upload + draw + read-back: {format_ms(fwd)} ms vs {format_ms(frame)} ms; "
            f"{fwd / draw:.2f}x GL's draw alone, {format_ms(draw)} ms: "
            f"{_ok(fwd / draw <= TARGET_GL_RATIO)})."
        )
    if jr_env is None:
        out.append(
            "- at least 100x faster than jaxrenderer: **not measured** (`--no-jaxrenderer`)."
        )
    elif not jr_env["ok"]:
        out.append(
            f"- at least 100x faster than jaxrenderer: **not measured** ({jr_env['reason']})."
        )
    else:
        done = [(c, _jr_time(c)[0]) for c in cases if _jr_time(c)[0] is not None]
        unfinished = [c for c in cases if c.jaxrenderer and not c.jaxrenderer.get("runs_s")]
        if done:
            speedups = [(c, jr / c.median("fwd")) for c, jr in done]
            worst = min(speedups, key=lambda x: x[1])
            listed = ", ".join(f"{c.mesh}/{c.res}^2 {s:.0f}x" for c, s in speedups)
            out.append(
                f"- at least {TARGET_JAXRENDERER_SPEEDUP:g}x faster than jaxrenderer where it "
                f"finishes: **{_ok(worst[1] >= TARGET_JAXRENDERER_SPEEDUP)}** (worst "
                f"{worst[1]:.0f}x at {worst[0].mesh}/{worst[0].res}^2; {listed}); "
                f"{len(unfinished)} case(s) did not finish or were skipped."
            )
        else:
            out.append(
                "- at least 100x faster than jaxrenderer: **not measured** (no case finished)."
            )
    ratios = [(c, c.median("grad") / c.median("fwd")) for c in cases]
    worst = max(ratios, key=lambda x: x[1])
    out.append(
        f"- forward + backward within {TARGET_GRAD_RATIO:g}x of forward: "
        f"**{_ok(worst[1] <= TARGET_GRAD_RATIO)}** (worst {worst[1]:.2f}x at "
        f"{worst[0].mesh}/{worst[0].res}^2; "
        + ", ".join(f"{c.mesh}/{c.res}^2 {r:.2f}x" for c, r in ratios)
        + ")."
    )
    if mem is None:
        out.append(f"- peak memory under {TARGET_MEMORY_MB / 1024:g} GB: **not measured**.")
    else:
        peaks = {k: v.get("peak_mb") for k, v in mem.items()}
        if any(p is None for p in peaks.values()):
            out.append("- peak memory: **not measured** (a memory probe failed).")
        else:
            case_note = "" if tuple(mem_case) == MEMORY_CASE else " (not the target case)"
            top = max(peaks.values())
            out.append(
                f"- peak memory at {mem_case[0]}/{mem_case[1]}^2{case_note} under "
                f"{TARGET_MEMORY_MB / 1024:g} GB: **{_ok(top < TARGET_MEMORY_MB)}** (peak RSS "
                f"forward {peaks['fwd']:.0f} MB, forward + backward {peaks['grad']:.0f} MB)."
            )
    return out


def jaxrenderer_line(jr_env: dict | None, budget: float, runs: int) -> str:
    if jr_env is None:
        return "- jaxrenderer: not run (`--no-jaxrenderer`)."
    if not jr_env["ok"]:
        return f"- jaxrenderer: **not run**: {jr_env['reason']}."
    v = jr_env["versions"]
    made = (
        f"; the venv was created and installed in this run ({jr_env['install_s']:.0f} s)"
        if jr_env["created"]
        else ""
    )
    return (
        f"- jaxrenderer {v.get('jaxrenderer')} (PyPI) with jax {v.get('jax')}, jaxlib "
        f"{v.get('jaxlib')}, jaxtyping {v.get('jaxtyping')}, numpy {v.get('numpy')}, in its own "
        f"venv `{Path(jr_env['python']).parent.parent}`{made}.  The worker renders the same clip "
        "positions, faces and normals with `renderer.render` and a pass-through vertex shader "
        "(`gl_Position` = the clip position, the normal as a smooth varying; default primitive "
        "chooser and mixer, i.e. nearest front-facing triangle), a viewport offset by half a "
        "pixel so its integer sample positions are pixel centres, fresh buffers before each "
        f"timed call; first call (compile + run) and {runs} runs, all within a "
        f"{budget:g} s budget per case (cheapest first; a case over budget is killed and every "
        "case at least as large in triangles and pixels is skipped).  jaxrenderer 0.3 calls "
        "`jax.config.update('jax_array', True)`, an option jax 0.4.38 no longer has; the worker "
        "ignores that one call."
    )


def section(res: dict, mach: dict, git: dict, date: str) -> str:
    cases = res["cases"]
    lines = [
        SECTION,
        "",
        f"Command: `python benchmarks/bench_raster.py{' ' if res['argv'] else ''}{res['argv']}`",
        "",
        machine_line(mach),
        f"- Date: {date}.  Contention (fresnelfit and GL part): {res['contention']}.",
        git_lines(git),
        f"- GL: {res['gl']}.",
        jaxrenderer_line(res["jr_env"], res["jr_budget"], res["jr_runs"]),
        "- Scene: `mesh.uv_sphere(n, 2n)` (n = "
        + ", ".join(f"{MESHES[m]}" for m in MESHES if any(c.mesh == m for c in cases))
        + ") seen from (0.3, 0.4, 3) looking at the origin, 40 degree vertical field of view, "
        "square images; vertex normals interpolated (3 floats).  fresnelfit forward = "
        "`jax.jit(rasterize + interpolate)` with `max_tile_pairs` fixed from the "
        "rasterizer's `_default_capacity` (computed once, outside `jit`); forward + backward "
        "= `jax.jit(jax.grad(sum(normals image * fixed random weights)))` w.r.t. clip "
        "positions and normals.",
        f"- {res['runs']} timed runs after {res['warmup']} warm-up round(s), interleaved round "
        "by round over the fresnelfit and GL variants, each timed call directly after an "
        "untimed call of the same variant; median, min and max wall time per call (JAX timed "
        "to `block_until_ready`; GL's draw includes `ctx.finish`).  First calls (trace + "
        "compile + one run; GL: renderer creation + first frame) are not in the runs.",
        *memory_lines(res["memory"], res["memory_case"], res["memory_note"]),
        "",
        "fresnelfit (a, b):",
        "",
        *fresnelfit_table(cases),
        "",
        "Peers (c, d): GL with the persistent `GLMeshRenderer`; jaxrenderer in its own venv:",
        "",
        *peer_table(cases),
        "",
        "Scaling:",
        "",
        *scaling_tables(cases),
        "Targets:",
        "",
        *targets(cases, res["memory"], res["memory_case"], res["jr_env"]),
        "",
    ]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------


def _names(text: str, allowed) -> list:
    out = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in out if s not in {str(a) for a in allowed}]
    if bad or not out:
        raise argparse.ArgumentTypeError(f"choose from {', '.join(map(str, allowed))}; got {text}")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="2k and 20k at 128^2 and 256^2, 3 runs")
    p.add_argument(
        "--meshes",
        type=lambda s: _names(s, MESHES),
        default=None,
        help="comma-separated of 2k, 20k, 200k (default all)",
    )
    p.add_argument(
        "--resolutions",
        type=lambda s: [int(r) for r in _names(s, RESOLUTIONS)],
        default=None,
        help="comma-separated of 128, 256, 512 (default all)",
    )
    p.add_argument("--runs", type=int, default=None, help="timed runs, >= 3 (default 5)")
    p.add_argument("--warmup", type=int, default=1, help="untimed warm-up rounds (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-gl", action="store_true", help="skip the OpenGL peer")
    p.add_argument("--no-jaxrenderer", action="store_true", help="skip jaxrenderer")
    p.add_argument(
        "--jaxrenderer-venv",
        type=Path,
        default=DEFAULT_VENV,
        help=f"jaxrenderer's virtual environment (default {DEFAULT_VENV})",
    )
    p.add_argument(
        "--jaxrenderer-budget",
        type=float,
        default=60.0,
        help="seconds per jaxrenderer case, compile + runs (default 60)",
    )
    p.add_argument("--jaxrenderer-runs", type=int, default=3, help="timed runs (default 3)")
    p.add_argument("--no-memory", action="store_true", help="skip the peak-memory subprocesses")
    p.add_argument(
        "--results", type=Path, default=None, help="write/replace the section in this Markdown file"
    )
    p.add_argument(
        "--memory-worker", nargs=3, metavar=("MESH", "RES", "MODE"), help=argparse.SUPPRESS
    )
    args = p.parse_args(argv)
    if args.memory_worker:
        mesh, res, mode = args.memory_worker
        memory_worker(mesh, int(res), mode)
        return 0
    meshes = args.meshes or list(QUICK_MESHES if args.quick else MESHES)
    resolutions = args.resolutions or list(QUICK_RESOLUTIONS if args.quick else RESOLUTIONS)
    runs = args.runs if args.runs is not None else (QUICK_RUNS if args.quick else 5)
    if runs < 3 or args.warmup < 0 or args.jaxrenderer_runs < 1:
        p.error("need --runs >= 3, --warmup >= 0, --jaxrenderer-runs >= 1")
    argv_text = " ".join(sys.argv[1:] if argv is None else argv)

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    mach, git = machine_info(), git_info(*CODE)
    date = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    ctx, gl_text = None, "not run (`--no-gl`)"
    if not args.no_gl:
        from fresnelfit.gl import GLUnavailableError, create_context, gl_info

        try:
            ctx = create_context()
            info = gl_info(ctx)
            gl_text = (
                f"{info['renderer']}, OpenGL {info['version']}; `fresnelfit.gl.raster."
                "GLMeshRenderer` (RGBA32F attributes + R32I triangle id + DEPTH_COMPONENT32F "
                "depth, GL_LESS)"
            )
        except GLUnavailableError as err:
            gl_text = f"not available ({err})"

    data = {m: scene(m) for m in meshes}
    cases: list[Case] = []
    with Contention() as contention:
        for m in meshes:
            for r in resolutions:
                log(f"fresnelfit + GL: {m} triangles ({triangles(m):,}), {r}^2 ...")
                cases.append(run_case(m, r, data[m], ctx, runs, args.warmup, args.seed))
    if ctx is not None:
        ctx.release()

    jr_env = None
    if not args.no_jaxrenderer:
        jr_env = jaxrenderer_env(args.jaxrenderer_venv, log)
        if jr_env["ok"]:
            run_jaxrenderer(
                jr_env, cases, data, args.jaxrenderer_runs, args.jaxrenderer_budget, log
            )
        else:
            log(f"jaxrenderer: not run: {jr_env['reason']}")

    memory, memory_case, memory_note = None, MEMORY_CASE, ""
    if not args.no_memory:
        if args.quick or MEMORY_CASE[0] not in meshes or MEMORY_CASE[1] not in resolutions:
            memory_case = (meshes[-1], resolutions[-1])
            memory_note = " (the largest case run here, not the target's 200k/512^2)"
        memory = measure_memory(*memory_case, log)

    res = {
        "cases": cases,
        "runs": runs,
        "warmup": args.warmup,
        "argv": argv_text,
        "contention": contention,
        "gl": gl_text,
        "jr_env": jr_env,
        "jr_budget": args.jaxrenderer_budget,
        "jr_runs": args.jaxrenderer_runs,
        "memory": memory,
        "memory_case": memory_case,
        "memory_note": memory_note,
    }
    print(
        f"{mach['cpu']} | {mach['cores']} cores | jax {mach['jax']} | backend {mach['backend']} "
        f"| commit {git['commit']} | {date}"
    )
    print(f"{runs} runs after {args.warmup} warm-up round(s); contention: {contention}")
    print(f"GL: {gl_text}")
    print(jaxrenderer_line(jr_env, args.jaxrenderer_budget, args.jaxrenderer_runs)[2:])
    print()
    for block in (fresnelfit_table(cases), peer_table(cases), scaling_tables(cases)):
        print("\n".join(block))
        print()
    print("\n".join(memory_lines(memory, memory_case, memory_note)))
    print()
    print("\n".join(targets(cases, memory, memory_case, jr_env)))
    if args.results is not None:
        write_section(args.results, SECTION, section(res, mach, git, date))
        log(f"wrote section {SECTION!r} to {args.results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
