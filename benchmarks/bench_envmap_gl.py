"""Bilinear cube-map lookups per second by OpenGL (the GL half of the envmap benchmark).

The peer a combined envmap benchmark compares fresnelfit's JAX ``CubeMap.sample`` against: the
fragment path of :mod:`fresnelfit.gl.envmap` on this machine's GL driver (Mesa's llvmpipe on a
machine without a GPU).  For ``n`` random directions and random float32 ``[6, size, size, 3]``
faces it measures, separately:

* ``upload_faces_s``: creating the cube texture and writing the six faces (``ctx.finish``
  included);
* ``upload_directions_s``: uploading the directions into a float32 RGBA texture and allocating
  the float32 framebuffer (one fragment pass, see :class:`fresnelfit.gl.envmap.FragmentPass`);
* ``draw_s``: drawing the full-screen triangle (one bilinear ``textureLod`` per pixel) up to
  ``ctx.finish``;
* ``lookup_s``: draw + finish + reading the ``n x 3`` float32 results back (``glReadPixels``)
  into NumPy: what a caller of :func:`fresnelfit.gl.envmap.sample_cube` waits for, minus the
  uploads.  ``lookups_per_second = n / median(lookup_s)``.

Each timing is the median (with min and max) of ``runs`` timed calls after ``warmup`` untimed
ones, with ``time.perf_counter``.  The uploads are timed once per run too (a fresh texture each
run), in separate rounds from the draws; the directions' upload includes checking and packing
them on the host (NumPy).  llvmpipe draws with one thread per CPU, so the figure scales with
the cores available and suffers from other load: the result records how much CPU time other
processes used during the run.

    python benchmarks/bench_envmap_gl.py                      # 10^6 lookups into 256^2 faces
    python benchmarks/bench_envmap_gl.py --n 100000 --runs 5  # quick check

From another script::

    from bench_envmap_gl import gl_cube_lookups_per_second
    result = gl_cube_lookups_per_second(n=10**6, size=256, runs=7)
    result.lookups_per_second, result.lookup_s.median
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fresnelfit.gl import create_context, gl_info
from fresnelfit.gl import envmap as glenv

if __package__:  # imported as benchmarks.bench_envmap_gl
    from ._common import Timing, cpu_counters, describe_contention, other_cpu_share, timed
else:  # run as ``python benchmarks/bench_envmap_gl.py`` or imported with benchmarks/ on the path
    from _common import Timing, cpu_counters, describe_contention, other_cpu_share, timed

__all__ = ["GLLookupResult", "Timing", "gl_cube_lookups_per_second", "main"]


@dataclass(frozen=True)
class GLLookupResult:
    """What :func:`gl_cube_lookups_per_second` measured (seconds; see the module docstring)."""

    n: int
    size: int
    channels: int
    lookups_per_second: float
    lookup_s: Timing
    draw_s: Timing
    upload_faces_s: Timing
    upload_directions_s: Timing
    renderer: str
    gl_version: str
    cpu_count: int
    machine: str
    max_abs_diff_vs_transform_feedback: float
    other_cpu_share: float | None  # CPU time other processes used during the run (0..1)
    load_average: tuple[float, float]  # 1-minute load average before and after


def _time_uploads(ctx, faces, directions, runs: int) -> tuple[list[float], list[float]]:
    """Seconds to upload the faces and, separately, the directions, ``runs`` times each."""
    t_faces, t_dirs = [], []
    for _ in range(runs):
        start = time.perf_counter()
        cube = glenv.GLCubeMap(ctx, faces)
        ctx.finish()
        t_faces.append(time.perf_counter() - start)
        with cube:
            start = time.perf_counter()
            job = cube.fragment_pass(directions, filter="linear")
            ctx.finish()
            t_dirs.append(time.perf_counter() - start)
            job.release()
    return t_faces, t_dirs


def gl_cube_lookups_per_second(
    n: int = 10**6,
    size: int = 256,
    runs: int = 7,
    *,
    warmup: int = 2,
    channels: int = 3,
    seed: int = 0,
    ctx=None,
    each_round: Callable[[], object] | None = None,
) -> GLLookupResult:
    """Bilinear cube-map lookups per second by GL's fragment path (median of ``runs`` runs).

    **Arguments:** ``n`` directions (normal random, so every face and seam is hit) into random
    float32 faces ``[6, size, size, channels]``; ``runs`` >= 5 timed runs after ``warmup``
    untimed ones; ``ctx`` a moderngl context (a fresh one is made and released if ``None``);
    ``each_round``, if given, is called before each timed draw + read-back, followed by one
    untimed draw + read-back (so whatever it leaves behind settles before the timed one): a
    caller's own variants run there, interleaved round by round with GL's lookups.

    **Returns:** a :class:`GLLookupResult`; its ``lookups_per_second`` is ``n`` over the median
    of draw + finish + read-back.  Also checks the fragment path against the transform-feedback
    path on the first 10^5 directions (``max_abs_diff_vs_transform_feedback``).
    """
    if runs < 5:
        raise ValueError(f"runs must be >= 5 (the median of at least five runs); got {runs}")
    if n < 1 or size < 1:
        raise ValueError(f"n and size must be >= 1; got n={n}, size={size}")
    own = ctx is None
    ctx = create_context() if own else ctx
    load_before, cpu_before = os.getloadavg()[0], cpu_counters()
    try:
        rng = np.random.default_rng(seed)
        faces = rng.random((6, size, size, channels), dtype=np.float32)
        directions = rng.normal(size=(n, 3)).astype(np.float32)
        t_faces, t_dirs = _time_uploads(ctx, faces, directions, runs)
        with glenv.GLCubeMap(ctx, faces) as cube:
            with cube.fragment_pass(directions, filter="linear") as job:
                for _ in range(warmup):
                    job.run()
                t_draw = [timed(job.draw) for _ in range(runs)]
                t_lookup = []
                for _ in range(runs):
                    if each_round is not None:
                        each_round()
                        job.run()
                    t_lookup.append(timed(job.run))
                values = job.read()
            head = directions[: min(n, 100_000)]
            tf = cube.sample(head, method="transform_feedback")
            diff = float(np.abs(tf - values[: len(head)]).max())
        info = gl_info(ctx)
        other = other_cpu_share(cpu_before, cpu_counters())
    finally:
        if own:
            ctx.release()
    lookup = Timing.of(t_lookup)
    return GLLookupResult(
        n=n,
        size=size,
        channels=channels,
        lookups_per_second=n / lookup.median,
        lookup_s=lookup,
        draw_s=Timing.of(t_draw),
        upload_faces_s=Timing.of(t_faces),
        upload_directions_s=Timing.of(t_dirs),
        renderer=info["renderer"],
        gl_version=info["version"],
        cpu_count=os.cpu_count() or 0,
        machine=f"{platform.machine()} {platform.processor() or platform.platform()}",
        max_abs_diff_vs_transform_feedback=diff,
        other_cpu_share=other,
        load_average=(load_before, os.getloadavg()[0]),
    )


def format_result(r: GLLookupResult) -> str:
    """A short human-readable report of a :class:`GLLookupResult`."""
    contention = describe_contention(r.other_cpu_share, *r.load_average, during="")
    return "\n".join(
        [
            f"GL cube-map lookups (fragment path): {r.n} bilinear lookups into "
            f"[6, {r.size}, {r.size}, {r.channels}] float32 faces",
            f"  renderer: {r.renderer} ({r.gl_version}); {r.cpu_count} CPUs; {r.machine}",
            f"  draw + finish + read-back: {r.lookup_s}",
            f"  draw + finish only:        {r.draw_s}",
            f"  upload faces:              {r.upload_faces_s}",
            f"  upload directions:         {r.upload_directions_s}",
            f"  => {r.lookups_per_second / 1e6:.1f} M lookups/s (draw + read-back, median)",
            f"  fragment vs transform feedback: max |diff| = "
            f"{r.max_abs_diff_vs_transform_feedback:.3g}",
            f"  contention: {contention}",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--n", type=int, default=10**6, help="lookups per run (default 10^6)")
    parser.add_argument("--size", type=int, default=256, help="face size N (default 256)")
    parser.add_argument("--runs", type=int, default=7, help="timed runs, >= 5 (default 7)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed runs first (default 2)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    result = gl_cube_lookups_per_second(
        args.n, args.size, args.runs, warmup=args.warmup, seed=args.seed
    )
    print(format_result(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
