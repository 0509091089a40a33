"""``fresnelfit crosscheck``: every JAX result with an OpenGL counterpart compared against it
(:func:`fresnelfit.gl.crosscheck.run`), printed as a table."""

from __future__ import annotations

import sys
from pathlib import Path


def _run_crosscheck(args) -> int:
    from tqdm import tqdm

    from ._common import _check_out_folder

    out: Path | None = args.out
    if out is not None:
        _check_out_folder(out)  # before GL is even loaded
    from ..gl import crosscheck

    with tqdm(total=5, desc="fresnelfit crosscheck", unit="group", file=sys.stderr) as bar:
        started = []

        def progress(name: str) -> None:
            if started:
                bar.update()
            started.append(name)
            bar.set_postfix_str(name)

        report = crosscheck.run(out=out, progress=progress)
        bar.update()
    print(report.to_markdown())
    if report.passed:
        return 0
    where = f"; images and arrays in {out.resolve()}" if report.written else ""
    print(
        f"fresnelfit: crosscheck: {len(report.failures)} of {len(report.checks)} checks "
        f"failed{where}",
        file=sys.stderr,
    )
    return 1
