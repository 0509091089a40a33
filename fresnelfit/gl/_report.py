"""The cross-check's report (:mod:`fresnelfit.gl.crosscheck`): :class:`Check` (one comparison),
:class:`Report` (all of them, as a Markdown table) and the files written for failed checks."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np

from .. import io
from .._files import atomic_path, transaction
from ._tolerances import TOLERANCES, describe, tolerance_set

__all__ = ["Check", "Report", "write_failures"]


@dataclasses.dataclass(frozen=True)
class Check:
    """One comparison: ``quantity``, the largest ``|GL - JAX|`` (``max_abs_error``), the
    ``psnr`` in dB (inf when identical), the ``statistic`` the ``tolerance`` bounds and its
    ``value``, and whether it ``passed``; ``gl_path`` and ``jax`` name what was compared."""

    quantity: str
    gl_path: str
    jax: str
    max_abs_error: float
    psnr: float
    statistic: str
    value: float
    tolerance: float

    @property
    def passed(self) -> bool:
        return bool(self.value <= self.tolerance)


@dataclasses.dataclass
class Report:
    """The checks of one :func:`run`, the GL driver they ran on (``gl``), the files written
    for failures (``written``) and the tolerance set applied (``tolerances``: a key of
    :data:`TOLERANCES`; by default the one :func:`tolerance_set` picks for ``gl``)."""

    checks: list[Check]
    gl: dict
    written: list[Path] = dataclasses.field(default_factory=list)
    tolerances: str | None = None

    def __post_init__(self):
        if self.tolerances is None:
            self.tolerances = tolerance_set(self.gl)
        elif self.tolerances not in TOLERANCES:
            raise ValueError(
                f"tolerances must be one of {sorted(TOLERANCES)} or None; got {self.tolerances!r}"
            )

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    @property
    def failures(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]

    def to_markdown(self) -> str:
        """The table: quantity, GL path, max abs error, PSNR, statistic <= tolerance, result."""
        lines = [
            f"GL: {self.gl.get('renderer')} ({self.gl.get('version')})",
            f"tolerances: {self.tolerances} ({describe(self.tolerances)})",
            "",
            "| quantity | GL path | max abs error | PSNR (dB) | statistic | value | tolerance "
            "| result |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for c in self.checks:
            psnr = "inf" if math.isinf(c.psnr) else f"{c.psnr:.1f}"
            lines.append(
                f"| {c.quantity} | {c.gl_path} | {c.max_abs_error:.3g} | {psnr} | {c.statistic} "
                f"| {c.value:.3g} | {c.tolerance:.3g} | {'pass' if c.passed else 'FAIL'} |"
            )
        n = len(self.checks)
        lines += ["", f"{n - len(self.failures)} of {n} checks passed"]
        return "\n".join(lines)


def write_failures(failed: dict[str, tuple[np.ndarray, np.ndarray]], out: Path) -> list[Path]:
    """Write each failed check's ``(gl, jax)`` arrays (``failed``, by quantity) into ``out``: an
    ``.npz`` of both, and for images PNGs of GL, JAX and their difference (scaled by the JAX
    image's peak), all or nothing (one transaction).  Returns the paths written."""
    written = []
    out.mkdir(parents=True, exist_ok=True)
    with transaction():
        for quantity, (gl, ref) in failed.items():
            stem = re.sub(r"[^A-Za-z0-9]+", "_", quantity).strip("_")
            path = out / f"{stem}.npz"
            with atomic_path(path) as tmp:
                with open(tmp, "wb") as fh:
                    np.savez(fh, gl=gl, jax=ref)
            written.append(path)
            if gl.ndim in (2, 3) and min(gl.shape[:2]) > 1:
                peak = float(np.max(np.abs(ref))) or 1.0
                for name, image in (("gl", gl), ("jax", ref), ("diff", np.abs(gl - ref))):
                    img = image / peak
                    if img.ndim == 3 and img.shape[-1] == 2:
                        img = img[..., 0]
                    written.append(io.write_png(out / f"{stem}_{name}.png", img, gamma=1.0))
    return written
