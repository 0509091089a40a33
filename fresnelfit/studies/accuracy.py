r"""Accuracy study: Schlick's approximation and its improvements against exact Fresnel.

For each configuration (an IOR and the side the light comes from, or a complex IOR for
conductors) and each approximate model the study reports, from dense sampling of the angle of
incidence theta in [0, 90] degrees:

* the largest over-estimate ``max(F_model - F_exact)`` and the largest under-estimate
  ``min(F_model - F_exact)`` (signed, so negative), each with the angle where it occurs;
* the largest relative error ``|F_model - F_exact| / F_exact`` for ``theta <= relative_cut_deg``
  (85 degrees by default: near grazing every model tends to 1 and the relative error says nothing
  new), with its angle;
* the mean absolute error weighted by ``cos(theta)`` over the hemisphere,
  ``int |e| cos dw / int cos dw = 2 int_0^1 |e(mu)| mu dmu``;
* the hemispherical (directional-hemispherical, cosine-weighted) albedo of the model and of exact
  Fresnel, ``2 int_0^1 F(mu) mu dmu`` (the fraction of uniform incident radiance reflected).

Integrals use composite Simpson quadrature in theta on ``n_samples`` points per smooth piece; the
critical angle, where exact Fresnel has a square-root kink, is a break point, so the quadrature
converges at least as fast as ``h^1.5`` there and as ``h^4`` elsewhere.  Everything is computed in
float64 (inside ``jax.enable_x64``), with fresnelfit's own Fresnel functions.

The two sides of a dielectric interface of IOR ``n`` are ``"outside"`` (light arrives from air:
``ior = n``, ``ior_outside = 1``) and ``"inside"`` (light arrives from within the medium:
``ior = 1``, ``ior_outside = n``, with total internal reflection beyond the critical angle).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import numpy as np

from .. import fresnel
from .._validate import check_memory

__all__ = [
    "DIELECTRIC_MODELS",
    "SIDES",
    "AccuracyStudy",
    "ModelError",
    "conductor_accuracy",
    "fresnel_accuracy",
    "plot",
    "simpson",
]

SIDES = ("outside", "inside")

#: Approximate dielectric models compared with :func:`fresnelfit.fresnel.exact`.
DIELECTRIC_MODELS: dict[str, Callable] = {
    "schlick": lambda cos, ior, ior_out: fresnel.schlick(cos, fresnel.r0_from_ior(ior, ior_out)),
    "schlick_ior": fresnel.schlick_ior,
}


@dataclasses.dataclass(frozen=True)
class ModelError:
    """Error statistics of one approximate model in one configuration (angles in degrees)."""

    config: str  # e.g. "n=1.5 outside" or "n=0.2 k=3"
    model: str
    max_over: float
    max_over_deg: float
    max_under: float
    max_under_deg: float
    max_rel: float
    max_rel_deg: float
    mae_cos: float
    albedo: float
    albedo_exact: float


_COLUMNS = [f.name for f in dataclasses.fields(ModelError)]


@dataclasses.dataclass(frozen=True)
class AccuracyStudy:
    """The result of :func:`fresnel_accuracy` or :func:`conductor_accuracy`."""

    rows: tuple[ModelError, ...]
    n_samples: int
    relative_cut_deg: float
    kind: str  # "dielectric" or "conductor"
    configs: tuple[dict, ...]  # the inputs of each configuration, for plots and reproduction

    def to_markdown(self) -> str:
        head = (
            "| configuration | model | largest over-estimate (θ) | largest under-estimate (θ) "
            f"| largest relative error, θ ≤ {self.relative_cut_deg:g}° (θ) "
            "| cos-weighted mean abs. error | albedo (model) | albedo (exact) |"
        )
        lines = [head, "|" + "---|" * 8]
        for r in self.rows:
            lines.append(
                f"| {r.config} | {r.model} | {r.max_over:+.5f} ({r.max_over_deg:.2f}°) "
                f"| {r.max_under:+.5f} ({r.max_under_deg:.2f}°) "
                f"| {100 * r.max_rel:.2f}% ({r.max_rel_deg:.2f}°) | {r.mae_cos:.2e} "
                f"| {r.albedo:.5f} | {r.albedo_exact:.5f} |"
            )
        lines.append("")
        lines.append(
            f"Dense sampling: {self.n_samples} angles per smooth piece, composite Simpson "
            "quadrature; float64."
        )
        return "\n".join(lines) + "\n"

    def to_csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(_COLUMNS)
        for r in self.rows:
            w.writerow(
                [
                    getattr(r, c) if isinstance(getattr(r, c), str) else repr(getattr(r, c))
                    for c in _COLUMNS
                ]
            )
        return buf.getvalue()

    def to_json(self) -> str:
        return json.dumps(
            {
                "kind": self.kind,
                "n_samples": self.n_samples,
                "relative_cut_deg": self.relative_cut_deg,
                "configs": list(self.configs),
                "rows": [dataclasses.asdict(r) for r in self.rows],
            },
            indent=2,
        )

    def render(self, fmt: str) -> str:
        """The table as ``"markdown"``, ``"csv"`` or ``"json"``."""
        renderers = {"markdown": self.to_markdown, "csv": self.to_csv, "json": self.to_json}
        if fmt not in renderers:
            raise ValueError(f"fmt must be one of {sorted(renderers)}; got {fmt!r}")
        return renderers[fmt]()


def simpson(y: np.ndarray, a: float, b: float) -> float:
    """Composite Simpson's rule for samples ``y`` on an even number of equal steps over [a, b]."""
    n = len(y) - 1
    if n < 2 or n % 2:
        raise ValueError(f"simpson needs an odd number (>= 3) of samples; got {len(y)}")
    h = (b - a) / n
    return float(h / 3 * (y[0] + y[-1] + 4 * y[1:-1:2].sum() + 2 * y[2:-1:2].sum()))


def _check_n_samples(n_samples: int) -> int:
    if not isinstance(n_samples, int | np.integer) or isinstance(n_samples, bool) or n_samples < 3:
        raise ValueError(f"n_samples must be an integer >= 3; got {n_samples!r}")
    # Up to three smooth pieces, each holding about 16 float64 arrays of n_samples values at
    # once (angles, cosines, both curves, errors, weights and their JAX copies).
    check_memory(
        3 * 16 * 8 * int(n_samples),
        f"an accuracy study with n_samples={n_samples}",
        hint="lower n_samples (20001, the default, resolves the table to ~1e-7)",
    )
    return int(n_samples) + (1 - int(n_samples) % 2)  # Simpson needs an odd count


def _pieces(breaks: Sequence[float], n: int) -> list[np.ndarray]:
    """Equal-step theta grids (radians) on each piece between successive break points."""
    return [np.linspace(a, b, n) for a, b in itertools.pairwise(breaks) if b > a]


def _stats(config, model, grids, f_exact, f_model, cut_rad) -> ModelError:
    theta = np.concatenate(grids)
    fe = np.concatenate([f_exact(t) for t in grids])
    fm = np.concatenate([f_model(t) for t in grids])
    err = fm - fe
    i_over, i_under = int(np.argmax(err)), int(np.argmin(err))
    keep = theta <= cut_rad + 1e-12
    rel = np.where(keep & (fe > 0), np.abs(err) / np.where(fe > 0, fe, 1), 0.0)
    i_rel = int(np.argmax(rel))

    def hemi(fn):  # 2 int_0^{pi/2} f(theta) cos sin dtheta
        return sum(simpson(2 * fn(t) * np.cos(t) * np.sin(t), t[0], t[-1]) for t in grids)

    return ModelError(
        config=config,
        model=model,
        max_over=float(err[i_over]),
        max_over_deg=math.degrees(theta[i_over]),
        max_under=float(err[i_under]),
        max_under_deg=math.degrees(theta[i_under]),
        max_rel=float(rel[i_rel]),
        max_rel_deg=math.degrees(theta[i_rel]),
        mae_cos=hemi(lambda t: np.abs(f_model(t) - f_exact(t))),
        albedo=hemi(f_model),
        albedo_exact=hemi(f_exact),
    )


def _check_cut(relative_cut_deg: float) -> float:
    if not (0 < relative_cut_deg <= 90):
        raise ValueError(f"relative_cut_deg must be in (0, 90]; got {relative_cut_deg!r}")
    return float(relative_cut_deg)


def fresnel_accuracy(
    iors: Sequence[float] = (1.33, 1.5, 2.4),
    *,
    sides: Sequence[str] = SIDES,
    models: Sequence[str] = tuple(DIELECTRIC_MODELS),
    n_samples: int = 20001,
    relative_cut_deg: float = 85.0,
) -> AccuracyStudy:
    """Compare approximate dielectric Fresnel models with :func:`fresnelfit.fresnel.exact`.

    **Arguments:**

    - ``iors``: refractive indices of the medium (relative to air), each > 0 and != 1.
    - ``sides``: any of ``"outside"`` (light from air) and ``"inside"`` (light from within).
    - ``models``: names in :data:`DIELECTRIC_MODELS`.
    - ``n_samples``: angles per smooth piece of [0, 90] degrees (made odd for Simpson).
    - ``relative_cut_deg``: the relative error is taken over ``theta <= relative_cut_deg``.

    **Returns:** an :class:`AccuracyStudy`, one row per (IOR, side, model).
    """
    n = _check_n_samples(n_samples)
    cut = math.radians(_check_cut(relative_cut_deg))
    iors = [float(x) for x in np.atleast_1d(np.asarray(iors, dtype=float))]
    if not iors:
        raise ValueError("iors must name at least one refractive index")
    for x in iors:
        if not (math.isfinite(x) and x > 0 and x != 1):
            raise ValueError(f"each ior must be a finite number > 0 and != 1; got {x!r}")
    for s in sides:
        if s not in SIDES:
            raise ValueError(f"sides must be drawn from {SIDES}; got {s!r}")
    for m in models:
        if m not in DIELECTRIC_MODELS:
            raise ValueError(f"models must be drawn from {sorted(DIELECTRIC_MODELS)}; got {m!r}")

    rows, configs = [], []
    with jax.enable_x64(True):
        for ior in iors:
            for side in sides:
                nt, ni = (
                    np.float64(ior if side == "outside" else 1.0),
                    np.float64(1.0 if side == "outside" else ior),
                )
                breaks = [0.0, math.pi / 2]
                if nt < ni:
                    breaks.insert(1, math.asin(nt / ni))
                grids = _pieces(breaks, n)

                def f_exact(t, nt=nt, ni=ni):
                    return np.asarray(fresnel.exact(np.cos(t).clip(0, 1), nt, ni))

                config = f"n={ior:g} {side}"
                configs.append({"config": config, "ior": float(nt), "ior_outside": float(ni)})
                for m in models:

                    def f_model(t, fn=DIELECTRIC_MODELS[m], nt=nt, ni=ni):
                        return np.asarray(fn(np.cos(t).clip(0, 1), nt, ni))

                    rows.append(_stats(config, m, grids, f_exact, f_model, cut))
    return AccuracyStudy(tuple(rows), n, math.degrees(cut), "dielectric", tuple(configs))


def conductor_accuracy(
    complex_iors: Sequence[tuple[float, float]] = ((0.2, 3.0), (1.0, 6.7), (1.5, 2.0)),
    *,
    n_samples: int = 20001,
    relative_cut_deg: float = 85.0,
) -> AccuracyStudy:
    """Compare Schlick and F82-tint with :func:`fresnelfit.fresnel.conductor`.

    ``complex_iors`` holds ``(ior, k)`` pairs (the metal's complex IOR ``ior + i k``).
    Schlick uses the exact ``R0`` of each complex IOR; F82-tint uses
    :func:`fresnelfit.fresnel.f82_tint_from_conductor`.  Other arguments as for
    :func:`fresnel_accuracy`.
    """
    n = _check_n_samples(n_samples)
    cut = math.radians(_check_cut(relative_cut_deg))
    pairs = [(np.float64(e), np.float64(k)) for e, k in complex_iors]
    if not pairs:
        raise ValueError("complex_iors must name at least one (ior, k) pair")
    for e, k in pairs:
        if not (math.isfinite(e) and math.isfinite(k) and e > 0 and k >= 0):
            raise ValueError(f"each (ior, k) needs ior > 0 and k >= 0; got ({e:g}, {k:g})")
    rows, configs = [], []
    with jax.enable_x64(True):
        for e, k in pairs:
            grids = _pieces([0.0, math.pi / 2], n)
            r0, tint = (np.float64(v) for v in fresnel.f82_tint_from_conductor(e, k))
            config = f"n={e:g} k={k:g}"
            configs.append(
                {"config": config, "ior": float(e), "k": float(k), "r0": r0, "f82_tint": tint}
            )

            def f_exact(t, e=e, k=k):
                return np.asarray(fresnel.conductor(np.cos(t).clip(0, 1), e, k))

            models = {
                "schlick": lambda t, r0=r0: np.asarray(fresnel.schlick(np.cos(t).clip(0, 1), r0)),
                "f82_tint": lambda t, r0=r0, tint=tint: np.asarray(
                    fresnel.f82_tint(np.cos(t).clip(0, 1), r0, tint)
                ),
            }
            for m, fm in models.items():
                rows.append(_stats(config, m, grids, f_exact, fm, cut))
    return AccuracyStudy(tuple(rows), n, math.degrees(cut), "conductor", tuple(configs))


def plot(study: AccuracyStudy, path: str | Path, *, dpi: int = 120) -> Path:
    """Plot reflectance curves and signed errors of every configuration into ``path``.

    The format follows the file extension (``.png``, ``.pdf``, ``.svg``).  The file is written to
    a temporary name in the same folder and renamed, so a failed plot leaves nothing behind.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from .._files import atomic_path

    path = Path(path)
    theta = np.linspace(0, math.pi / 2, 901)
    cos = np.cos(theta).clip(0, 1)
    deg = np.degrees(theta)
    ncol = len(study.configs)
    fig, axes = plt.subplots(
        2, ncol, figsize=(3.2 * ncol + 0.6, 5.6), squeeze=False, sharex=True, layout="constrained"
    )
    with jax.enable_x64(True):
        for j, cfg in enumerate(study.configs):
            if study.kind == "dielectric":
                nt, ni = cfg["ior"], cfg["ior_outside"]
                ref = np.asarray(fresnel.exact(cos, nt, ni))
                curves = {
                    m: np.asarray(DIELECTRIC_MODELS[m](cos, nt, ni))
                    for m in {r.model for r in study.rows if r.config == cfg["config"]}
                }
            else:
                ref = np.asarray(fresnel.conductor(cos, cfg["ior"], cfg["k"]))
                curves = {
                    "schlick": np.asarray(fresnel.schlick(cos, cfg["r0"])),
                    "f82_tint": np.asarray(fresnel.f82_tint(cos, cfg["r0"], cfg["f82_tint"])),
                }
            top, bottom = axes[0, j], axes[1, j]
            top.plot(deg, ref, "k-", lw=1.8, label="exact")
            for m, ls in zip(sorted(curves), ["-", "--", ":", "-."], strict=False):
                top.plot(deg, curves[m], ls=ls, lw=1.2, label=m)
                bottom.plot(deg, curves[m] - ref, ls=ls, lw=1.2, label=m)
            bottom.axhline(0, color="k", lw=0.6)
            top.set_title(cfg["config"], fontsize=10)
            top.set_ylim(0, 1.02)
            bottom.set_xlabel("angle of incidence θ (degrees)")
            bottom.set_xlim(0, 90)
    axes[0, 0].set_ylabel("reflectance F")
    axes[1, 0].set_ylabel("F_model − F_exact")
    axes[0, 0].legend(fontsize=8, loc="upper left")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or "png")
    plt.close(fig)
    return path
