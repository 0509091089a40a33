"""Baseline figures for issue 4 (prefiltering): what the exact methods cost today.

Measured, in one run, under ``jax.jit`` (median of ``--runs`` after a warm-up, compile timed
separately):

* SH irradiance (9 coefficients: projection with exact solid angles, then the clamped-cosine
  convolution) of a 1024 x 512 lat-long map; target 0.1 s (issue 4).
* Brute-force Phong prefiltering (``prefilter.phong``: every source texel for every target
  texel) of a 6 x N^2 cube at s = 64; target for the (not yet written) fast method: 2 s at
  N = 128.  Brute force is O(texels^2), so it is measured at N = 32 and 64 and its cost at 128
  extrapolated by the measured growth.

    python benchmarks/bench_prefilter.py
    python benchmarks/bench_prefilter.py --runs 5 --results benchmarks/RESULTS.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import Contention, Timing, git_info, git_lines, machine_info, machine_line, timed

from fresnelfit import envmap as E
from fresnelfit import prefilter as P
from fresnelfit import sh

HEADING = "## Prefiltering baseline (issue 4, exact methods)"


def _measure(fn, arg, runs: int) -> tuple[Timing, float]:
    first = timed(lambda: jax.block_until_ready(fn(arg)))
    return Timing.of([timed(lambda: jax.block_until_ready(fn(arg))) for _ in range(runs)]), first


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--results", type=Path)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    latlong = E.LatLong(rng.random((512, 1024, 3), dtype=np.float32))
    sh_fn = jax.jit(lambda m: sh.irradiance_coefficients(sh.project(m, 2)))
    rows = []
    with Contention() as contention:
        t_sh, first_sh = _measure(sh_fn, latlong, args.runs)
        rows.append(("SH irradiance (9 coeff.) of a 1024 x 512 lat-long", t_sh, first_sh))
        brute = {}
        for n in (32, 64):
            cube = E.from_function("cube", lambda d: 0.5 + 0.5 * d, n)
            fn = jax.jit(lambda m: P.phong(m, 64.0).faces)
            t, first = _measure(fn, cube, max(1, args.runs // 2 if n == 64 else args.runs))
            brute[n] = t.median
            rows.append((f"brute-force phong, s = 64, cube 6 x {n}^2", t, first))
    growth = brute[64] / brute[32]
    predicted_128 = brute[64] * growth
    mach, git = machine_info(), git_info("fresnelfit/sh.py", "fresnelfit/prefilter.py")
    lines = [
        HEADING,
        "",
        f"Command: `python benchmarks/bench_prefilter.py --runs {args.runs}`",
        "",
        machine_line(mach),
        f"- Date: {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC.  Contention: {contention}.",
        git_lines(git),
        "",
        "| what | median s | min s | max s | first call s (incl. compile) |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, t, first in rows:
        lines.append(f"| {name} | {t.median:.3f} | {t.min:.3f} | {t.max:.3f} | {first:.3f} |")
    lines += [
        "",
        f"- SH irradiance of a 1024 x 512 lat-long under 0.1 s: "
        f"**{'met' if t_sh.median < 0.1 else 'NOT met'}** ({t_sh.median:.3f} s).",
        f"- Brute force grows {growth:.1f}x from 32^2 to 64^2 faces (16x expected for "
        f"O(texels^2)); extrapolated to 128^2: about {predicted_128:.0f} s, against the 2 s "
        "target for the fast method, which does not exist yet.",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.results:
        from _common import write_section

        write_section(args.results, HEADING, text)
        print(f"wrote section {HEADING!r} to {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
