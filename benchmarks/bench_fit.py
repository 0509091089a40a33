"""Fitting speed (issue 13): three parameters (IOR, exponent, kd) from one 128^2 view.

A sphere (``uv_sphere(32, 64)``) under the bundled probe resampled to a 6 x 16^2 cube (exact
Phong sum), rendered by fresnelfit with ``Material(0.35, 1.0, 40.0, Dielectric(1.6))``, fitted
from a guess 30% off by:

* ``fresnelfit.fit.fit`` with optimistix ``LevenbergMarquardt``, ``Dogleg`` and ``BFGS``
  (rtol 1e-7, atol 1e-9), wall time of the whole call, compilation included ("first"), and of
  a second identical call (steady: compiled), and per iteration;
* the peer, measured in the same run: ``scipy.optimize.least_squares`` (trust-region
  reflective, 2-point finite differences with a relative step of 1e-3: the residual is
  float32, whose rounding swamps SciPy's default step of 1.5e-8) on the same residual (the
  same jitted fresnelfit forward model, in the same unconstrained parameters).

Targets: under 10 s including compilation, and at least 5x faster than the SciPy path at equal
accuracy.  Each steady timing is the median of ``--runs`` calls.

    python benchmarks/bench_fit.py --results benchmarks/RESULTS.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import statistics
import time
import warnings
from pathlib import Path

try:
    from ._common import Contention, git_info, git_lines, machine_info, machine_line
    from ._common import write_section as _write_section
except ImportError:
    from _common import Contention, git_info, git_lines, machine_info, machine_line
    from _common import write_section as _write_section

# "First call" means compilation included: no persistent compilation cache (fresnelfit._cache;
# benchmarks/bench_first_calls.py measures warm-cache first calls).
os.environ.setdefault("FRESNELFIT_CACHE_DIR", "off")

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import scipy.optimize

from fresnelfit import camera, envmap, fit, fresnel, lighting, mesh, render, shading
from fresnelfit import io as fio

SECTION = "## Fitting (issue 13)"
ROOT = Path(__file__).resolve().parents[1]
PROBE = ROOT / "fresnelfit" / "data" / "courtyard.exr"
TRUTH = {"ior": 1.6, "exponent": 40.0, "kd": 0.35}


def setup(n: int):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fio.NegativeRadianceWarning)
        probe = fio.read_envmap(PROBE)
    env = lighting.Environment(envmap.resample(probe, "cube", 16, supersample=2))
    sphere = mesh.uv_sphere(32, 64)
    cam = camera.Camera(
        camera.look_at((0.4, 0.6, 2.8), (0, 0, 0), (0, 1, 0)), camera.perspective(0.75, 1, 0.1, 10)
    )
    truth = shading.Material(TRUTH["kd"], 1.0, TRUTH["exponent"], fresnel.Dielectric(TRUTH["ior"]))
    image = np.asarray(render.render(render.Scene(sphere, shading.Coated(truth, env)), cam, (n, n)))
    guess = shading.Material(0.35 * 1.3, 1.0, 40.0 * 1.3, fresnel.Dielectric(1.6 * 1.3))
    return env, sphere, cam, image, guess


def _errors(params) -> float:
    return max(abs(params[k] / v - 1) for k, v in TRUTH.items())


def run_optimistix(name, solver, problem, runs):
    env, sphere, cam, image, guess = problem
    t0 = time.perf_counter()
    first = fit.fit(image, sphere, cam, env, guess, solver=solver, max_steps=200)
    first_s = time.perf_counter() - t0
    steady = []
    for _ in range(runs):
        t0 = time.perf_counter()
        r = fit.fit(image, sphere, cam, env, guess, solver=solver, max_steps=200)
        steady.append(time.perf_counter() - t0)
    return {
        "name": name,
        "first_s": first_s,
        "steady_s": statistics.median(steady),
        "iterations": r.iterations,
        "per_iteration_ms": 1e3 * statistics.median(steady) / max(r.iterations, 1),
        "error": _errors(r.params),
        "converged": first.converged,
    }


def run_scipy(problem, runs, target_error):
    """scipy least_squares, 2-point finite differences, on the same jitted residual."""
    env, sphere, cam, image, guess = problem
    spec, prob, _ = fit._problem._prepare(
        None,
        image,
        sphere,
        cam,
        env,
        guess,
        ("ior", "exponent", "kd"),
        shading.Coated,
        None,
        None,
        None,
        1,
    )
    params, residual = spec.params, spec.residual()
    names = [p.name for p in params]
    r_jit = jax.jit(lambda v: residual(dict(zip(names, v, strict=True)), prob).ravel())
    u0 = np.array([float(p.inverse(p.where(guess), guess)) for p in params])

    def fun(v):
        return np.asarray(r_jit(jnp.asarray(v, jnp.float32)), np.float64)

    def natural(v):
        return {
            p.name: float(p.forward(jnp.float32(x), guess)) for p, x in zip(params, v, strict=True)
        }

    t0 = time.perf_counter()
    sol = scipy.optimize.least_squares(
        fun, u0, method="trf", diff_step=1e-3, xtol=1e-10, ftol=1e-12, gtol=1e-12
    )
    first_s = time.perf_counter() - t0
    steady = []
    for _ in range(runs):
        t0 = time.perf_counter()
        sol = scipy.optimize.least_squares(
            fun, u0, method="trf", diff_step=1e-3, xtol=1e-10, ftol=1e-12, gtol=1e-12
        )
        steady.append(time.perf_counter() - t0)
    return {
        "name": "scipy least_squares (trf, 2-point FD)",
        "first_s": first_s,
        "steady_s": statistics.median(steady),
        "iterations": int(sol.nfev),
        "per_iteration_ms": 1e3 * statistics.median(steady) / max(int(sol.nfev), 1),
        "error": _errors(natural(sol.x)),
        "converged": bool(sol.success),
    }


def section(rows, mach, git, date, runs, n, contention) -> str:
    lines = [
        SECTION,
        "",
        f"Command: `python benchmarks/bench_fit.py --runs {runs} --results benchmarks/RESULTS.md`",
        "",
        machine_line(mach),
        f"- Date: {date}.  Contention: {contention}.",
        git_lines(git),
        "",
        f"Three parameters (IOR, exponent, kd) from one {n}^2 view, from a guess 30% off; "
        f"steady = median of {runs} calls after the first:",
        "",
        "| solver | first call s (compile + solve) | steady s | iterations | ms per iteration "
        "| largest relative error | converged |",
        "|---|---:|---:|---:|---:|---:|:---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['name']} | {r['first_s']:.2f} | {r['steady_s']:.3f} | {r['iterations']} | "
            f"{r['per_iteration_ms']:.1f} | {r['error']:.1e} | "
            f"{'yes' if r['converged'] else 'no'} |"
        )
    lm, sp = rows[0], rows[-1]
    lines += [
        "",
        '(SciPy\'s "iterations" are residual evaluations, finite differences included.)',
        "",
        f"- Levenberg-Marquardt: {lm['first_s']:.1f} s including compilation (target < 10 s: "
        f"{'met' if lm['first_s'] < 10 else 'NOT met'}); steady {lm['steady_s']:.2f} s, "
        f"{sp['steady_s'] / lm['steady_s']:.1f}x faster than SciPy's steady "
        f"{sp['steady_s']:.2f} s (target 5x: "
        f"{'met' if sp['steady_s'] >= 5 * lm['steady_s'] else 'NOT met'}); "
        f"first calls: {sp['first_s'] / lm['first_s']:.1f}x.",
        "- The peer is the strongest SciPy path: finite differences on fresnelfit's own compiled "
        "forward model (Phong table included); with 3 parameters a forward-mode Jacobian costs "
        "about what 3 extra evaluations do, so the two can only differ by a small factor.",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--results", type=Path)
    args = p.parse_args()
    problem = setup(args.size)
    with Contention() as c:
        rows = [
            run_optimistix("optimistix LevenbergMarquardt", None, problem, args.runs),
            run_optimistix(
                "optimistix Dogleg", optx.Dogleg(rtol=1e-7, atol=1e-9), problem, args.runs
            ),
            run_optimistix("optimistix BFGS", optx.BFGS(rtol=1e-7, atol=1e-9), problem, args.runs),
        ]
        rows.append(run_scipy(problem, args.runs, rows[0]["error"]))
    date = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    text = section(rows, machine_info(), git_info(), date, args.runs, args.size, str(c))
    print(text)
    if args.results is not None:
        _write_section(args.results, SECTION, text)


if __name__ == "__main__":
    main()
