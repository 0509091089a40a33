"""Environment-map lookups and conversion under ``jax.jit``, against GL's cube lookups (issue 3).

In one process, interleaved round by round, this measures:

* (a) bilinear lookups per second of ``jax.jit(lambda m, d: m.sample(d))`` for each map type
  (lat-long 512 x 1024, cube 6 x 256^2, dual paraboloid 2 x 256^2, sphere map 512^2, hemisphere
  256^2; 3 float32 channels, tabulated with ``envmap.from_function``) at ``N`` random unit
  float32 directions, timed to ``block_until_ready``; the first call of a fresh ``jax.jit`` and
  the AOT ``lower(...).compile()`` are timed separately, never in the runs;
* (b) the peer: the same number of bilinear cube lookups into ``[6, 256, 256, 3]`` float32
  faces done by GL in a fragment shader (Mesa's llvmpipe on a machine without a GPU), through
  ``bench_envmap_gl.gl_cube_lookups_per_second``: draw + finish + read-back, with the uploads
  reported separately; the ratio JAX time / GL time (target: ``CubeMap.sample`` within 4x);
* (c) ``envmap.resample(src, "cube", 256)`` (default ``supersample=2``) of a 1024 x 512
  lat-long map: its first call (trace, compile and one run) and its steady-state median
  (target: under 1 s).

Each timing is the median (with min and max) of ``--runs`` calls after warm-up.  Every round
times every JAX variant once and then one GL lookup (GL's timed loop calls back into this
script each round), and every timed call directly follows an untimed call of the same variant,
so that asynchronous buffer frees land on the variant that caused them.  The JAX cube map's
values are checked against GL's on the first 10^5 directions.

    python benchmarks/bench_envmap.py                       # 10^6 lookups, print the tables
    python benchmarks/bench_envmap.py --n 100000 --runs 5   # quick check
    python benchmarks/bench_envmap.py --results benchmarks/RESULTS.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from fresnelfit import envmap as E

if __package__:  # imported as benchmarks.bench_envmap
    from . import bench_envmap_gl as glbench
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
else:  # run as ``python benchmarks/bench_envmap.py``: benchmarks/ is sys.path[0]
    import bench_envmap_gl as glbench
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

SECTION = "## Environment-map lookups and conversion (issue 3)"
CODE = ("fresnelfit/envmap/", "fresnelfit/gl/")  # the code under test and the GL peer

#: (kind, resolution passed to from_function): lat-long N means N x 2N.
MAPS = (
    ("latlong", 512),
    ("cube", 256),
    ("dual_paraboloid", 256),
    ("sphere", 512),
    ("hemisphere", 256),
)
CHANNELS = 3
CONVERT_SRC, CONVERT_DST = ("latlong", 512), ("cube", 256)
TARGET_GL_RATIO = 4.0  # CubeMap.sample time / GL time
TARGET_CONVERT_S = 1.0
CHECK_N = 100_000  # directions on which the JAX cube is compared with GL's


def radiance(d: jax.Array) -> jax.Array:
    """A smooth 3-channel test environment: sky gradient, a sun lobe, a horizon band."""
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    sun = jnp.exp(40.0 * (0.48 * x + 0.6 * y + 0.64 * z - 1.0))
    return jnp.stack(
        [0.3 + 0.2 * y + 5.0 * sun, 0.4 + 0.3 * jnp.abs(x) + 4.0 * sun, 0.8 + 0.5 * z * z], axis=-1
    )


@dataclass
class Variant:
    name: str
    call: Callable[[], object]  # one call, blocked until its result is ready
    times: list[float] = field(default_factory=list)
    first_call_s: float | None = None  # first call of a fresh jit: trace + compile + one run
    compile_s: float | None = None  # AOT trace + lower + compile
    shape: tuple[int, ...] = ()

    @property
    def stats(self) -> Timing:
        return Timing.of(self.times)


def _lookup_variant(kind: str, m: E.AbstractEnvMap, d: jax.Array) -> Variant:
    def f(m, d):
        return m.sample(d)

    v = Variant(kind, call=lambda: None, shape=tuple(m.levels[0].shape))
    fresh = jax.jit(lambda m, d: f(m, d))  # a new function object: a fresh trace and compile
    v.first_call_s = timed(lambda: fresh(m, d).block_until_ready())
    start = time.perf_counter()
    jax.jit(f).lower(m, d).compile()
    v.compile_s = time.perf_counter() - start
    jitted = jax.jit(f)
    v.call = lambda: jitted(m, d).block_until_ready()
    return v


def run_benchmark(n: int, runs: int, warmup: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    d_np = rng.normal(size=(n, 3))
    d_np = (d_np / np.linalg.norm(d_np, axis=-1, keepdims=True)).astype(np.float32)
    d = jax.device_put(d_np)
    d.block_until_ready()

    maps = {kind: E.from_function(kind, radiance, res) for kind, res in MAPS}
    jax.block_until_ready(maps)
    assert all(m.channels == CHANNELS for m in maps.values())

    # (c) first: its first call then runs before any lookup was compiled in this process.
    src = maps[CONVERT_SRC[0]]
    assert src.resolution == (CONVERT_SRC[1], 2 * CONVERT_SRC[1])
    convert = Variant(
        f"resample {CONVERT_SRC[0]} -> {CONVERT_DST[0]}",
        call=lambda: E.resample(src, *CONVERT_DST).faces.block_until_ready(),
        shape=(6, CONVERT_DST[1], CONVERT_DST[1], CHANNELS),
    )
    convert.first_call_s = timed(convert.call)

    # (a) lookups, compiled now (first call of a fresh jit, then AOT), not in the runs.
    variants = [_lookup_variant(kind, maps[kind], d) for kind, _ in MAPS]
    variants.append(convert)
    for _ in range(warmup):
        for v in variants:
            v.call()

    def one_round() -> None:
        for v in variants:
            v.call()  # untimed: settles the previous variant's frees, as in a loop
            v.times.append(timed(v.call))

    # (b) GL, same machine, same run; its timed loop runs one round of the JAX variants before
    # each of its own timed lookups.
    gl = gl_error = None
    agreement = None
    try:
        from fresnelfit.gl import create_context
        from fresnelfit.gl import envmap as glenv

        ctx = create_context()
    except Exception as exc:  # no EGL / no GL: measure JAX alone, say so
        ctx, gl_error = None, f"{type(exc).__name__}: {exc}"
    if ctx is None:
        for _ in range(runs):
            one_round()
    else:
        try:
            gl = glbench.gl_cube_lookups_per_second(
                n=n,
                size=CONVERT_DST[1],
                runs=runs,
                warmup=max(warmup, 1),
                channels=CHANNELS,
                seed=seed,
                ctx=ctx,
                each_round=one_round,
            )
            cube = maps["cube"]
            head = d_np[: min(n, CHECK_N)]
            with glenv.GLCubeMap(ctx, np.asarray(cube.faces)) as gcube:
                ref = gcube.sample(head)
            mine = np.asarray(jax.jit(lambda m, d: m.sample(d))(cube, jnp.asarray(head)))
            agreement = float(np.max(np.abs(mine - ref)))
        finally:
            ctx.release()
    assert all(len(v.times) == runs for v in variants), "GL did not run every round"

    return {
        "n": n,
        "runs": runs,
        "warmup": warmup,
        "seed": seed,
        "variants": variants,
        "convert": convert,
        "gl": gl,
        "gl_error": gl_error,
        "agreement": agreement,
        "compilation_cache": jax.config.jax_compilation_cache_dir,
    }


# --------------------------------------------------------------------------------------------
# Reporting
# --------------------------------------------------------------------------------------------


def _rate(n: int, s: float) -> str:
    return f"{n / s / 1e6:.1f}"


def _ok(flag: bool) -> str:
    return "met" if flag else "NOT met"


def _shape(shape: tuple[int, ...]) -> str:
    return " x ".join(str(k) for k in shape)


def lookup_table(res: dict) -> list[str]:
    n, gl = res["n"], res["gl"]
    rows = [
        "| map | texels (L x H x W x C) | median ms | min ms | max ms | Mlookups/s | ns/lookup "
        "| time / GL cube | first call s | compile s |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for v in res["variants"]:
        if v is res["convert"]:
            continue
        t = v.stats
        ratio = f"{t.median / gl.lookup_s.median:.2f}x" if gl else "-"
        rows.append(
            f"| `{v.name}` | {_shape(v.shape)} | {format_ms(t.median)} | {format_ms(t.min)} "
            f"| {format_ms(t.max)} | {_rate(n, t.median)} | {1e9 * t.median / n:.1f} | {ratio} "
            f"| {v.first_call_s:.3f} | {v.compile_s:.3f} |"
        )
    if gl:
        for label, t in (
            ("GL cube: draw + finish + read-back", gl.lookup_s),
            ("GL cube: draw + finish only", gl.draw_s),
        ):
            rows.append(
                f"| {label} | 6 x {gl.size} x {gl.size} x {gl.channels} | {format_ms(t.median)} "
                f"| {format_ms(t.min)} | {format_ms(t.max)} | {_rate(n, t.median)} "
                f"| {1e9 * t.median / n:.1f} | {t.median / gl.lookup_s.median:.2f}x | - | - |"
            )
    return rows


def gl_table(res: dict) -> list[str]:
    gl = res["gl"]
    if not gl:
        return [f"GL peer not measured: {res['gl_error']}."]
    rows = [
        "| GL upload (not in the lookup time) | median ms | min ms | max ms |",
        "|---|---:|---:|---:|",
    ]
    for label, t in (
        (f"faces: cube texture, 6 x {gl.size}^2 x {gl.channels} float32", gl.upload_faces_s),
        (f"directions: {gl.n:,} into an RGBA32F texture + framebuffer", gl.upload_directions_s),
    ):
        rows.append(
            f"| {label} | {format_ms(t.median)} | {format_ms(t.min)} | {format_ms(t.max)} |"
        )
    return rows


def convert_table(res: dict) -> list[str]:
    c = res["convert"]
    t = c.stats
    return [
        "| conversion | first call s (incl. compile) | median s | min s | max s |",
        "|---|---:|---:|---:|---:|",
        f'| `resample(latlong 512 x 1024, "cube", 256)`, supersample 2 | {c.first_call_s:.3f} '
        f"| {t.median:.3f} | {t.min:.3f} | {t.max:.3f} |",
    ]


def targets(res: dict) -> list[str]:
    by = {v.name: v for v in res["variants"]}
    cube, gl, conv = by["cube"].stats, res["gl"], res["convert"]
    out = []
    if gl:
        ratio = cube.median / gl.lookup_s.median
        out.append(
            f"- `CubeMap.sample` within {TARGET_GL_RATIO:g}x of GL's lookup rate: "
            f"**{_ok(ratio <= TARGET_GL_RATIO)}** ({ratio:.2f}x: {format_ms(cube.median)} ms vs "
            f"{format_ms(gl.lookup_s.median)} ms for {res['n']:,} lookups; "
            f"{_rate(res['n'], cube.median)} vs {gl.lookups_per_second / 1e6:.1f} Mlookups/s)."
        )
    else:
        out.append(
            f"- `CubeMap.sample` within {TARGET_GL_RATIO:g}x of GL: **not measured** (no GL)."
        )
    med, first = conv.stats.median, conv.first_call_s
    out.append(
        f"- lat-long 1024 x 512 -> cube 6 x 256^2 under {TARGET_CONVERT_S:g} s: "
        f"**{_ok(med < TARGET_CONVERT_S)}** steady state ({med:.3f} s median); first call "
        f"including compilation {first:.3f} s ({_ok(first < TARGET_CONVERT_S)} if the first "
        "call is counted)."
    )
    return out


def _gl_line(res: dict) -> str:
    gl = res["gl"]
    if not gl:
        return f"- GL peer: not measured ({res['gl_error']})."
    agree = res["agreement"]
    check = (
        f"JAX `CubeMap.sample` vs GL on the same faces, first {min(res['n'], CHECK_N):,} "
        f"directions: max abs diff {agree:.2e}"
        if agree is not None
        else "no value check"
    )
    return (
        f"- GL peer: {gl.renderer}, OpenGL {gl.gl_version}; `bench_envmap_gl."
        f"gl_cube_lookups_per_second(n={gl.n}, size={gl.size})`, fragment path (one bilinear "
        "`textureLod` per pixel of a float32 framebuffer, seamless), random float32 faces and "
        f"normal-random directions; fragment vs transform-feedback max abs diff "
        f"{gl.max_abs_diff_vs_transform_feedback:.2e}; {check}.  GL's own count of other "
        f"processes' CPU share during its part: "
        + ("unknown" if gl.other_cpu_share is None else f"{100 * gl.other_cpu_share:.0f}%")
        + "."
    )


def section(res: dict, mach: dict, git: dict, date: str) -> str:
    n = res["n"]
    cache = res["compilation_cache"]
    lines = [
        SECTION,
        "",
        "Command: `python benchmarks/bench_envmap.py"
        + f" --n {n} --runs {res['runs']} --warmup {res['warmup']} --seed {res['seed']}"
        + " --results benchmarks/RESULTS.md`",
        "",
        machine_line(mach),
        f"- Date: {date}.  Contention: {res['contention']}.",
        git_lines(git),
        _gl_line(res),
        f"- N = {n:,} float32 unit directions (normal random, normalised); maps tabulated with "
        "`envmap.from_function(kind, radiance, res)` (a smooth 3-channel sky with a sun lobe), "
        "bilinear filtering, level 0 only; lat-long 512 means 512 x 1024 (H x W).",
        f"- {res['runs']} timed runs after {res['warmup']} warm-up round(s), interleaved round "
        "by round (the five JAX lookups, the conversion, then one GL draw + read-back), each "
        "timed call directly after an untimed call of the same variant; median, min and max "
        "wall time per call, JAX timed to `block_until_ready`.  Mlookups/s = N / median; "
        "time / GL cube = median / GL's median draw + finish + read-back.",
        "- First call s: the first call of a fresh `jax.jit(lambda m, d: m.sample(d))` (trace, "
        "compile, one run); compile s: `jax.jit(f).lower(m, d).compile()` afterwards.  Neither "
        "is in the runs.  The conversion's first call is the first `resample` in the process, "
        "made before any lookup was compiled; persistent compilation cache "
        + (f"`{cache}`" if cache else "off")
        + ".",
        "",
        "Lookups (a, b):",
        "",
        *lookup_table(res),
        "",
        *gl_table(res),
        "",
        "Conversion (c):",
        "",
        *convert_table(res),
        "",
        "Targets:",
        "",
        *targets(res),
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=10**6, help="lookups per call (default 10^6)")
    p.add_argument("--runs", type=int, default=7, help="timed runs, >= 5 (default 7)")
    p.add_argument("--warmup", type=int, default=1, help="untimed warm-up rounds (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--results",
        type=Path,
        default=None,
        help="write/replace the section in this Markdown file (e.g. benchmarks/RESULTS.md)",
    )
    args = p.parse_args(argv)
    if args.n < 1 or args.runs < 5 or args.warmup < 0:
        p.error("need --n >= 1, --runs >= 5 (GL's median needs five), --warmup >= 0")

    mach, git = machine_info(), git_info(*CODE)
    date = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    with Contention() as contention:
        res = run_benchmark(args.n, args.runs, args.warmup, args.seed)
    res["contention"] = contention

    print(
        f"{mach['cpu']} | {mach['cores']} cores | jax {mach['jax']} | numpy {mach['numpy']} "
        f"| backend {mach['backend']} | commit {git['commit']} | {date}"
    )
    print(f"N = {args.n:,}, {args.runs} runs after {args.warmup} warm-up round(s)")
    print(f"contention: {contention}")
    print(_gl_line(res)[2:] + "\n")
    print("\n".join(lookup_table(res)))
    print()
    print("\n".join(gl_table(res)))
    print()
    print("\n".join(convert_table(res)))
    print()
    print("\n".join(targets(res)))
    if args.results is not None:
        write_section(args.results, SECTION, section(res, mach, git, date))
        print(f"\nwrote section {SECTION!r} to {args.results}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
