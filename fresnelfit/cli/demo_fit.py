"""The fitting half of ``fresnelfit demo``: coated objects of a known material rendered with exact
Fresnel under the probe, fitted back with the exact model and with Schlick's."""

from __future__ import annotations

import math
import time
from pathlib import Path

from ._common import _mkdir

#: The demo's true material (``--ior``, ``--exponent``, ``--kd`` change it).
TRUTH = {"ior": 1.6, "exponent": 40.0, "kd": 0.35}
#: Where every fit starts: IOR 1.4 (R0 0.028 for Schlick), exponent 25, kd 0.5.
GUESS = {"ior": 1.4, "exponent": 25.0, "kd": 0.5}
OBJECTS = ("sphere", "torus")


def _objects(names):
    from .. import camera, mesh

    cam = camera.Camera(
        camera.look_at((0.0, 1.2, 2.6), (0, 0, 0), (0, 1, 0)), camera.perspective(0.75, 1, 0.1, 10)
    )
    made = {
        "sphere": lambda: mesh.uv_sphere(32, 64),
        "torus": lambda: mesh.torus(0.75, 0.32, 64, 32),
    }
    return {name: (made[name](), cam) for name in names}


def _material(model: str, ior: float, exponent: float, kd: float):
    from .. import fresnel, shading

    f = fresnel.Schlick.from_ior(ior) if model == "schlick" else fresnel.Dielectric(ior)
    return shading.Material(kd, 1.0, exponent, f)


def _r0(ior) -> float:
    from .. import fresnel

    return float(fresnel.r0_from_ior(ior))


def run_fits(out: Path, probe, *, objects, truth: dict, resolution: int, progress=None):
    """Render each object with ``truth`` (exact Fresnel), fit it with both models, write the
    renders (EXR, PNG) and residual images under ``out/fit``; returns ``(rows, written)`` with
    one row dict per fit."""
    import numpy as np

    from .. import envmap, fit, fresnel, io, lighting, render, shading
    from .._files import atomic_path
    from .fit import _residual_png

    folder = out / "fit"
    _mkdir(folder)
    env = lighting.Environment(envmap.resample(probe, "cube", 16, supersample=2))
    rows, written = [], []
    for name, (obj, cam) in _objects(objects).items():
        scene = render.Scene(
            obj,
            shading.Coated(
                _material("dielectric", truth["ior"], truth["exponent"], truth["kd"]), env
            ),
        )
        image = np.asarray(render.render(scene, cam, (resolution, resolution)))
        written.append(io.write_exr(folder / f"{name}.exr", image))
        written.append(io.write_png(folder / f"{name}.png", image))
        if progress is not None:
            progress(f"rendered the {name}")
        for model, label in (("dielectric", "exact"), ("schlick", "schlick")):
            guess = _material(model, GUESS["ior"], GUESS["exponent"], GUESS["kd"])
            free = ("r0" if model == "schlick" else "ior", "exponent", "kd")
            t0 = time.perf_counter()
            result = fit.fit(image, obj, cam, env, guess, free=free)
            seconds = time.perf_counter() - t0
            p, se = result.params, result.stderr
            if model == "schlick":
                ior, r0 = float(fresnel.ior_from_r0(p["r0"])), p["r0"]
                # ior = (1 + s) / (1 - s), s = sqrt(r0): d ior / d r0 = 1 / (s (1 - s)^2).
                s = math.sqrt(r0)
                ior_se = se["r0"] / (s * (1 - s) ** 2)
            else:
                ior, r0, ior_se = p["ior"], _r0(p["ior"]), se["ior"]
            mask = np.asarray(result.residuals[0]) != 0
            rms = float(np.sqrt(np.mean(np.asarray(result.residuals[0])[mask] ** 2)))
            mean = float(np.mean(image[mask])) if mask.any() else 1.0
            rows.append(
                {
                    "object": name,
                    "model": label,
                    "ior": ior,
                    "ior_stderr": ior_se,
                    "r0": r0,
                    "exponent": p["exponent"],
                    "exponent_stderr": se["exponent"],
                    "kd": p["kd"],
                    "kd_stderr": se["kd"],
                    "ior_error": ior / truth["ior"] - 1,
                    "exponent_error": p["exponent"] / truth["exponent"] - 1,
                    "kd_error": p["kd"] - truth["kd"],
                    "residual_rms_relative": rms / mean,
                    "misfit": result.misfit,
                    "unidentified": result.unidentified,
                    "warnings": result.warnings,
                    "iterations": result.iterations,
                    "converged": result.converged,
                    "seconds": seconds,
                }
            )
            path = folder / f"{name}_{label}_residual.png"
            with atomic_path(path) as tmp:
                _residual_png(tmp, result.residuals[0])
            written.append(path)
            if progress is not None:
                progress(f"fitted the {name} with {label} Fresnel")
    return rows, written


def table(rows, truth: dict) -> str:
    """The fit table, Markdown."""
    lines = [
        "| object | fitted with | IOR | R0 | exponent | kd | IOR error | exponent error | "
        "kd error | residual RMS | misfit | time s |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    t_r0 = _r0(truth["ior"])
    for obj in dict.fromkeys(r["object"] for r in rows):
        lines.append(
            f"| {obj} | truth (exact Fresnel) | {truth['ior']:.4f} | {t_r0:.4f} | "
            f"{truth['exponent']:.2f} | {truth['kd']:.4f} | | | | | | |"
        )
        for r in rows:
            if r["object"] != obj:
                continue
            lines.append(
                f"| {obj} | {'Schlick' if r['model'] == 'schlick' else 'exact'} | "
                f"{r['ior']:.4f} ± {r['ior_stderr']:.1e} | {r['r0']:.4f} | "
                f"{r['exponent']:.2f} ± {r['exponent_stderr']:.1e} | "
                f"{r['kd']:.4f} ± {r['kd_stderr']:.1e} | {100 * r['ior_error']:+.3f}% | "
                f"{100 * r['exponent_error']:+.3f}% | {r['kd_error']:+.4f} | "
                f"{100 * r['residual_rms_relative']:.2f}% | {r['misfit']:.2g} | "
                f"{r['seconds']:.1f} |"
            )
    notes = [
        f"- {r['object']}, fitted with {'Schlick' if r['model'] == 'schlick' else 'exact'}: {w}"
        for r in rows
        for w in r["warnings"]
    ]
    if notes:
        lines += ["", "Warnings (misfit: the residual over the noise estimated from the image):"]
        lines += notes
    return "\n".join(lines)
