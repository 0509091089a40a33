"""Helpers shared by the benchmark scripts: machine and git facts, contention, timings, RESULTS.md.

The scripts are run as ``python benchmarks/<script>.py`` (so ``benchmarks/`` is ``sys.path[0]``
and this module imports as ``_common``) or imported as ``benchmarks.<script>``.  Nothing here
imports JAX at module level: the GL benchmark uses these helpers without it.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "RESULTS_HEADER",
    "Contention",
    "Timing",
    "cpu_counters",
    "describe_contention",
    "first_and_runs",
    "format_ms",
    "git_info",
    "git_lines",
    "machine_info",
    "machine_line",
    "other_cpu_share",
    "run_child",
    "timed",
    "write_section",
]

#: The top of a new ``RESULTS.md`` (kept when a section is added or replaced).
RESULTS_HEADER = """# Benchmark results

One section per benchmark.  Each section records the machine (CPU model, core count, library
versions, JAX backend), the date, the git commit measured (``+dirty`` when the working tree had
changes), the median (with min and max) of several runs after warm-up, and the peer it is
compared against, measured in the same run.  Sections are replaced, not appended, when a
benchmark is rerun with ``--results``; see ``benchmarks/README.md`` for how to run each one.
"""


# --------------------------------------------------------------------------------------------
# Timing
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Timing:
    """Seconds of ``runs`` timed calls: median, min, max."""

    median: float
    min: float
    max: float
    runs: int

    @classmethod
    def of(cls, seconds: Sequence[float]) -> Timing:
        return cls(statistics.median(seconds), min(seconds), max(seconds), len(seconds))

    def __str__(self) -> str:
        return (
            f"{self.median * 1e3:8.2f} ms (min {self.min * 1e3:.2f}, max {self.max * 1e3:.2f}, "
            f"{self.runs} runs)"
        )


def timed(fn: Callable[[], object]) -> float:
    """Wall seconds of one call of ``fn`` (``time.perf_counter``)."""
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def run_child(code: str, argv: Sequence[object], env: dict, what: str) -> dict:
    """Run ``code`` (``python -c``) with ``argv`` in a fresh process under ``os.environ``
    updated by ``env``, and return the JSON it printed after ``RESULT ``; ``SystemExit``
    naming ``what`` with the end of its standard error when it printed none."""
    out = subprocess.run(
        [sys.executable, "-c", code, *map(str, argv)],
        env=dict(os.environ, **env),
        capture_output=True,
        text=True,
        check=False,
    )
    lines = [x for x in out.stdout.splitlines() if x.startswith("RESULT ")]
    if not lines:
        raise SystemExit(f"{what}: the child failed\n{out.stderr[-3000:]}")
    return json.loads(lines[0][len("RESULT ") :])


def first_and_runs(fn: Callable[[], object], runs: int) -> tuple[float, Timing]:
    """The first call of ``fn`` (compilation included) and ``runs`` more: ``(first seconds,
    Timing)``.  JAX results are waited for (``block_until_ready`` on every leaf; JAX is
    imported here, not at module level)."""
    import jax

    def call():
        out = fn()
        jax.tree_util.tree_map(
            lambda a: a.block_until_ready() if hasattr(a, "block_until_ready") else a, out
        )

    first = timed(call)
    return first, Timing.of([timed(call) for _ in range(runs)])


def format_ms(s: float) -> str:
    """Seconds as milliseconds: one decimal from 10 ms up, three significant digits below."""
    ms = s * 1e3
    return f"{ms:.1f}" if ms >= 10 else f"{ms:.3g}"


# --------------------------------------------------------------------------------------------
# CPU contention: how much of the machine other processes used during a run
# --------------------------------------------------------------------------------------------


def cpu_counters() -> tuple[int, int, int] | None:
    """(busy jiffies of the machine, all jiffies, jiffies of this process and of its children
    that have ended) from /proc: a benchmark's own subprocesses are its work, not
    contention."""
    try:
        fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
        mine = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, ValueError, IndexError):
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
    total = sum(fields[:8])  # guest time is already counted in user
    # utime + stime (all threads) + cutime + cstime (waited-for children)
    return total - idle, total, sum(int(v) for v in mine[11:15])


def other_cpu_share(before, after) -> float | None:
    """Fraction of the machine's CPU time used by *other* processes between two counters."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    busy, total, mine = (a - b for a, b in zip(after, before, strict=True))
    return max(0.0, (busy - mine) / total)


def describe_contention(
    other: float | None, load_before: float, load_after: float, *, during: str = " during the run"
) -> str:
    """``other processes used X% of the machine's CPU time during the run; 1-minute load ...``"""
    share = "unknown" if other is None else f"{100 * other:.0f}%"
    return (
        f"other processes used {share} of the machine's CPU time{during}; "
        f"1-minute load average {load_before:.2f} before, {load_after:.2f} after"
    )


class Contention:
    """Load average and other processes' CPU share between :meth:`start` and :meth:`stop`.

    Usable as a context manager: ``with Contention() as c: ...`` then ``str(c)``.
    """

    def __init__(self) -> None:
        self.load_before = self.load_after = float("nan")
        self.other_cpu: float | None = None
        self._counters = None

    def start(self) -> Contention:
        self.load_before, self._counters = os.getloadavg()[0], cpu_counters()
        return self

    def stop(self) -> Contention:
        self.load_after = os.getloadavg()[0]
        self.other_cpu = other_cpu_share(self._counters, cpu_counters())
        return self

    def __enter__(self) -> Contention:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def __str__(self) -> str:
        return describe_contention(self.other_cpu, self.load_before, self.load_after)


# --------------------------------------------------------------------------------------------
# Machine and git
# --------------------------------------------------------------------------------------------


def _jaxlib_version() -> str:
    try:
        import jaxlib

        return jaxlib.__version__
    except (ImportError, AttributeError):
        return "unknown"


def cpu_model() -> str:
    """The CPU model name from /proc/cpuinfo (``platform.processor()`` where there is none)."""
    model = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return model


def machine_info() -> dict:
    """CPU, cores, Python / JAX / NumPy versions, JAX backend and device, XLA_FLAGS."""
    import jax
    import numpy as np

    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "usable_cores": usable,
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": getattr(jax.lib, "__version__", None) or _jaxlib_version(),
        "numpy": np.__version__,
        "backend": jax.default_backend(),
        "device": str(jax.devices()[0]),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def machine_line(mach: dict) -> str:
    """The ``- Machine: ...`` line of a RESULTS.md section."""
    return (
        f"- Machine: {mach['cpu']}, {mach['cores']} cores ({mach['usable_cores']} usable); "
        f"Python {mach['python']}, jax {mach['jax']}, jaxlib {mach['jaxlib']}, "
        f"numpy {mach['numpy']}; backend `{mach['backend']}` ({mach['device']}); "
        f"XLA_FLAGS {('`' + mach['xla_flags'] + '`') if mach['xla_flags'] else 'unset'}."
    )


def _git(*args: str) -> str:
    try:
        out = subprocess.run(
            ["git", *args], capture_output=True, text=True, check=True, cwd=Path(__file__).parent
        )
        return out.stdout.rstrip()  # not strip(): ``status --porcelain`` lines start with a space
    except (OSError, subprocess.CalledProcessError):
        return ""


def _blob(root: str, path: str) -> tuple[str, bool, str]:
    """(short id of the working-tree version of ``path``, whether it differs from HEAD, what
    the id is: ``"blob"`` or ``"digest"``).

    For a file, its git blob id; for a folder, a digest of the blob ids of the files git sees
    there (tracked and untracked, not ignored), so a change to any of them changes the id.
    """
    if not root:
        return "", False, "blob"
    full = Path(root) / path
    if full.is_file():
        blob = _git("-C", root, "hash-object", path)
        head = _git("-C", root, "rev-parse", f"HEAD:{path}")
        return blob[:10], bool(blob and head and blob != head), "blob"
    listed = _git("-C", root, "ls-files", "--cached", "--others", "--exclude-standard", path)
    files = sorted(set(listed.splitlines()))
    files = [f for f in files if (Path(root) / f).is_file()]
    blobs = _git("-C", root, "hash-object", *files) if files else ""
    digest = hashlib.sha1(("\n".join(files) + "\n" + blobs).encode()).hexdigest()[:10]
    changed = bool(_git("-C", root, "status", "--porcelain", "--", path))
    return digest, changed, "digest"


def git_info(*code: str) -> dict:
    """The commit (``+dirty`` when the working tree has changes), the changed paths, and for
    each path in ``code`` (files or folders under test, relative to the repository root) the id
    of the version measured, whether it differs from HEAD and what the id is (``"blob"`` for a
    file, ``"digest"`` for a folder): ``code[path] = (id, changed, what)``.
    """
    commit = _git("rev-parse", "--short", "HEAD") or "unknown"
    status = _git("status", "--porcelain")
    dirty = [line[3:] for line in status.splitlines() if line.strip()]
    # Which version of the code under test was measured, even when the tree is dirty.
    root = _git("rev-parse", "--show-toplevel")
    return {
        "commit": commit + ("+dirty" if dirty else ""),
        "dirty": dirty,
        "code": {path: _blob(root, path) for path in code},
    }


def git_lines(git: dict) -> str:
    """The ``- Commit: ...`` line of a RESULTS.md section (uncommitted paths, code ids)."""
    dirty = ""
    if git["dirty"]:
        shown = ", ".join(f"`{p}`" for p in git["dirty"][:8])
        more = f" and {len(git['dirty']) - 8} more" if len(git["dirty"]) > 8 else ""
        dirty = f" (uncommitted: {shown}{more})"
    code = "; ".join(
        f"`{path}` {what} `{blob}` ({'modified since HEAD' if changed else 'as committed'})"
        for path, (blob, changed, what) in git["code"].items()
    )
    return f"- Commit: `{git['commit']}`{dirty}" + (f"; {code}." if code else ".")


# --------------------------------------------------------------------------------------------
# RESULTS.md
# --------------------------------------------------------------------------------------------


def write_section(path: Path, heading: str, text: str, header: str = RESULTS_HEADER) -> None:
    """Replace the section ``heading`` (a ``## ...`` line) of ``path`` by ``text``.

    The section runs from its heading to the next ``## `` heading or the end of the file.  It
    is appended when absent; a missing file starts with ``header``.
    """
    old = path.read_text() if path.exists() else header
    lines = old.splitlines()
    start = next((i for i, line in enumerate(lines) if line.strip() == heading), None)
    if start is None:
        new = old.rstrip("\n") + "\n\n" + text.rstrip("\n") + "\n"
    else:
        end = next(
            (i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines)
        )
        before = "\n".join(lines[:start]).rstrip("\n")
        after = "\n".join(lines[end:]).strip("\n")
        new = before + "\n\n" + text.rstrip("\n") + "\n" + ("\n" + after + "\n" if after else "")
    path.write_text(new)
