"""First calls (issue 14): what a new process or Jupyter kernel waits for, with and without
JAX's persistent compilation cache (``fresnelfit._cache``), against the steady state.

For each workload, in fresh Python processes:

* **cold**: a new, empty cache folder (``FRESNELFIT_CACHE_DIR``): import, then the first call
  (compilation included);
* **warm**: a second process on the same folder: the first call loads what the cold one
  compiled (fresnelfit's own programs from ``programs/``, untraced: ``fresnelfit._programs``);
* **steady**: the median of ``--runs`` further calls in that process.

Workloads: ``prefilter.chain`` of a 6 x 128^2 cube; a 256^2 render of a glossy coated sphere
(exact Fresnel, chain specular) under the bundled probe; a 3-parameter fit (IOR, exponent, kd)
of a 64^2 view.  Target: warm first call within 2x steady + 0.5 s.

    python benchmarks/bench_first_calls.py --results benchmarks/RESULTS.md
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

SECTION = "## First calls (issue 14)"

CHILD = r"""
import json, statistics, sys, time, warnings
t0 = time.perf_counter()
import numpy as np
from importlib.resources import as_file, files
from fresnelfit import camera, envmap, fit, fresnel, lighting, mesh, prefilter, render, shading
from fresnelfit import io as fio
t_import = time.perf_counter() - t0
with as_file(files("fresnelfit").joinpath("data/courtyard.exr")) as p:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        probe = fio.read_envmap(p)
work, runs = sys.argv[1], int(sys.argv[2])
cam = camera.Camera(camera.look_at((0.4, 0.6, 2.8), (0, 0, 0), (0, 1, 0)),
                    camera.perspective(0.75, 1, 0.1, 10))
if work == "chain":
    cube = envmap.resample(probe, "cube", 128, supersample=1)
    def call():
        c = prefilter.chain(cube)
        return np.asarray(c.maps[-1].levels[0])
elif work == "render":
    cube = envmap.resample(probe, "cube", 32, supersample=2)
    env = lighting.Environment(cube, specular=lighting.ChainPhong(5))
    m = shading.Material(0.35, 1.0, 40.0, fresnel.Dielectric(1.6))
    scene = render.Scene(mesh.uv_sphere(32, 64), shading.Coated(m, env))
    def call():
        return np.asarray(render.render(scene, cam, (256, 256)))
else:
    env = lighting.Environment(envmap.resample(probe, "cube", 16, supersample=2))
    sphere = mesh.uv_sphere(32, 64)
    truth = shading.Material(0.35, 1.0, 40.0, fresnel.Dielectric(1.6))
    scene = render.Scene(sphere, shading.Coated(truth, env))
    image = np.asarray(render.render(scene, cam, (64, 64)))
    guess = shading.Material(0.45, 1.0, 52.0, fresnel.Dielectric(2.0))
    def call():
        return fit.fit(image, sphere, cam, env, guess).params
t = time.perf_counter(); call(); first = time.perf_counter() - t
steady = []
for _ in range(runs):
    t = time.perf_counter(); call(); steady.append(time.perf_counter() - t)
print(json.dumps({"import": t_import, "first": first, "steady": statistics.median(steady)}))
"""


def _child(work: str, cache: Path, runs: int) -> dict:
    env = dict(os.environ, FRESNELFIT_CACHE_DIR=str(cache))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    out = subprocess.run(
        [sys.executable, "-c", CHILD, work, str(runs)],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def measure(work: str, runs: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="fresnelfit-cache-") as tmp:
        cold = _child(work, Path(tmp), runs)
        warm = _child(work, Path(tmp), runs)
    return {"work": work, "cold": cold, "warm": warm}


def section(rows, mach, git, date, runs, contention) -> str:
    names = {
        "chain": "`prefilter.chain`, 6 x 128^2 cube",
        "render": "256^2 glossy coated sphere (`render.render`)",
        "fit": "3-parameter fit, 64^2 view (`fit.fit`)",
    }
    lines = [
        SECTION,
        "",
        f"Command: `python benchmarks/bench_first_calls.py --runs {runs} "
        "--results benchmarks/RESULTS.md`",
        "",
        machine_line(mach),
        f"- Date: {date}.  Contention: {contention}.",
        git_lines(git),
        "",
        "Fresh processes; cold = an empty persistent compilation cache, warm = a second process "
        f"on the cache the cold one filled; steady = median of {runs} calls after the first. "
        "Target: warm first call <= 2 x steady + 0.5 s.",
        "",
        "| workload | import s | cold first call s | warm first call s | steady s | target s "
        "| met |",
        "|---|---:|---:|---:|---:|---:|:---:|",
    ]
    for r in rows:
        target = 2 * r["warm"]["steady"] + 0.5
        lines.append(
            f"| {names[r['work']]} | {r['warm']['import']:.2f} | {r['cold']['first']:.2f} | "
            f"{r['warm']['first']:.2f} | {r['warm']['steady']:.3f} | {target:.2f} | "
            f"{'yes' if r['warm']['first'] <= target else 'no'} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--results", type=Path)
    args = p.parse_args()
    with Contention() as c:
        rows = [measure(w, args.runs) for w in ("chain", "render", "fit")]
    date = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    git = git_info(
        "fresnelfit/_cache.py",
        "fresnelfit/_programs.py",
        "fresnelfit/prefilter/",
        "fresnelfit/fit/_solve.py",
    )
    text = section(rows, machine_info(), git, date, args.runs, str(c))
    print(text)
    if args.results is not None:
        _write_section(args.results, SECTION, text)


if __name__ == "__main__":
    main()
