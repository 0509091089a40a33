"""Fitting under a real probe at full resolution (issue 24): the frequency-space table.

A glossy coated sphere (``uv_sphere(64, 128)``: 16,128 triangles; IOR 1.6, kd (0.3, 0.2, 0.1))
seen in one ``--size``^2 view under Blender's ``city`` probe (tests/data, 1024 x 512 texels,
a sun), fitted with ``fresnelfit.fit.fit`` (IOR, exponent, kd; Levenberg-Marquardt) from a
guess 30% off, at exponents 10, 100 and 1000.  The observed images are rendered by
``render.render`` with the exact Phong sum over every texel (no table: an evaluation of the
definition independent of the fit's table), noise-free, and kept in ``--cache`` between runs
(about 2 minutes each at 256^2 on this machine).

For each exponent, in a fresh process with an empty compilation cache: the first fit
(compilation included), then ``--runs`` more (steady: the median), the largest relative
errors of IOR, exponent and kd, the table the fit used (its bands and bright texels) and the
process's peak resident memory (``VmHWM``).

Targets (issue 24): IOR within 1e-4, exponent within 1e-3, kd within 1e-4 (relative); steady at
most 2 s; first call at most 15 s with an empty cache; peak memory at most 4 GiB.

    python benchmarks/bench_fit_probe.py --results benchmarks/RESULTS.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

try:
    from ._common import Contention, git_info, git_lines, machine_info, machine_line
    from ._common import write_section as _write_section
except ImportError:
    from _common import Contention, git_info, git_lines, machine_info, machine_line
    from _common import write_section as _write_section

SECTION = "## Fitting under a full-resolution probe (issue 24)"
ROOT = Path(__file__).resolve().parents[1]
EXPONENTS = (10.0, 100.0, 1000.0)

CHILD = r"""
import json, os, statistics, sys, time, warnings
import numpy as np
from fresnelfit import camera, fit, fresnel, lighting, mesh, prefilter, render, shading
from fresnelfit import io as fio
probe_path, cache = sys.argv[1], sys.argv[5]
size, s_true, runs = int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
with warnings.catch_warnings():
    warnings.simplefilter("ignore", fio.NegativeRadianceWarning)
    probe = fio.read_envmap(probe_path)
env = lighting.Environment(probe)
sphere = mesh.uv_sphere(64, 128)
cam = camera.Camera(
    camera.look_at((0.4, 0.6, 2.8), (0, 0, 0), (0, 1, 0)), camera.perspective(0.75, 1, 0.1, 10)
)
kd = np.array([0.3, 0.2, 0.1])
truth = shading.Material(tuple(kd), 1.0, s_true, fresnel.Dielectric(1.6))
path = os.path.join(cache, f"city_{size}_{s_true:g}.npy")
if os.path.exists(path):
    image = np.load(path)
else:
    scene = render.Scene(sphere, shading.Coated(truth, env))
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
}))
"""


def run(probe: Path, size: int, s: float, runs: int, cache: Path) -> dict:
    env = dict(os.environ, FRESNELFIT_CACHE_DIR=tempfile.mkdtemp(prefix="ff-bench-"))
    args = [sys.executable, "-c", CHILD, str(probe), str(size), str(s), str(runs), str(cache)]
    out = subprocess.run(args, env=env, capture_output=True, text=True, check=False)
    lines = [x for x in out.stdout.splitlines() if x.startswith("RESULT ")]
    if not lines:
        raise SystemExit(f"exponent {s}: the child failed\n{out.stderr[-3000:]}")
    return json.loads(lines[0][7:])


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


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "ff-bench-probe")
    p.add_argument("--results", type=Path)
    args = p.parse_args()
    args.cache.mkdir(exist_ok=True)
    probe = ROOT / "tests" / "data" / "envmaps" / "city.exr"
    with Contention() as c:
        rows = [(s, run(probe, args.size, s, args.runs, args.cache)) for s in EXPONENTS]
    date = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    text = section(rows, machine_info(), git_info(), date, args.runs, args.size, str(c))
    print(text)
    if args.results is not None:
        _write_section(args.results, SECTION, text)


if __name__ == "__main__":
    main()
