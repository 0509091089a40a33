"""Fitting under a real probe at full resolution (issue 24): the frequency-space table.

A glossy coated sphere (``uv_sphere(64, 128)``: 16,128 triangles; IOR 1.6, kd (0.3, 0.2, 0.1))
seen in one ``--size``^2 view under Blender's ``city`` probe (tests/data, 1024 x 512 texels,
a sun), fitted with ``fresnelfit.fit.fit`` (IOR, exponent, kd; Levenberg-Marquardt) from a
guess 30% off, at exponents 10, 100 and 1000.  The observed images are rendered by
``render.render`` with the exact Phong sum over every texel (``ExactPhong(tables=False)``: an
evaluation of the definition independent of the fit's table), noise-free, and kept in
``--cache`` between runs (about 2 minutes each at 256^2 on this machine).

For each exponent, in a fresh process with an empty compilation cache: the first fit
(compilation included), then ``--runs`` more (steady: the median), the largest relative
errors of IOR, exponent and kd, the table the fit used (its bands and bright texels) and the
process's peak resident memory (``VmHWM``).

Targets (issue 24): IOR within 1e-4, exponent within 1e-3, kd within 1e-4 (relative); steady at
most 2 s; first call at most 15 s with an empty cache; peak memory at most 4 GiB.

**Scaling** (``--scaling``): the fit at exponent 100 again under the probe resampled to 256 x 128
and 2048 x 1024 (each with its own observed image, rendered the same way: about 8 minutes at
2048 x 1024, kept in ``--cache``); target: steady times within 1.5x of each other.

**The peer** (``--peer-spp``): Mitsuba 3's inverse-rendering loop as its tutorials write it
(``llvm_ad_rgb``, the ``prb`` integrator, ``mi.ad.Adam(lr=0.01)``, the L2 loss against a
reference render) recovering a ``roughplastic`` sphere's ``eta``, ``alpha`` (Beckmann, the
roughness of exponent 100: ``sqrt(2 / (s + 2))``) and ``diffuse_reflectance`` from its own
``--ref-spp`` render of the same scene (the same PLY sphere, camera, 256^2 box-filtered film,
and the city probe, negative texels clipped to 0; each renderer fits its own images, so their
different lat-long row grids do not matter), from the same 30% offset (IOR 1.78, exponent 130,
kd x 1.3).  Its time runs from loading the scene to the first iteration whose IOR is within
1e-3 (relative; a loop that passes through the tolerance counts when it first does, which
favours the peer).  Mitsuba's LLVM variants need LLVM 19 (Debian's ``libllvm19``; with LLVM 15
its first kernel aborts the process).  Target: fresnelfit at least 20x faster.

    python benchmarks/bench_fit_probe.py --results benchmarks/RESULTS.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import tempfile
from pathlib import Path

try:
    from ._common import Contention, git_info, git_lines, machine_info, machine_line, run_child
    from ._common import write_section as _write_section
except ImportError:
    from _common import Contention, git_info, git_lines, machine_info, machine_line, run_child
    from _common import write_section as _write_section

SECTION = "## Fitting under a full-resolution probe (issue 24)"
ROOT = Path(__file__).resolve().parents[1]
EXPONENTS = (10.0, 100.0, 1000.0)
PEER_EXPONENT = 100.0
SCALING_EXPONENT = 100.0

CHILD = r"""
import json, os, statistics, sys, time, warnings
import numpy as np
from fresnelfit import camera, envmap, fit, fresnel, lighting, mesh, prefilter, render, shading
from fresnelfit import io as fio
probe_path, cache, res = sys.argv[1], sys.argv[5], sys.argv[6]
size, s_true, runs = int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
with warnings.catch_warnings():
    warnings.simplefilter("ignore", fio.NegativeRadianceWarning)
    probe = fio.read_envmap(probe_path)
if res != "full":
    probe = envmap.resample(probe, "latlong", tuple(int(x) for x in res.split("x")))
env = lighting.Environment(probe)
sphere = mesh.uv_sphere(64, 128)
cam = camera.Camera(
    camera.look_at((0.4, 0.6, 2.8), (0, 0, 0), (0, 1, 0)), camera.perspective(0.75, 1, 0.1, 10)
)
kd = np.array([0.3, 0.2, 0.1])
truth = shading.Material(tuple(kd), 1.0, s_true, fresnel.Dielectric(1.6))
name = f"city_{size}_{s_true:g}" + ("" if res == "full" else f"_{res}")
path = os.path.join(cache, name + ".npy")
if os.path.exists(path):
    image = np.load(path)
else:
    brute = lighting.Environment(probe, specular=lighting.ExactPhong(tables=False))
    scene = render.Scene(sphere, shading.Coated(truth, brute))
    image = np.asarray(render.render(scene, cam, (size, size)))
    np.save(path, image)
guess = shading.Material(tuple(kd * 1.3), 1.0, s_true * 1.3, fresnel.Dielectric(1 + 0.6 * 1.3))
def one():
    t = time.perf_counter()
    r = fit.fit(image, sphere, cam, env, guess, free=("ior", "exponent", "kd"), max_steps=100)
    return time.perf_counter() - t, r
first, r = one()
steady = [one()[0] for _ in range(runs)]
free = ("ior", "exponent", "kd")
args = (None, image, sphere, cam, env, guess, free, shading.Coated, None, None, None, 1)
_, problem, _ = fit._problem._prepare(*args)
table = problem.environment.specular_state
hwm = 0
for line in open("/proc/self/status"):
    if line.startswith("VmHWM"):
        hwm = int(line.split()[1]) / 1024
p = r.params
print("RESULT", json.dumps({
    "first_s": first, "steady_s": statistics.median(steady), "iterations": r.iterations,
    "converged": r.converged,
    "ior": abs(p["ior"] / 1.6 - 1), "exponent": abs(p["exponent"] / s_true - 1),
    "kd": float(np.max(np.abs(np.asarray(p["kd"]) / kd - 1))),
    "table": type(table).__name__, "bands": getattr(table, "num_bands", None),
    "samples": int(problem.samples.view.shape[0]), "peak_mb": hwm,
    "map": list(probe.resolution),
}))
"""

PEER = r"""
import json, math, os, sys, time, warnings
import numpy as np
import mitsuba as mi
mi.set_variant("llvm_ad_rgb")
import drjit as dr
from fresnelfit import io as fio
probe_path, ply, size, s_true, spp, ref_spp, cap, cache = sys.argv[1:9]
size, s_true, spp, ref_spp, cap = int(size), float(s_true), int(spp), int(ref_spp), float(cap)
with warnings.catch_warnings():
    warnings.simplefilter("ignore", fio.NegativeRadianceWarning)
    texels = np.asarray(fio.read_envmap(probe_path).levels[0][0], np.float32)  # [H, W, 3]
def alpha(s):  # the Beckmann roughness of the Phong exponent s
    return math.sqrt(2 / (s + 2))
kd = [0.3, 0.2, 0.1]
def scene_dict(eta, a, k):
    return {
        "type": "scene",
        "integrator": {"type": "prb", "max_depth": 2},
        "sensor": {
            "type": "perspective", "fov": math.degrees(0.75), "fov_axis": "x",
            "near_clip": 0.1, "far_clip": 10.0,
            "to_world": mi.ScalarTransform4f().look_at(
                origin=[0.4, 0.6, 2.8], target=[0, 0, 0], up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": size, "height": size,
                     "rfilter": {"type": "box"}, "pixel_format": "rgb"},
            "sampler": {"type": "independent", "sample_count": spp},
        },
        "light": {"type": "envmap", "bitmap": mi.Bitmap(np.maximum(texels, 0))},
        "sphere": {"type": "ply", "filename": ply, "bsdf": {
            "type": "roughplastic", "distribution": "beckmann", "alpha": a,
            "int_ior": eta, "ext_ior": 1.0, "nonlinear": False,
            "diffuse_reflectance": {"type": "rgb", "value": k}}},
    }
path = os.path.join(cache, f"mitsuba_{size}_{s_true:g}_{ref_spp}.npy")
if os.path.exists(path):
    ref = np.load(path)
else:
    scene = mi.load_dict(scene_dict(1.6, alpha(s_true), kd))
    ref = np.asarray(mi.render(scene, spp=ref_spp, seed=12345))
    np.save(path, ref)
start = time.perf_counter()
scene = mi.load_dict(scene_dict(1 + 0.6 * 1.3, alpha(1.3 * s_true), [1.3 * x for x in kd]))
params = mi.traverse(scene)
keys = ("sphere.bsdf.eta", "sphere.bsdf.alpha", "sphere.bsdf.diffuse_reflectance.value")
opt = mi.ad.Adam(lr=0.01)
for k in keys:
    opt[k] = params[k]
params.update(opt)
target = mi.TensorXf(ref)
reached, trace, it = {}, [], 0
while time.perf_counter() - start < cap:
    img = mi.render(scene, params, spp=spp, seed=it)
    loss = dr.mean(dr.square(img - target))
    dr.backward(loss)
    opt.step()
    opt[keys[0]] = dr.clip(opt[keys[0]], 1.01, 3.0)
    opt[keys[1]] = dr.clip(opt[keys[1]], 0.01, 1.0)
    opt[keys[2]] = dr.clip(opt[keys[2]], 0.0, 1.0)
    params.update(opt)
    it += 1
    err = abs(float(params[keys[0]][0]) / 1.6 - 1)
    now = time.perf_counter() - start
    trace.append((now, err))
    for tol in (1e-2, 1e-3):
        if err < tol and str(tol) not in reached:
            reached[str(tol)] = {"s": now, "iterations": it}
    if "0.001" in reached:
        break
a_now = float(params[keys[1]][0])
print("RESULT", json.dumps({
    "spp": spp, "ref_spp": ref_spp, "reached": reached, "iterations": it,
    "seconds": time.perf_counter() - start, "eta_error": trace[-1][1] if trace else None,
    "alpha_error": abs(a_now / alpha(s_true) - 1),
    "per_iteration_s": (trace[-1][0] - trace[0][0]) / max(1, len(trace) - 1) if trace else None,
    "first_iteration_s": trace[0][0] if trace else None,
    "version": mi.__version__,
}))
"""


def run(probe: Path, size: int, s: float, runs: int, cache: Path, res: str = "full") -> dict:
    """One exponent's fits in a fresh process with an empty cache folder; ``res``: the probe
    as it is (``"full"``) or resampled to ``"HxW"``."""
    env = {"FRESNELFIT_CACHE_DIR": tempfile.mkdtemp(prefix="ff-bench-")}
    return run_child(CHILD, [probe, size, s, runs, cache, res], env, f"exponent {s}")


def run_peer(probe: Path, size: int, s: float, spp: int, args) -> dict:
    """Mitsuba's loop in a fresh process whose Dr.Jit kernel cache (under ``$HOME``) is empty."""
    home = tempfile.mkdtemp(prefix="ff-bench-mitsuba-")
    ply = ROOT / "tests" / "data" / "mitsuba" / "sphere.ply"
    argv = [probe, ply, size, s, spp, args.ref_spp, args.peer_seconds, args.cache]
    env = {"HOME": home, "FRESNELFIT_CACHE_DIR": home}
    return run_child(PEER, argv, env, f"Mitsuba at {spp} spp")


def section(rows, mach, git, date, runs, size, contention) -> str:
    lines = [
        SECTION,
        "",
        f"Command: `python benchmarks/bench_fit_probe.py --runs {runs} --size {size} "
        "--results benchmarks/RESULTS.md`",
        "",
        machine_line(mach),
        f"- Date: {date}.  Contention: {contention}.",
        git_lines(git),
        "",
        f"IOR, exponent and kd from one {size}^2 view of a 16k-triangle sphere under Blender's "
        "`city` probe at its full 1024 x 512 texels, from a guess 30% off, noise-free; each row "
        "a fresh process with an empty compilation cache; steady = median of "
        f"{runs} fits after the first:",
        "",
        "| exponent | table (bands) | covered samples | first fit s | steady s | iterations "
        "| IOR rel. error | exponent rel. error | kd rel. error | peak MiB |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s, r in rows:
        lines.append(
            f"| {s:g} | {r['table']} ({r['bands']}) | {r['samples']} | {r['first_s']:.1f} | "
            f"{r['steady_s']:.2f} | {r['iterations']} | {r['ior']:.1e} | {r['exponent']:.1e} | "
            f"{r['kd']:.1e} | {r['peak_mb']:.0f} |"
        )
    ok = lambda c: "met" if c else "NOT met"  # noqa: E731
    lines += [
        "",
        f"- Accuracy (IOR 1e-4, exponent 1e-3, kd 1e-4): "
        f"{ok(all(r['ior'] < 1e-4 and r['exponent'] < 1e-3 and r['kd'] < 1e-4 for _, r in rows))}.",
        f"- Steady at most 2 s: {ok(all(r['steady_s'] <= 2 for _, r in rows))}; first call at "
        f"most 15 s: {ok(all(r['first_s'] <= 15 for _, r in rows))}; peak memory at most 4 GiB: "
        f"{ok(all(r['peak_mb'] <= 4096 for _, r in rows))}.",
    ]
    return "\n".join(lines) + "\n"


def scaling_section(full: dict, scaling: list, args) -> str:
    """The same fit under the probe resampled to other resolutions (module docstring)."""
    rows = sorted([(tuple(r["map"]), r) for _, r in scaling] + [(tuple(full["map"]), full)])
    lines = [
        "",
        f"The same fit at exponent {SCALING_EXPONENT:g} under the probe resampled "
        "(`envmap.resample`, bilinear, 2 x 2 points per texel) to other resolutions, each "
        "observed image rendered under its own map by the exact sum over every texel:",
        "",
        "| map | texels | table (bands) | first fit s | steady s | IOR rel. error "
        "| exponent rel. error | kd rel. error | peak MiB |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for (h, w), r in rows:
        lines.append(
            f"| {w} x {h} | {w * h:,} | {r['table']} ({r['bands']}) | {r['first_s']:.1f} | "
            f"{r['steady_s']:.2f} | {r['ior']:.1e} | {r['exponent']:.1e} | {r['kd']:.1e} | "
            f"{r['peak_mb']:.0f} |"
        )
    steady = [r["steady_s"] for _, r in rows]
    ratio = max(steady) / min(steady)
    lines += [
        "",
        f"- Steady times within 1.5x of each other: {'met' if ratio <= 1.5 else 'NOT met'} "
        f"(largest / smallest {ratio:.2f}).",
    ]
    return "\n".join(lines) + "\n"


def peer_section(ours: dict, peers: list[dict], args) -> str:
    """The side-by-side with Mitsuba 3 (module docstring, "The peer")."""
    version = peers[0]["version"]
    lines = [
        "",
        f"Side by side with Mitsuba {version} (`llvm_ad_rgb`, `prb`, `mi.ad.Adam(lr=0.01)`) "
        f"recovering a `roughplastic` sphere's `eta`, `alpha` and `diffuse_reflectance` from "
        f"its own {args.ref_spp}-spp render of the same scene (exponent {PEER_EXPONENT:g} as "
        f"Beckmann alpha {math.sqrt(2 / (PEER_EXPONENT + 2)):.4f}), from the same 30% offset; "
        "each loop in a fresh process with an empty kernel cache, its time counted from loading "
        "the scene (the reference render excluded) to the first iteration with IOR within the "
        f"tolerance, capped at {args.peer_seconds:g} s:",
        "",
        "| who | spp per iteration | s per iteration | IOR within 1e-2 | IOR within 1e-3 "
        "| final IOR rel. error |",
        "|---|---:|---:|---:|---:|---:|",
        f"| fresnelfit, first fit (cold) | exact | | | {ours['first_s']:.1f} s | "
        f"{ours['ior']:.1e} |",
        f"| fresnelfit, steady | exact | | | {ours['steady_s']:.2f} s | {ours['ior']:.1e} |",
    ]

    def when(r, tol):
        hit = r["reached"].get(str(tol))
        return f"{hit['s']:.1f} s ({hit['iterations']} it.)" if hit else "not reached"

    for r in peers:
        lines.append(
            f"| Mitsuba | {r['spp']} | {r['per_iteration_s']:.2f} | {when(r, 1e-2)} | "
            f"{when(r, 1e-3)} | {r['eta_error']:.1e} |"
        )
    hits = [r["reached"]["0.001"]["s"] for r in peers if "0.001" in r["reached"]]
    if hits:
        best = min(hits)
        lines += [
            "",
            f"- Mitsuba's fastest loop to IOR within 1e-3: {best:.1f} s: fresnelfit "
            f"{best / ours['first_s']:.0f}x faster on a first fit, {best / ours['steady_s']:.0f}x "
            f"steady (target 20x): {'met' if best / ours['first_s'] >= 20 else 'NOT met'} "
            "on the first fit.",
        ]
    else:
        lines += ["", f"- No Mitsuba loop reached IOR within 1e-3 in {args.peer_seconds:g} s."]
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "ff-bench-probe")
    p.add_argument("--results", type=Path)
    p.add_argument(
        "--peer-spp",
        type=lambda x: [int(v) for v in x.split(",") if v],
        default=[16, 64],
        help="Mitsuba's samples per pixel per iteration, one loop each ('' for no peer)",
    )
    p.add_argument(
        "--scaling",
        type=lambda x: [v for v in x.split(",") if v],
        default=["128x256", "1024x2048"],
        help="probe resolutions (HxW, resampled) for the scaling rows ('' for none)",
    )
    p.add_argument("--ref-spp", type=int, default=512, help="Mitsuba's reference render")
    p.add_argument("--peer-seconds", type=float, default=400.0, help="each loop's wall cap")
    args = p.parse_args()
    args.cache.mkdir(exist_ok=True)
    probe = ROOT / "tests" / "data" / "envmaps" / "city.exr"
    with Contention() as c:
        rows = [(s, run(probe, args.size, s, args.runs, args.cache)) for s in EXPONENTS]
        scaling = [
            (res, run(probe, args.size, SCALING_EXPONENT, args.runs, args.cache, res))
            for res in args.scaling
        ]
        peers = [run_peer(probe, args.size, PEER_EXPONENT, spp, args) for spp in args.peer_spp]
    date = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    text = section(rows, machine_info(), git_info(), date, args.runs, args.size, str(c))
    if scaling:
        text += scaling_section(dict(rows)[SCALING_EXPONENT], scaling, args)
    if peers:
        text += peer_section(dict(rows)[PEER_EXPONENT], peers, args)
    print(text)
    if args.results is not None:
        _write_section(args.results, SECTION, text)


if __name__ == "__main__":
    main()
