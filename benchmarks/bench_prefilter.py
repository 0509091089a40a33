"""Prefiltering (issue 4): the fast Phong method, cmft's 8-level chain, SH irradiance, accuracy.

Every case runs in its own fresh Python process (this script with ``--case``), so its first call
honestly includes everything a user's first call pays for (building the texel lists, the plan,
and the jit compilation; a persistent compilation cache would hide the compile, so the child
reports whether one is set), and its peak memory (``ru_maxrss`` of the child, MiB) is its own.
The maps are cubes of random float32 RGB texels, ``np.random.default_rng(0).random((6, N, N,
3), dtype=np.float32)`` wrapped as ``envmap.CubeMap``.  Measured:

* ``prefilter.phong(m, 64.0)`` (``method="auto"``: the fast method) on 6 x 128^2; target under
  2 s (issue 4);
* ``prefilter.chain(m, levels=8, gloss_scale=10, gloss_bias=1)`` (cmft's ladder: level ``l`` at
  ``N / 2^l`` with exponent ``2^(10 (1 - l/7) + 1)``) on 6 x 128^2 and 6 x 256^2, against
  cmft's 0.53 s and 7.9 s quoted in issue 4 (not measured here);
* brute force, ``prefilter.phong(m, 64.0, method="brute")``, on 6 x 32^2 and 6 x 64^2, and its
  cost at 128^2 extrapolated by the measured growth from 32^2 to 64^2 (it is O(texels^2), so
  16x per doubling in theory), for the speed-up of the fast method at 128^2;
* SH irradiance, ``jax.jit(lambda m: sh.irradiance_coefficients(sh.project(m, 2)))``, of a
  6 x 256^2 cube (cmft: 0.24 s, issue 4) and of a 1024 x 512 lat-long map (target 0.1 s);
* work counts: the fast method's plans (``prefilter._phong_plan``): target-source pairs
  evaluated (padding included) and the pairs a per-target cap alone would need, as fractions of
  brute force's, for s = 64 and for each chain level at 128^2;
* accuracy beside speed: on the bundled probe ``fresnelfit/data/courtyard.exr`` resampled to a
  6 x 32^2 cube, ``phong(m, s, method="fast")`` against ``method="brute"`` for s = 1, 64, 2048,
  10^4: the largest relative error where brute force exceeds 1% of the map's mean (bound 1e-3)
  and the largest absolute error over the mean elsewhere (bound 1e-5); the mean is the
  solid-angle-weighted mean of |L| per channel.

Each timing is a first call (from a fresh process: planning + compilation + one run) and the
median, min and max of ``--runs`` steady calls after it (fewer for the slow 256^2 chain and the
64^2 brute force), each blocked until its result is ready.  ``--quick`` shrinks everything for
debugging (fast phong at 64^2, chains at 32^2 and 64^2, brute force at 16^2 and 32^2, the SH
cube at 64^2, one run); the targets apply only to the full sizes.

    python benchmarks/bench_prefilter.py --quick                  # a minute or so: debugging
    python benchmarks/bench_prefilter.py                          # full sizes, print the section
    python benchmarks/bench_prefilter.py --runs 5 --results benchmarks/RESULTS.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import resource
import subprocess
import sys
from pathlib import Path

if __package__:  # imported as benchmarks.bench_prefilter
    from ._common import (
        Contention,
        Timing,
        cpu_counters,
        git_info,
        git_lines,
        machine_info,
        machine_line,
        other_cpu_share,
        timed,
        write_section,
    )
else:  # run as ``python benchmarks/bench_prefilter.py``: benchmarks/ is sys.path[0]
    from _common import (
        Contention,
        Timing,
        cpu_counters,
        git_info,
        git_lines,
        machine_info,
        machine_line,
        other_cpu_share,
        timed,
        write_section,
    )

SECTION = "## Prefiltering (issue 4)"
OLD_SECTIONS = ("## Prefiltering baseline (issue 4, exact methods)",)  # replaced by SECTION
CODE = ("fresnelfit/prefilter", "fresnelfit/sh.py")
PROBE = Path(__file__).resolve().parent.parent / "fresnelfit" / "data" / "courtyard.exr"

EXPONENT = 64.0
CHAIN = {"levels": 8, "gloss_scale": 10.0, "gloss_bias": 1.0}
ACCURACY_EXPONENTS = (1.0, 64.0, 2048.0, 1e4)
ACCURACY_N = 32
BOUND_REL, BOUND_ABS = 1e-3, 1e-5
LATLONG = (512, 1024)  # H x W

#: Targets (issue 4) and cmft's figures quoted there, by (case, N).
TARGET_FAST_S = 2.0
CMFT_CHAIN_S = {128: 0.53, 256: 7.9}
CMFT_SH_CUBE_S = {256: 0.24}
TARGET_SH_LATLONG_S = 0.1

#: Face sizes: (fast phong, chains, brute force pair, SH cube).
FULL = {"fast": 128, "chain": (128, 256), "brute": (32, 64), "sh_cube": 256}
QUICK = {"fast": 64, "chain": (32, 64), "brute": (16, 32), "sh_cube": 64}


# --------------------------------------------------------------------------------------------
# The child: one case in a fresh process
# --------------------------------------------------------------------------------------------


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB


def _cube(n: int):
    import numpy as np

    from fresnelfit import envmap as E

    return E.CubeMap(np.random.default_rng(0).random((6, n, n, 3), dtype=np.float32))


def _plan_stats(m, dst_shape, exponent: float) -> dict:
    from fresnelfit import prefilter as P

    plan = P._phong_plan(type(m), tuple(m.resolution), tuple(dst_shape), float(exponent))
    return {
        "exponent": float(exponent),
        "src": list(m.resolution),
        "dst": list(dst_shape),
        "pairs": int(plan.pairs),
        "pairs_brute": int(plan.pairs_brute),
        "exact_pairs": int(plan.exact_pairs),
    }


def _time(call, runs: int) -> dict:
    rss_before = _peak_rss_mib()
    first = timed(call)
    times = [timed(call) for _ in range(runs)]
    return {"first": first, "times": times, "rss_before": rss_before}


def _case_fast(n: int, runs: int) -> dict:
    import jax

    from fresnelfit import prefilter as P

    m = _cube(n)
    jax.block_until_ready(m.levels[0])
    out = _time(lambda: jax.block_until_ready(P.phong(m, EXPONENT).levels[0]), runs)
    out["plans"] = [_plan_stats(m, m.resolution, EXPONENT)]
    return out


def _case_chain(n: int, runs: int) -> dict:
    import jax

    from fresnelfit import prefilter as P

    m = _cube(n)
    jax.block_until_ready(m.levels[0])
    chains = []

    def call():
        c = P.chain(m, **CHAIN)
        jax.block_until_ready([level.levels[0] for level in c.maps])
        chains[:] = [c]

    out = _time(call, runs)
    c = chains[0]
    out["levels"] = len(c.maps)
    out["plans"] = [
        _plan_stats(m, lm.resolution, e) for lm, e in zip(c.maps, c.exponents, strict=True)
    ]
    return out


def _case_brute(n: int, runs: int) -> dict:
    import jax

    from fresnelfit import prefilter as P

    m = _cube(n)
    jax.block_until_ready(m.levels[0])
    return _time(
        lambda: jax.block_until_ready(P.phong(m, EXPONENT, method="brute").levels[0]), runs
    )


def _sh_fn():
    import jax

    from fresnelfit import sh

    return jax.jit(lambda m: sh.irradiance_coefficients(sh.project(m, 2)))


def _case_sh_cube(n: int, runs: int) -> dict:
    import jax

    m, fn = _cube(n), _sh_fn()
    jax.block_until_ready(m.levels[0])
    return _time(lambda: jax.block_until_ready(fn(m)), runs)


def _case_sh_latlong(n: int, runs: int) -> dict:
    import jax
    import numpy as np

    from fresnelfit import envmap as E

    m = E.LatLong(np.random.default_rng(0).random((*LATLONG, 3), dtype=np.float32))
    fn = _sh_fn()
    jax.block_until_ready(m.levels[0])
    return _time(lambda: jax.block_until_ready(fn(m)), runs)


def _case_accuracy(n: int, runs: int) -> dict:
    import warnings

    import numpy as np

    from fresnelfit import envmap as E
    from fresnelfit import io
    from fresnelfit import prefilter as P

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", io.NegativeRadianceWarning)  # the probe's few DWAB -1e-4s
        probe = io.read_envmap(PROBE)
    same = probe.kind == "cube" and probe.resolution == (n, n)
    m = probe if same else E.resample(probe, "cube", n)
    omega = np.asarray(m.solid_angles(), np.float64)
    radiance = np.asarray(m.levels[0], np.float64)
    mean = np.einsum("lhw,lhwc->c", omega, np.abs(radiance)) / omega.sum()  # per channel
    rows = []
    for s in ACCURACY_EXPONENTS:
        fast = np.asarray(P.phong(m, s, method="fast").levels[0], np.float64)
        brute = np.asarray(P.phong(m, s, method="brute").levels[0], np.float64)
        err = np.abs(fast - brute)
        big = brute > 0.01 * mean
        rel, small = err[big] / brute[big], (err / mean)[~big]
        rows.append(
            {
                "s": s,
                "rel": float(rel.max()) if rel.size else None,
                "n_big": int(big.sum()),
                "abs": float(small.max()) if small.size else None,
                "n_small": int((~big).sum()),
            }
        )
    return {
        "probe": f"{PROBE.name}: {probe.kind} {probe.resolution[0]} x {probe.resolution[1]}",
        "n": n,
        "mean": [float(v) for v in mean],
        "rows": rows,
    }


CASES = {
    "fast": _case_fast,
    "chain": _case_chain,
    "brute": _case_brute,
    "sh_cube": _case_sh_cube,
    "sh_latlong": _case_sh_latlong,
    "accuracy": _case_accuracy,
}
RESULT_TAG = "BENCH_PREFILTER_RESULT "


def run_case_here(case: str, n: int, runs: int) -> None:
    """Run one case in this process and print its result as one tagged JSON line."""
    import jax

    out = CASES[case](n, runs)
    out["peak_rss"] = _peak_rss_mib()
    out["compilation_cache"] = jax.config.jax_compilation_cache_dir
    print(RESULT_TAG + json.dumps(out), flush=True)


# --------------------------------------------------------------------------------------------
# The parent: run the cases, report
# --------------------------------------------------------------------------------------------


class ChildContention(Contention):
    """:class:`Contention` that counts this process's (waited-for) children as its own, so the
    cases' subprocesses are not reported as other processes."""

    @staticmethod
    def _with_children():
        c = cpu_counters()
        if c is None:
            return None
        ch = resource.getrusage(resource.RUSAGE_CHILDREN)
        jiffies = round((ch.ru_utime + ch.ru_stime) * os.sysconf("SC_CLK_TCK"))
        return c[0], c[1], c[2] + jiffies

    def start(self) -> ChildContention:
        super().start()
        self._counters_before = self._with_children()
        return self

    def stop(self) -> ChildContention:
        super().stop()
        self.other_cpu = other_cpu_share(self._counters_before, self._with_children())
        return self


def run_case(case: str, n: int, runs: int, timeout: float) -> dict:
    """``case`` in a fresh ``python`` process; its result, or ``{"error": ...}``."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--case", case, "--n", str(n)]
    cmd += ["--runs", str(runs)]
    print(f"  {case} N={n} runs={runs} ...", file=sys.stderr, flush=True)
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:g} s"}
    for line in reversed(p.stdout.splitlines()):
        if line.startswith(RESULT_TAG):
            return json.loads(line[len(RESULT_TAG) :])
    tail = (p.stderr.strip().splitlines() or ["no output"])[-1]
    return {"error": f"exit status {p.returncode}: {tail}"}


def run_benchmark(sizes: dict, runs: int, timeout: float) -> dict:
    few = min(runs, max(2, runs // 2))  # for the slow cases
    res = {"fast": run_case("fast", sizes["fast"], runs, timeout)}
    n_small, n_big = sizes["chain"]
    res["chain"] = {
        n_small: run_case("chain", n_small, runs, timeout),
        n_big: run_case("chain", n_big, few, timeout),
    }
    b1, b2 = sizes["brute"]
    res["brute"] = {
        b1: run_case("brute", b1, runs, timeout),
        b2: run_case("brute", b2, few, timeout),
    }
    res["sh_cube"] = run_case("sh_cube", sizes["sh_cube"], runs, timeout)
    res["sh_latlong"] = run_case("sh_latlong", LATLONG[1], runs, timeout)
    res["accuracy"] = run_case("accuracy", ACCURACY_N, 1, timeout)
    return res


def _s(x: float) -> str:
    return f"{x:.3g}"


def _ok(flag: bool) -> str:
    return "met" if flag else "NOT met"


def _median(r: dict) -> float | None:
    return None if "error" in r else Timing.of(r["times"]).median


def _cube_name(n: int) -> str:
    return f"cube 6 x {n}^2"


def timing_table(res: dict, sizes: dict, quick: bool) -> list[str]:
    rows = [
        "| what | median s | min s | max s | first call s | peak RSS MiB | target / peer | met? |",
        "|---|---:|---:|---:|---:|---:|---|---|",
    ]

    def row(name, r, target=None, peer=False, sized=True):
        # sized: the target is for the full size (not checked in quick mode)
        if "error" in r:
            rows.append(f"| {name} | failed: {r['error']} | | | | | | |")
            return
        t = Timing.of(r["times"])
        if target is None:
            tgt, met = "-", "-"
        elif quick and sized:
            tgt, met = target[1], "n/a (quick)"
        else:
            limit, label = target
            ratio = f" ({t.median / limit:.2f}x {'cmft' if peer else 'target'})"
            tgt, met = label, _ok(t.median < limit) + ratio
        rows.append(
            f"| {name} | {_s(t.median)} | {_s(t.min)} | {_s(t.max)} | {_s(r['first'])} "
            f"| {r['peak_rss']:.0f} | {tgt} | {met} |"
        )

    n = sizes["fast"]
    row(
        f"`phong(m, 64)` fast, {_cube_name(n)}",
        res["fast"],
        (TARGET_FAST_S, f"< {TARGET_FAST_S:g} s at {FULL['fast']}^2 (issue 4)"),
    )
    for full_n, (cn, r) in zip(FULL["chain"], res["chain"].items(), strict=True):
        levels = r.get("levels", "?")
        cmft = CMFT_CHAIN_S[full_n]
        row(
            f"`chain(m, levels=8, gloss_scale=10, gloss_bias=1)` ({levels} levels), "
            f"{_cube_name(cn)}",
            r,
            (cmft, f"cmft {cmft:g} s at {full_n}^2"),
            peer=True,
        )
    for bn, r in res["brute"].items():
        row(f'`phong(m, 64, method="brute")`, {_cube_name(bn)}', r)
    ext = extrapolation(res, sizes)
    if ext:
        rows.append(
            f"| brute force extrapolated to {_cube_name(n)} (x{ext['growth']:.1f} per doubling) "
            f"| ~{_s(ext['predicted'])} | | | | | - | - |"
        )
    cube_n = sizes["sh_cube"]
    cmft = CMFT_SH_CUBE_S[FULL["sh_cube"]]
    row(
        f"SH irradiance (9 coeff.), jit, {_cube_name(cube_n)}",
        res["sh_cube"],
        (cmft, f"cmft {cmft:g} s at {FULL['sh_cube']}^2"),
        peer=True,
    )
    row(  # the same size in both modes: its target always applies
        f"SH irradiance (9 coeff.), jit, lat-long {LATLONG[1]} x {LATLONG[0]}",
        res["sh_latlong"],
        (TARGET_SH_LATLONG_S, f"< {TARGET_SH_LATLONG_S:g} s (issue 4)"),
        sized=False,
    )
    return rows


def extrapolation(res: dict, sizes: dict) -> dict | None:
    (b1, r1), (b2, r2) = res["brute"].items()
    m1, m2 = _median(r1), _median(r2)
    if m1 is None or m2 is None:
        return None
    growth = m2 / m1
    steps = math.log2(sizes["fast"] / b2)  # doublings from the larger brute size
    predicted = m2 * growth**steps
    fast = _median(res["fast"])
    return {
        "b1": b1,
        "b2": b2,
        "growth": growth,
        "predicted": predicted,
        "speedup": predicted / fast if fast else None,
    }


def work_table(res: dict, sizes: dict) -> list[str]:
    n = sizes["fast"]
    rows = [
        "| plan | exponent s | source | target | pairs evaluated | fraction of brute force "
        "| per-target cap alone |",
        "|---|---:|---|---|---:|---:|---:|",
    ]
    plans = []
    if "plans" in res["fast"]:
        plans += [("`phong(m, 64)`", p) for p in res["fast"]["plans"]]
    chain = res["chain"].get(n, {})
    levels = chain.get("plans", [])
    plans += [(f"chain level {lv}", p) for lv, p in enumerate(levels)]
    if levels:
        total = {k: sum(p[k] for p in levels) for k in ("pairs", "pairs_brute", "exact_pairs")}
        dst = f"{len(levels)} levels"
        plans.append(("chain, all levels", {**total, "exponent": None, "src": None, "dst": dst}))
    for name, p in plans:
        frac = p["pairs"] / max(1, p["pairs_brute"])
        exact = p["exact_pairs"] / max(1, p["pairs_brute"])
        src, dst = (
            x if x is None or isinstance(x, str) else f"6 x {x[0]}x{x[1]}"
            for x in (p["src"], p["dst"])
        )
        s = "-" if p["exponent"] is None else f"{p['exponent']:.4g}"
        rows.append(
            f"| {name} | {s} | {src or '-'} | {dst} | {p['pairs']:,} "
            f"| {100 * frac:.2f}% | {100 * exact:.2f}% |"
        )
    if not plans:
        rows.append("| (no plan statistics: the fast cases failed) | | | | | | |")
    return rows


def accuracy_table(acc: dict) -> list[str]:
    if "error" in acc:
        return [f"Accuracy check failed: {acc['error']}."]
    rows = [
        f"| s | max rel. error where brute > 1% of mean (bound {BOUND_REL:g}) | values "
        f"| max abs. error / mean elsewhere (bound {BOUND_ABS:g}) | values | met? |",
        "|---:|---:|---:|---:|---:|---|",
    ]
    for r in acc["rows"]:
        rel = "-" if r["rel"] is None else f"{r['rel']:.2e}"
        ab = "-" if r["abs"] is None else f"{r['abs']:.2e}"
        ok = (r["rel"] is None or r["rel"] <= BOUND_REL) and (
            r["abs"] is None or r["abs"] <= BOUND_ABS
        )
        rows.append(
            f"| {r['s']:g} | {rel} | {r['n_big']:,} | {ab} | {r['n_small']:,} | {_ok(ok)} |"
        )
    return rows


def notes(res: dict, sizes: dict, runs: int, quick: bool) -> list[str]:
    n = sizes["fast"]
    out = []
    fast = res["fast"]
    if "error" not in fast and not quick:
        first = fast["first"]
        out.append(
            f"- Fast `phong` at 128^2 under {TARGET_FAST_S:g} s: "
            f"**{_ok(_median(fast) < TARGET_FAST_S)}** steady state ({_s(_median(fast))} s); "
            f"first call including planning and compilation {_s(first)} s "
            f"({_ok(first < TARGET_FAST_S)} if the first call is counted)."
        )
    ext = extrapolation(res, sizes)
    if ext:
        speed = f"{ext['speedup']:.0f}x" if ext["speedup"] else "unknown"
        out.append(
            f"- Brute force grows {ext['growth']:.1f}x from {ext['b1']}^2 to {ext['b2']}^2 faces "
            f"(16x expected for O(texels^2)); extrapolated to {n}^2: about "
            f"{_s(ext['predicted'])} s, so the fast method is about **{speed}** faster there "
            "(steady medians)."
        )
    for cn, r in res["chain"].items():
        if "error" not in r and not quick and cn in CMFT_CHAIN_S:
            out.append(
                f"- 8-level chain at {cn}^2: {_s(_median(r))} s steady, {_s(r['first'])} s first "
                f"call, against cmft's {CMFT_CHAIN_S[cn]:g} s."
            )
    cases = [res["fast"], *res["chain"].values(), *res["brute"].values()]
    cases += [res["sh_cube"], res["sh_latlong"]]
    base = [r["rss_before"] for r in cases if "rss_before" in r]
    caches = {r.get("compilation_cache") for r in cases if "error" not in r}
    cache = ", ".join(f"`{c}`" for c in caches if c) or "off"
    if base:
        out.append(
            f"- Peak RSS is each child's `ru_maxrss`; before its first call (imports and input "
            f"data only) it was {min(base):.0f} to {max(base):.0f} MiB."
        )
    out.append(
        f"- Each case ran in a fresh process (persistent compilation cache {cache}): first call "
        "= planning + jit compilation + one run; then "
        f"{runs} steady call(s) ({min(runs, max(2, runs // 2))} for the {sizes['chain'][1]}^2 "
        f"chain and the {sizes['brute'][1]}^2 brute force), median / min / max.  cmft's times "
        "are the ones quoted in issue 4, not measured in this run."
    )
    return out


def section(res, sizes, runs, quick, mach, git, date, contention, command) -> str:
    acc = res["accuracy"]
    acc_head = (
        f"Accuracy on the bundled probe ({acc['probe']}, resampled to a 6 x {acc['n']}^2 cube; "
        "solid-angle-weighted mean |L| per channel "
        + ", ".join(f"{v:.3g}" for v in acc["mean"])
        + "): fast vs brute force (both float32), per texel and channel:"
        if "error" not in acc
        else "Accuracy on the bundled probe:"
    )
    lines = [
        SECTION,
        "",
        f"Command: `{command}`" + ("  (**quick mode: reduced sizes**)" if quick else ""),
        "",
        machine_line(mach),
        f"- Date: {date}.  Contention: {contention}.",
        git_lines(git),
        "- Inputs: `CubeMap(np.random.default_rng(0).random((6, N, N, 3), dtype=np.float32))`; "
        f"lat-long: the same generator, {LATLONG[0]} x {LATLONG[1]} x 3.",
        "",
        *timing_table(res, sizes, quick),
        "",
        *notes(res, sizes, runs, quick),
        "",
        f"Work of the fast method at {sizes['fast']}^2 (target-source pairs, padding included; "
        "'per-target cap alone': the pairs an exact per-target cap would need, as fractions of "
        "brute force's sources x targets; padding (a level smaller than one target tile, 16^2 "
        "or 8^2 texels, still costs a whole tile) can make the evaluated pairs exceed them):",
        "",
        *work_table(res, sizes),
        "",
        acc_head,
        "",
        *accuracy_table(acc),
        "",
    ]
    return "\n".join(lines)


def _write(path: Path, text: str) -> None:
    """Write ``SECTION``, in place of an old heading of it where there is one."""
    old = path.read_text() if path.exists() else ""
    headings = {line.strip() for line in old.splitlines()}
    stale = [h for h in OLD_SECTIONS if h in headings]
    if stale and SECTION not in headings:
        write_section(path, stale.pop(0), text)  # keeps the section's place in the file
    else:
        write_section(path, SECTION, text)
    for heading in stale:  # drop any old section left
        lines = path.read_text().splitlines()
        i = next(k for k, line in enumerate(lines) if line.strip() == heading)
        j = next((k for k in range(i + 1, len(lines)) if lines[k].startswith("## ")), len(lines))
        keep = "\n".join(lines[:i]).rstrip("\n") + "\n"
        rest = "\n".join(lines[j:]).strip("\n")
        path.write_text(keep + ("\n" + rest + "\n" if rest else ""))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=None, help="steady calls per case (default 5)")
    p.add_argument("--quick", action="store_true", help="small sizes and 1 run, for debugging")
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds per case (1800)")
    p.add_argument(
        "--results",
        type=Path,
        default=None,
        help=f"write/replace the section {SECTION!r} in this Markdown file",
    )
    p.add_argument("--case", choices=sorted(CASES), help=argparse.SUPPRESS)  # child mode
    p.add_argument("--n", type=int, default=0, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    runs = args.runs if args.runs is not None else (1 if args.quick else 5)
    if runs < 1:
        p.error("--runs must be >= 1")
    if args.case:
        run_case_here(args.case, args.n, runs)
        return 0

    sizes = QUICK if args.quick else FULL
    mach, git = machine_info(), git_info(*CODE)
    date = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    with ChildContention() as contention:
        res = run_benchmark(sizes, runs, args.timeout)
    command = "python benchmarks/bench_prefilter.py" + (" --quick" if args.quick else "")
    command += f" --runs {runs}" + (f" --results {args.results}" if args.results else "")
    text = section(res, sizes, runs, args.quick, mach, git, date, contention, command)
    print(text)
    if args.results is not None:
        _write(args.results, text)
        print(f"wrote section {SECTION!r} to {args.results}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
