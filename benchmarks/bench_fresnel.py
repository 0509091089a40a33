"""Throughput of fresnelfit's Fresnel functions under ``jax.jit``, against plain NumPy (issue 2).

For ``N`` float32 cosines in [0, 1] this measures, in one process and interleaved round by round:

* the jitted forward pass of ``exact(cos, 1.5)``, ``schlick(cos, r0)`` and
  ``conductor(cos, 0.2, 3.0)``;
* a vectorised float32 NumPy implementation of the same formulas (written below), the peer;
* the jitted gradient ``jax.grad(lambda c: f(c).sum())`` of each, and its ratio to the forward;
* the compile time of the first call (trace + lower + compile), kept apart from the runs.

Each timing is the median (with min and max) of ``--runs`` calls after warm-up; JAX calls are
timed up to ``block_until_ready``.  NumPy and JAX results are compared (max abs difference) so
that the peer is known to compute the same thing.  The work is elementwise: BLAS threads
(``OPENBLAS_NUM_THREADS`` and friends) play no part.

    python benchmarks/bench_fresnel.py                      # full size, print the table
    python benchmarks/bench_fresnel.py --n 100000 --runs 3  # quick check
    python benchmarks/bench_fresnel.py --results benchmarks/RESULTS.md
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
import numpy as np

from fresnelfit.fresnel import conductor, exact, r0_from_ior, schlick

if __package__:  # imported as benchmarks.bench_fresnel
    from ._common import Contention, format_ms, git_info, git_lines, machine_info, machine_line
    from ._common import Timing as Stats
    from ._common import write_section as _write_section
else:  # run as ``python benchmarks/bench_fresnel.py``: benchmarks/ is sys.path[0]
    from _common import Contention, format_ms, git_info, git_lines, machine_info, machine_line
    from _common import Timing as Stats
    from _common import write_section as _write_section

SECTION = "## Fresnel evaluation (issue 2)"
CODE = "fresnelfit/fresnel/"  # the code under test, identified in the section

IOR = 1.5  # dielectric: light from air (n_i = 1) onto glass (n_t = 1.5)
COND_ETA, COND_K = 0.2, 3.0  # conductor: roughly silver / gold in the red
TARGET_GRAD_RATIO = 3.0


# --------------------------------------------------------------------------------------------
# The NumPy peer: the same formulas, vectorised, float32 throughout (NEP 50: Python scalars do
# not promote float32 arrays).  No gradient-safety guards: these are the plain formulas.
# --------------------------------------------------------------------------------------------


def np_exact(cos: np.ndarray, ior: float, ior_outside: float = 1.0) -> np.ndarray:
    """R = 1/2 ((g-c)/(g+c))^2 (1 + ((c(g+c) - eta^2)/(c(g-c) + eta^2))^2), TIR -> 1."""
    eta = np.float32(ior_outside) / np.float32(ior)
    eta2 = eta * eta
    c = eta * cos
    g2 = 1 + c * c - eta2
    tir = g2 < 0
    g = np.sqrt(np.maximum(g2, 0))
    gpc, gmc = g + c, g - c
    a = gmc / gpc
    b = (c * gpc - eta2) / (c * gmc + eta2)
    r = 0.5 * a * a * (1 + b * b)
    return np.where(tir, np.float32(1), r)


def np_schlick(cos: np.ndarray, r0: float) -> np.ndarray:
    """R = r0 + (1 - r0)(1 - cos)^5."""
    f0 = np.float32(r0)
    m = 1 - cos
    m2 = m * m
    return f0 + (1 - f0) * (m2 * m2 * m)


def np_conductor(cos: np.ndarray, eta: float, k: float, ior_outside: float = 1.0) -> np.ndarray:
    """The closed form of ``fresnelfit.fresnel.conductor`` (Lazányi and Szirmay-Kalos 2005)."""
    n = np.float32(eta) / np.float32(ior_outside)
    kk = np.float32(k) / np.float32(ior_outside)
    c2 = cos * cos
    s2 = 1 - c2
    t0 = (n * n - kk * kk) - s2
    nk = n * kk
    a2b2 = np.sqrt(t0 * t0 + 4 * nk * nk)
    # a^2 = (a2b2 + t0) / 2, or (n k)^2 / b^2 with b^2 = (a2b2 - t0) / 2 where t0 < 0 (no
    # cancellation), as in fresnel.py.
    p = 0.5 * (a2b2 + np.abs(t0))
    a = np.sqrt(np.where(t0 >= 0, p, nk * nk / p))
    t1, t2 = a2b2 + c2, 2 * a * cos
    rs = (t1 - t2) / (t1 + t2)
    t3, t4 = c2 * a2b2 + s2 * s2, t2 * s2
    rp = rs * ((t3 - t4) / (t3 + t4))
    return 0.5 * (rs + rp)


# --------------------------------------------------------------------------------------------
# Timing
# --------------------------------------------------------------------------------------------


@dataclass
class Timing:
    name: str
    times: list[float] = field(default_factory=list)
    compile_s: float | None = None  # trace + lower + compile
    first_call_s: float | None = None  # first call of a fresh jit: compile + one run

    @property
    def stats(self) -> Stats:
        """Median, min and max of the runs."""
        return Stats.of(self.times)

    @property
    def median(self) -> float:
        return self.stats.median


@dataclass
class Case:
    name: str
    jax_f: Callable  # cos -> reflectance, not yet jitted
    np_f: Callable  # cos -> reflectance
    timings: dict[str, Timing] = field(default_factory=dict)
    max_abs_diff: float = float("nan")
    grad_finite: bool = False


def make_cases(r0: float) -> list[Case]:
    return [
        Case("exact", lambda c: exact(c, IOR), lambda c: np_exact(c, IOR)),
        Case("schlick", lambda c: schlick(c, r0), lambda c: np_schlick(c, r0)),
        Case(
            "conductor",
            lambda c: conductor(c, COND_ETA, COND_K),
            lambda c: np_conductor(c, COND_ETA, COND_K),
        ),
    ]


def grad_of(f: Callable) -> Callable:
    return jax.grad(lambda c: f(c).sum())


def time_compile(f: Callable, x: jax.Array) -> tuple[float, float]:
    """(AOT trace+lower+compile seconds, first-call seconds of a separate fresh ``jax.jit``)."""
    t0 = time.perf_counter()
    jax.jit(f).lower(x).compile()
    aot = time.perf_counter() - t0
    g = jax.jit(lambda c: f(c))  # a new function object: a fresh trace and compile
    t0 = time.perf_counter()
    g(x).block_until_ready()
    first = time.perf_counter() - t0
    return aot, first


def run_benchmark(n: int, runs: int, warmup: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    cos_np = rng.random(n, dtype=np.float32)  # uniform in [0, 1)
    cos_np[0], cos_np[-1] = 0.0, 1.0  # include both ends of the closed domain
    cos_jx = jax.device_put(cos_np)
    cos_jx.block_until_ready()
    r0 = float(r0_from_ior(IOR))

    cases = make_cases(r0)
    jitted: dict[tuple[str, str], Callable] = {}
    for case in cases:
        for kind, f in (("jax", case.jax_f), ("grad", grad_of(case.jax_f))):
            t = Timing(kind)
            t.compile_s, t.first_call_s = time_compile(f, cos_jx)
            case.timings[kind] = t
            jitted[case.name, kind] = jax.jit(f)
        case.timings["numpy"] = Timing("numpy")

        # Agreement check of the peer (and warm-up of every path).
        ref = np.asarray(jitted[case.name, "jax"](cos_jx))
        peer = case.np_f(cos_np)
        assert peer.dtype == np.float32, (case.name, peer.dtype)
        case.max_abs_diff = float(np.max(np.abs(ref.astype(np.float64) - peer)))
        gr = np.asarray(jitted[case.name, "grad"](cos_jx))
        case.grad_finite = bool(np.isfinite(gr).all())
        del ref, peer, gr

    def call(case: Case, kind: str) -> float:
        if kind == "numpy":
            t0 = time.perf_counter()
            case.np_f(cos_np)
            return time.perf_counter() - t0
        f = jitted[case.name, kind]
        t0 = time.perf_counter()
        f(cos_jx).block_until_ready()
        return time.perf_counter() - t0

    kinds = ("jax", "numpy", "grad")
    for _ in range(warmup):
        for case in cases:
            for kind in kinds:
                call(case, kind)
    # Interleave: every round times every variant once, so drift hits all of them alike.  Each
    # timed call directly follows an untimed call of the *same* variant: XLA frees a call's
    # buffers asynchronously, and that work (hundreds of MB for the gradients) would otherwise
    # be charged to whichever variant runs next rather than to the one that caused it.
    for _ in range(runs):
        for case in cases:
            for kind in kinds:
                call(case, kind)
                case.timings[kind].times.append(call(case, kind))

    return {"n": n, "runs": runs, "warmup": warmup, "seed": seed, "r0": r0, "cases": cases}


# --------------------------------------------------------------------------------------------
# Reporting
# --------------------------------------------------------------------------------------------


def _contention(res: dict) -> str:
    return str(res["contention"])


_ms = format_ms


def _rate(n: int, s: float) -> str:
    return f"{n / s / 1e6:.1f}"


def table(res: dict) -> list[str]:
    """Markdown table of the timings (also printed to stdout)."""
    n = res["n"]
    rows = [
        "| function | variant | median ms | min ms | max ms | Meval/s | vs NumPy | compile s "
        "| first call s |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    labels = {"jax": "jit forward", "numpy": "NumPy peer", "grad": "jit grad"}
    for case in res["cases"]:
        np_med = case.timings["numpy"].median
        for kind in ("jax", "numpy", "grad"):
            t = case.timings[kind]
            speed = {"jax": f"{np_med / t.median:.2f}x", "numpy": "1.00x", "grad": "-"}[kind]
            comp = f"{t.compile_s:.3f}" if t.compile_s is not None else "-"
            first = f"{t.first_call_s:.3f}" if t.first_call_s is not None else "-"
            rows.append(
                f"| `{case.name}` | {labels[kind]} | {_ms(t.median)} | {_ms(t.stats.min)} "
                f"| {_ms(t.stats.max)} | {_rate(n, t.median)} | {speed} | {comp} | {first} |"
            )
    return rows


def summary(res: dict) -> list[str]:
    rows = [
        "| function | max abs diff JAX vs NumPy | grad finite | grad / forward "
        "| jit >= NumPy | grad <= 3x forward |",
        "|---|---:|:---:|---:|:---:|:---:|",
    ]
    for case in res["cases"]:
        fwd = case.timings["jax"].median
        ratio = case.timings["grad"].median / fwd
        fast = fwd <= case.timings["numpy"].median
        rows.append(
            f"| `{case.name}` | {case.max_abs_diff:.2e} | {'yes' if case.grad_finite else 'NO'} "
            f"| {ratio:.2f} | {'met' if fast else 'NOT met'} "
            f"| {'met' if ratio <= TARGET_GRAD_RATIO else 'NOT met'} |"
        )
    return rows


def targets(res: dict) -> list[str]:
    by = {c.name: c for c in res["cases"]}
    ex = by["exact"]
    fast = ex.timings["jax"].median <= ex.timings["numpy"].median
    out = [
        f"- jitted `exact` at least as fast as NumPy: **{'met' if fast else 'NOT met'}** "
        f"({_ms(ex.timings['jax'].median)} ms vs {_ms(ex.timings['numpy'].median)} ms)."
    ]
    for c in res["cases"]:
        ratio = c.timings["grad"].median / c.timings["jax"].median
        ok = ratio <= TARGET_GRAD_RATIO
        out.append(
            f"- `{c.name}` grad within {TARGET_GRAD_RATIO:g}x of forward: "
            f"**{'met' if ok else 'NOT met'}** ({ratio:.2f}x)."
        )
    return out


def section(res: dict, mach: dict, git: dict, date: str) -> str:
    n = res["n"]
    lines = [
        SECTION,
        "",
        "Command: `python benchmarks/bench_fresnel.py"
        + f" --n {n} --runs {res['runs']} --warmup {res['warmup']} --seed {res['seed']}"
        + " --results benchmarks/RESULTS.md`",
        "",
        machine_line(mach),
        f"- Date: {date}.  Contention: {_contention(res)}.",
        git_lines(git),
        f"- N = {n:,} float32 cosines, uniform in [0, 1) with 0 and 1 included; "
        f"`exact(cos, {IOR})`, `schlick(cos, r0={res['r0']:.6f})` (= `r0_from_ior({IOR})`), "
        f"`conductor(cos, {COND_ETA}, {COND_K})`.",
        f"- {res['runs']} timed runs after {res['warmup']} warm-up round(s), interleaved round by "
        "round (JAX forward, NumPy peer, JAX grad), each timed call directly after an untimed "
        "call of the same variant (so a call's asynchronous buffer frees land on itself, as in "
        "a loop, not on the next variant); median, min and max wall time per call "
        "(JAX timed to `block_until_ready`).  Meval/s = N / median.  The NumPy peer is the "
        "plain vectorised float32 formula written in the script, measured in the same run.",
        "- Compile s: `jax.jit(f).lower(x).compile()`; first call s: first call of a fresh "
        "`jax.jit` (trace, compile and one run).  Neither is included in the runs.",
        "- Grad: `jax.jit(jax.grad(lambda c: f(c).sum()))`, i.e. forward and backward pass.",
        "",
        *table(res),
        "",
        *summary(res),
        "",
        "Targets:",
        "",
        *targets(res),
        "",
    ]
    return "\n".join(lines)


def write_section(path: Path, text: str) -> None:
    """Replace the ``SECTION`` of ``path`` by ``text`` (append it if absent)."""
    _write_section(path, SECTION, text)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=10**7, help="number of angles (default 10^7)")
    p.add_argument("--runs", type=int, default=7, help="timed runs per variant (default 7)")
    p.add_argument("--warmup", type=int, default=1, help="untimed warm-up rounds (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--results",
        type=Path,
        default=None,
        help="write/replace the section in this Markdown file (e.g. benchmarks/RESULTS.md)",
    )
    args = p.parse_args(argv)
    if args.n < 2 or args.runs < 1 or args.warmup < 0:
        p.error("need --n >= 2, --runs >= 1, --warmup >= 0")

    mach, git = machine_info(), git_info(CODE)
    date = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    with Contention() as contention:
        res = run_benchmark(args.n, args.runs, args.warmup, args.seed)
    res["contention"] = contention

    print(
        f"{mach['cpu']} | {mach['cores']} cores | jax {mach['jax']} | numpy {mach['numpy']} "
        f"| backend {mach['backend']} | commit {git['commit']} | {date}"
    )
    print(
        f"N = {args.n:,}, {args.runs} runs after {args.warmup} warm-up round(s); "
        f"contention: {_contention(res)}\n"
    )
    print("\n".join(table(res)))
    print()
    print("\n".join(summary(res)))
    print()
    print("\n".join(targets(res)))
    if args.results is not None:
        write_section(args.results, section(res, mach, git, date))
        print(f"\nwrote section {SECTION!r} to {args.results}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
