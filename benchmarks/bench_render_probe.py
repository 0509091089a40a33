"""Rendering under a real probe at full resolution (issue 24): exact lobes through the table.

A glossy coated sphere (``uv_sphere(64, 128)``: 16,128 triangles; IOR 1.6, kd (0.3, 0.2, 0.1))
seen in one ``--size``^2 view under Blender's ``city`` probe (tests/data, 1024 x 512 texels, a
sun), at exponents 10, 100 and 1000, in a fresh process with an empty cache folder each:

* **exact**: ``render.render`` with the default ``Environment(probe)`` (``ExactPhong``), which
  shades the covered samples through a frequency-space table made at their reflection
  directions (its error below 5e-5 of the map's mean plus the value): the first render
  (compilation and the table included), the same view again (the table kept: median of
  ``--runs``), and a new view each time (the camera turned by 0.2 degrees: the table made
  anew for its directions, the map's coefficients kept);
* **chain**: ``Environment(probe, specular=ChainPhong())`` (cmft's exponent ladder,
  interpolated in log-exponent): the first render (the chain built), then steady; its
  difference from the exact image, as the largest absolute difference over the exact image's
  largest value and as the RMS difference over the exact image's RMS;
* **the sum over every texel** (``ExactPhong(tables=False)``, what ``render`` did before):
  timed on a 64^2 view of the same scene, steady, and scaled to the full view by the ratio of
  covered samples (its cost is samples x texels).

Targets (issue 24): the exact-grade render at most 1 s steady; the chain at most 0.2 s and
within 1e-3 of exact.

    python benchmarks/bench_render_probe.py --results benchmarks/RESULTS.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import tempfile
from pathlib import Path

try:
    from ._common import Contention, git_info, git_lines, machine_info, machine_line, run_child
    from ._common import write_section as _write_section
except ImportError:
    from _common import Contention, git_info, git_lines, machine_info, machine_line, run_child
    from _common import write_section as _write_section

SECTION = "## Rendering under a full-resolution probe (issue 24)"
ROOT = Path(__file__).resolve().parents[1]
EXPONENTS = (10.0, 100.0, 1000.0)

CHILD = r"""
import json, math, statistics, sys, time, warnings
import numpy as np
import jax
from fresnelfit import camera, fresnel, lighting, mesh, render, shading
from fresnelfit import io as fio
probe_path, size, s, runs = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
with warnings.catch_warnings():
    warnings.simplefilter("ignore", fio.NegativeRadianceWarning)
    probe = fio.read_envmap(probe_path)
sphere = mesh.uv_sphere(64, 128)
material = shading.Material((0.3, 0.2, 0.1), 1.0, s, fresnel.Dielectric(1.6))
def cam(turn=0.0):
    a = math.radians(turn)
    eye = (0.4 * math.cos(a) + 2.8 * math.sin(a), 0.6, 2.8 * math.cos(a) - 0.4 * math.sin(a))
    return camera.Camera(camera.look_at(eye, (0, 0, 0), (0, 1, 0)),
                         camera.perspective(0.75, 1, 0.1, 10))
def timed(fn):
    t = time.perf_counter(); out = jax.block_until_ready(fn()); return time.perf_counter() - t, out
def scene(env):
    return render.Scene(sphere, shading.Coated(material, env))
exact = scene(lighting.Environment(probe))
first, image = timed(lambda: render.render(exact, cam(), (size, size)))
same = [timed(lambda: render.render(exact, cam(), (size, size)))[0] for _ in range(runs)]
new = [timed(lambda i=i: render.render(exact, cam(0.2 * (i + 1)), (size, size)))[0]
       for i in range(runs)]
chain_first, chained = timed(lambda: render.render(
    scene(lighting.Environment(probe, specular=lighting.ChainPhong())), cam(), (size, size)))
chain_scene = scene(lighting.Environment(probe, specular=lighting.ChainPhong()))
chain = [timed(lambda: render.render(chain_scene, cam(), (size, size)))[0] for _ in range(runs)]
image, chained = np.asarray(image, np.float64), np.asarray(chained, np.float64)
diff = chained - image
brute = scene(lighting.Environment(probe, specular=lighting.ExactPhong(tables=False)))
small = 64
timed(lambda: render.render(brute, cam(), (small, small)))
brute_s = statistics.median(
    timed(lambda: render.render(brute, cam(), (small, small)))[0] for _ in range(2))
covered = lambda n: int(np.asarray(render.view_samples(exact, cam(), (n, n)).mask).sum())
ratio = covered(size) / covered(small)
print("RESULT", json.dumps({
    "first_s": first, "same_s": statistics.median(same), "new_s": statistics.median(new),
    "chain_first_s": chain_first, "chain_s": statistics.median(chain),
    "chain_max": float(np.abs(diff).max() / np.abs(image).max()),
    "chain_rms": float(np.sqrt(np.mean(diff**2)) / np.sqrt(np.mean(image**2))),
    "brute_small_s": brute_s, "brute_scaled_s": brute_s * ratio, "samples": covered(size),
}))
"""


def run(probe: Path, size: int, s: float, runs: int) -> dict:
    """One exponent's renders in a fresh process with an empty cache folder."""
    env = {"FRESNELFIT_CACHE_DIR": tempfile.mkdtemp(prefix="ff-bench-")}
    return run_child(CHILD, [probe, size, s, runs], env, f"exponent {s}")


def section(rows, mach, git, date, runs, size, contention) -> str:
    lines = [
        SECTION,
        "",
        f"Command: `python benchmarks/bench_render_probe.py --runs {runs} --size {size} "
        "--results benchmarks/RESULTS.md`",
        "",
        machine_line(mach),
        f"- Date: {date}.  Contention: {contention}.",
        git_lines(git),
        "",
        f"One {size}^2 view of a 16k-triangle glossy coated sphere under Blender's `city` probe "
        "(1024 x 512 texels), each exponent in a fresh process with an empty cache folder; "
        f"steady = median of {runs}; the sum over every texel timed at 64^2 and scaled by the "
        "covered samples:",
        "",
        "| exponent | covered samples | exact: first s | exact: same view s | exact: new view s "
        "| chain: first s | chain: steady s | chain vs exact: max / RMS | every texel (scaled) s |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s, r in rows:
        lines.append(
            f"| {s:g} | {r['samples']} | {r['first_s']:.2f} | {r['same_s']:.3f} | "
            f"{r['new_s']:.2f} | {r['chain_first_s']:.2f} | {r['chain_s']:.3f} | "
            f"{r['chain_max']:.1e} / {r['chain_rms']:.1e} | {r['brute_scaled_s']:.0f} |"
        )
    ok = lambda c: "met" if c else "NOT met"  # noqa: E731
    lines += [
        "",
        f"- Exact-grade at most 1 s steady: same view {ok(all(r['same_s'] <= 1 for _, r in rows))}"
        f", new view {ok(all(r['new_s'] <= 1 for _, r in rows))}.",
        f"- Chain at most 0.2 s: {ok(all(r['chain_s'] <= 0.2 for _, r in rows))}; within 1e-3 "
        f"of exact (largest difference over the largest value): "
        f"{ok(all(r['chain_max'] <= 1e-3 for _, r in rows))}.",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--size", type=int, default=512)
    p.add_argument("--results", type=Path)
    args = p.parse_args()
    probe = ROOT / "tests" / "data" / "envmaps" / "city.exr"
    with Contention() as c:
        rows = [(s, run(probe, args.size, s, args.runs)) for s in EXPONENTS]
    date = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    text = section(rows, machine_info(), git_info(), date, args.runs, args.size, str(c))
    print(text)
    if args.results is not None:
        _write_section(args.results, SECTION, text)


if __name__ == "__main__":
    main()
