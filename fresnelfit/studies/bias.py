"""How wrong is a Fresnel model in the parameters it recovers?  Render with one, fit with another.

:func:`model_bias` renders a sphere under an environment with a *truth* model over a grid of
IORs (1.1 to 3.0 by default) and Phong exponents, fits every image with another model
(:func:`fresnelfit.fit.fit_batch`: the whole grid is one sharded batch per pair), and reports
the recovered R0, IOR, exponent and kd, their bias against the truth and the residual left:

* ``("dielectric", "schlick")``: exact-Fresnel data fitted with Schlick's approximation (the
  question users ask: what does Schlick do to the IOR it recovers?);
* ``("schlick", "dielectric")``: the reverse;
* ``("plastic", "coated")``: physically based data (Mitsuba's ``plastic``,
  :class:`~fresnelfit.shading.Plastic`) fitted with the lecture's coated model.

A fit with R0 (Schlick) reports the IOR ``ior_from_r0(r0)``; a fit with an IOR reports
``r0_from_ior(ior)``, so both columns are comparable for every pair.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from .. import camera as _camera
from .. import fresnel, lighting, render, shading
from ..fit import fit_batch
from ..mesh import Mesh, uv_sphere

__all__ = ["PAIRS", "BiasRow", "BiasStudy", "model_bias"]

#: The (render model, fit model) pairs :func:`model_bias` runs by default.
PAIRS = (("dielectric", "schlick"), ("schlick", "dielectric"), ("plastic", "coated"))
_RENDER = ("dielectric", "schlick", "plastic")
_FIT = ("dielectric", "schlick", "coated", "plastic")


def _material(model: str, ior, exponent, kd) -> shading.Material:
    if model == "schlick":
        f = fresnel.Schlick(float(fresnel.r0_from_ior(ior)))
    else:
        f = fresnel.Dielectric(float(ior))
    return shading.Material(kd, 1.0, exponent, f)


def _shader(model: str):
    return shading.Plastic if model == "plastic" else shading.Coated


@dataclasses.dataclass(frozen=True)
class BiasRow:
    """One truth and what the fit model recovered from its image (``*_fit``), with the
    relative residual RMS left (``residual``, relative to the image's mean)."""

    render_model: str
    fit_model: str
    ior: float
    exponent: float
    kd: float
    ior_fit: float
    r0_fit: float
    exponent_fit: float
    kd_fit: float
    residual: float
    converged: bool

    @property
    def r0(self) -> float:
        return float(fresnel.r0_from_ior(self.ior))

    def bias(self, name: str) -> float:
        """The relative bias of ``name`` (``"ior"``, ``"r0"``, ``"exponent"``; ``"kd"``:
        absolute)."""
        truth, got = getattr(self, name), getattr(self, f"{name}_fit")
        return got - truth if name == "kd" else got / truth - 1


@dataclasses.dataclass
class BiasStudy:
    """The rows of :func:`model_bias`; :meth:`to_markdown` and :meth:`plot`."""

    rows: list[BiasRow]

    def to_markdown(self) -> str:
        lines = [
            "| data | fitted with | IOR | exponent | IOR fit (bias) | R0 fit (bias) | exponent fit "
            "(bias) | kd fit (bias) | residual RMS |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for r in self.rows:
            lines.append(
                f"| {r.render_model} | {r.fit_model} | {r.ior:.2f} | {r.exponent:g} | "
                f"{r.ior_fit:.4f} ({r.bias('ior'):+.2%}) | {r.r0_fit:.4f} ({r.bias('r0'):+.2%}) | "
                f"{r.exponent_fit:.1f} ({r.bias('exponent'):+.2%}) | {r.kd_fit:.4f} "
                f"({r.bias('kd'):+.4f}) | {r.residual:.2%}"
                f"{'' if r.converged else ' (not converged)'} |"
            )
        return "\n".join(lines) + "\n"

    def plot(self, path, *, dpi: int = 120) -> Path:
        """Bias in IOR, R0, exponent and kd against the true IOR, one line per pair and
        exponent; written to a temporary name and renamed."""
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        from .._files import atomic_path

        path = Path(path)
        fig, axes = plt.subplots(1, 4, figsize=(15, 3.6), layout="constrained")
        groups = sorted({(r.render_model, r.fit_model, r.exponent) for r in self.rows})
        for pair_e in groups:
            rows = [r for r in self.rows if (r.render_model, r.fit_model, r.exponent) == pair_e]
            rows.sort(key=lambda r: r.ior)
            x = [r.ior for r in rows]
            label = f"{pair_e[0]} fitted as {pair_e[1]}, s = {pair_e[2]:g}"
            for ax, name in zip(axes, ("ior", "r0", "exponent", "kd"), strict=True):
                scale = 1 if name == "kd" else 100
                ax.plot(x, [scale * r.bias(name) for r in rows], marker="o", ms=3, label=label)
        for ax, title in zip(
            axes,
            ("IOR bias (%)", "R0 bias (%)", "exponent bias (%)", "kd bias (absolute)"),
            strict=True,
        ):
            ax.set_title(title)
            ax.set_xlabel("true IOR")
            ax.axhline(0, color="k", lw=0.5)
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=6)
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or "png")
        plt.close(fig)
        return path


def model_bias(
    environment: lighting.Environment,
    *,
    pairs=PAIRS,
    iors=(1.1, 1.3, 1.5, 1.8, 2.2, 2.6, 3.0),
    exponents=(16.0, 128.0),
    kd: float = 0.3,
    mesh: Mesh | None = None,
    camera: _camera.Camera | None = None,
    resolution: tuple[int, int] = (48, 48),
    max_steps: int = 100,
) -> BiasStudy:
    """Render with each pair's first model and fit with its second (module docstring).

    **Arguments:** ``environment``: a glossy-capable :class:`~fresnelfit.lighting.Environment`
    (exact or chain specular); ``pairs``: ``(render model, fit model)`` with render models
    ``"dielectric"``, ``"schlick"`` (the Fresnel models of :data:`fresnelfit.fresnel.MODELS`
    under the coated shader), ``"plastic"`` and fit models ``"dielectric"``, ``"schlick"``,
    ``"coated"`` (= the coated shader with exact Fresnel, the lecture's model), ``"plastic"``;
    ``iors``, ``exponents``: the truth grid; ``kd``: the true albedo; ``mesh``, ``camera``,
    ``resolution``: the view (default a ``uv_sphere(32, 64)`` from (0.4, 0.6, 2.8)).  Every
    fit starts from IOR 1.5 (R0 0.04), exponent 40 and kd 0.5 and frees the Fresnel
    parameter, the exponent and kd.

    **Returns:** a :class:`BiasStudy`.
    """
    for a, b in pairs:
        if a not in _RENDER or b not in _FIT:
            raise ValueError(
                f"pairs must hold (render model in {_RENDER}, fit model in {_FIT}); got {(a, b)}"
            )
    iors = [float(x) for x in iors]
    exponents = [float(x) for x in exponents]
    if not iors or not exponents or min(iors) <= 1 or min(exponents) <= 0:
        raise ValueError("iors must be > 1 and exponents > 0 (and neither empty)")
    mesh = uv_sphere(32, 64) if mesh is None else mesh
    if camera is None:
        camera = _camera.Camera(
            _camera.look_at((0.4, 0.6, 2.8), (0, 0, 0), (0, 1, 0)),
            _camera.perspective(0.75, resolution[1] / resolution[0], 0.1, 10),
        )
    rows = []
    for render_model, fit_model in pairs:
        truths = [(i, e) for e in exponents for i in iors]
        images = []
        for ior, e in truths:
            shader = _shader(render_model)(_material(render_model, ior, e, kd), environment)
            images.append(np.asarray(render.render(render.Scene(mesh, shader), camera, resolution)))
        fit_fresnel = "schlick" if fit_model == "schlick" else "dielectric"
        guess = _material(fit_fresnel, 1.5, 40.0, 0.5)
        free = ("r0" if fit_model == "schlick" else "ior", "exponent", "kd")
        result = fit_batch(
            np.stack(images),
            mesh,
            camera,
            environment,
            guess,
            free=free,
            shader=shading.Plastic if fit_model == "plastic" else shading.Coated,
            max_steps=max_steps,
        )
        for b, (ior, e) in enumerate(truths):
            p = {k: float(v[b]) for k, v in result.params.items()}
            if "r0" in p:
                r0, ior_fit = p["r0"], float(fresnel.ior_from_r0(p["r0"]))
            else:
                ior_fit, r0 = p["ior"], float(fresnel.r0_from_ior(p["ior"]))
            lit = np.any(images[b] > 0, axis=-1)  # the sphere's pixels (the background is 0)
            mean = float(np.mean(images[b][lit]))
            count = int(lit.sum()) * images[b].shape[-1]
            rms = math.sqrt(2 * float(result.loss[b]) / max(count, 1)) / mean
            rows.append(
                BiasRow(
                    render_model,
                    fit_model,
                    ior,
                    e,
                    kd,
                    ior_fit,
                    r0,
                    p["exponent"],
                    p["kd"],
                    rms,
                    bool(result.converged[b]),
                )
            )
    return BiasStudy(rows)
