"""``fresnelfit fit DATASET_DIR``: fit a material to a dataset (:mod:`fresnelfit.io.dataset`) and
write a JSON report and PNG images of the residuals."""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

_NAMES = ("ior", "r0", "exponent", "kd", "ks")


def _parse_free(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise ValueError(f"--free must name at least one parameter; got {text!r}")
    bad = [n for n in names if n not in _NAMES]
    if bad:
        raise ValueError(f"--free: unknown parameter(s) {bad}; choose from {list(_NAMES)}")
    return names


def _parse_guess(text: str | None) -> dict:
    out = {}
    for item in (text or "").split(","):
        if not item.strip():
            continue
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in _NAMES:
            raise ValueError(
                f"--guess takes NAME=VALUE pairs with NAME in {list(_NAMES)}; got {item!r}"
            )
        try:
            out[name] = float(value)
        except ValueError:
            raise ValueError(f"--guess {name}: expected a number, got {value!r}") from None
        if not math.isfinite(out[name]):
            raise ValueError(f"--guess {name}: expected a finite number, got {value!r}")
    return out


# The start without a dataset guess (the --guess help says so): a glossy coating, never a mirror;
# the parameters not in --free stay at these values.
DEFAULT_START = {"ior": 1.5, "exponent": 30.0, "kd": 0.5, "ks": 1.0}


def _start(ds, model: str, free: tuple[str, ...], overrides: dict):
    """The initial Material: the dataset's guess (or :data:`DEFAULT_START`), with ``--guess``
    overrides, its Fresnel model made ``model``'s; and the fit's free names.  What is not free
    keeps its start value (the default exponent 30 is a Phong lobe: ``exponent=None`` would be
    a mirror, fresnelfit.fit's meaning of None)."""
    import numpy as np

    from .. import fresnel, shading

    base = ds.guess
    if base is None:
        d = DEFAULT_START
        base = shading.Material(d["kd"], d["ks"], d["exponent"], fresnel.Dielectric(d["ior"]))
    f = base.fresnel
    if isinstance(f, fresnel.Dielectric):
        ior, outside = np.asarray(f.ior), np.asarray(f.ior_outside)
    elif isinstance(f, fresnel.Schlick):
        ior, outside = np.asarray(fresnel.ior_from_r0(f.r0)), np.asarray(1.0)
    else:
        raise ValueError(
            "fresnelfit fit fits a dielectric coating; the dataset's guess has a "
            f"{type(f).__name__}"
        )
    if "r0" in overrides:
        ior = np.asarray(fresnel.ior_from_r0(overrides["r0"]))
    ior = np.asarray(overrides.get("ior", ior))
    if model == fresnel.Dielectric.name:
        start = fresnel.Dielectric(ior, outside)
        free = tuple("ior" if n == "r0" else n for n in free)
    else:
        start = fresnel.Schlick.from_ior(ior, outside)
        free = tuple("r0" if n == "ior" else n for n in free)
    exponent = overrides.get("exponent", base.exponent)
    material = shading.Material(
        overrides.get("kd", base.kd), overrides.get("ks", base.ks), exponent, start
    )
    return material, tuple(dict.fromkeys(free))


def _ior_r0(material) -> dict:
    """Both descriptions of the fitted Fresnel model: IOR and R0."""
    from .. import fresnel

    f = material.fresnel
    if isinstance(f, fresnel.Schlick):
        return {"r0": f.r0, "ior": fresnel.ior_from_r0(f.r0)}
    return {"ior": f.ior, "r0": fresnel.r0_from_ior(f.ior, f.ior_outside)}


def _py(x):
    """Plain JSON numbers; a non-finite value (the infinite standard error of a parameter the
    images do not identify) is ``null``, as JSON has no infinity."""
    import numpy as np

    a = np.asarray(x, np.float64)
    one = lambda v: float(v) if np.isfinite(v) else None  # noqa: E731
    return one(a) if a.ndim == 0 else [one(v) for v in a.ravel()]


def _residual_png(path: Path, residual) -> None:
    """The residual's channel mean, blue (negative) to red (positive), symmetric limits."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.image
    import numpy as np

    r = np.asarray(residual, np.float64).mean(axis=-1)
    v = float(np.max(np.abs(r))) or 1.0
    matplotlib.image.imsave(path, r, cmap="RdBu_r", vmin=-v, vmax=v, format="png")


def _output_files(out: Path, views: int) -> list[Path]:
    """The files a fit of ``views`` views writes into ``out``."""
    kinds = ("residual", "observed", "fitted")
    return [out / "report.json", *(out / f"{k}_{i:03d}.png" for i in range(views) for k in kinds)]


def _start_report(ds, material, free: tuple[str, ...], overrides: dict) -> dict:
    """Where the fit started and what it kept fixed, for report.json: ``exponent`` null is a
    mirror (``"mirror": true``)."""
    source = "the dataset's guess" if ds.guess is not None else "the defaults"
    start = {
        "from": source + (f", with --guess {', '.join(overrides)}" if overrides else ""),
        **{k: _py(v) for k, v in _ior_r0(material).items()},
        "exponent": None if material.exponent is None else _py(material.exponent),
        "mirror": material.exponent is None,
        "kd": _py(material.kd),
        "ks": _py(material.ks),
    }
    names = ("r0" if "r0" in free else "ior", "exponent", "kd", "ks")
    start["fixed"] = [n for n in names if n not in free]
    return start


def _check_out(out: Path, ds) -> None:
    """Refuse, before fitting, an output folder inside the dataset that is or is reached through
    a symbolic link there (a dataset may ship one), an output that a link leads out of ``out``,
    and an output that is one of the dataset's files (also through links and hard links), or
    (resolve_target) one that may not be replaced: a folder, a read-only file, another user's
    file in a sticky folder, a path through another user's link in a sticky shared folder."""
    from .._files import check_not_inputs, check_within, link_inside, resolve_target

    link = link_inside(out, ds.root)
    if link is not None:
        raise ValueError(
            f"cannot write into {out}: {link} is a symbolic link inside the dataset {ds.root} "
            f"(to {os.readlink(link)}); fresnelfit fit does not write through links a dataset "
            "holds: remove it or choose another --out"
        )
    outputs = _output_files(out, len(ds.images))
    check_within(outputs, out)
    check_not_inputs(outputs, ds.files, advice="choose another --out folder")
    if out.is_dir():  # an output that may not be replaced: before fitting
        for path in outputs:
            resolve_target(path)


def _fit_views(ds, env, material, free, max_steps: int):
    from tqdm import tqdm

    from .. import fit as _fit
    from .. import shading

    with tqdm(desc="fresnelfit fit", unit="iteration", file=sys.stderr) as bar:

        def progress(step: int, loss: float) -> None:
            bar.update()
            bar.set_postfix(loss=f"{loss:.4g}")

        return _fit.fit(
            ds.images,
            ds.mesh,
            ds.cameras,
            env,
            material,
            free=free,
            shader=shading.SHADERS[ds.shader],
            mask=ds.masks,
            supersample=ds.supersample,
            max_steps=max_steps,
            progress=progress,
        )


def _truth(ds) -> dict | None:
    if ds.truth is None:
        return None
    truth = {**_ior_r0(ds.truth), "kd": ds.truth.kd, "ks": ds.truth.ks}
    if ds.truth.exponent is not None:
        truth["exponent"] = ds.truth.exponent
    return truth


def _params(result, truth: dict | None) -> dict:
    """Each fitted parameter's value, standard error, 95% interval (and truth, error)."""
    import numpy as np

    out = {}
    for name in result.params:
        lo, hi = result.interval(name)
        entry = {
            "value": _py(result.params[name]),
            "stderr": _py(result.stderr[name]),
            "interval95": [_py(lo), _py(hi)],
        }
        if truth is not None and name in truth:
            t = np.asarray(truth[name], np.float64)
            entry["truth"] = _py(t)
            entry["error"] = _py(np.asarray(result.params[name]) - t)
        out[name] = entry
    return out


def _report(args, ds, free, start: dict, result, truth: dict | None) -> dict:
    import numpy as np

    fitted = {**_ior_r0(result.material), **result.params}
    return {
        "dataset": str(Path(args.dataset).resolve()),
        "model": args.model,
        "shader": ds.shader,
        "free": list(free),
        "start": start,
        "params": _params(result, truth),
        "derived": {
            k: _py(v) for k, v in fitted.items() if k not in result.params and k in ("ior", "r0")
        },
        "labels": result.labels,
        "correlation": [_py(row) for row in np.atleast_2d(result.correlation)],
        "loss": _py(result.loss),
        "loss_history": _py(result.loss_history),
        "iterations": result.iterations,
        "converged": result.converged,
        "result": result.result,
        "unidentified": result.unidentified,
        "residual_rms": _py(result.residual_rms),
        "noise_rms": _py(result.noise_rms),
        "misfit": _py(result.misfit),
        "warnings": result.warnings,
        "wall_time_s": result.wall_time,
    }


def _write_outputs(out: Path, folder, ds, result, report: dict) -> None:
    """report.json and the PNGs, all or nothing, into ``folder`` (``out`` held open since
    before the fit: a link planted on its way meanwhile is refused, nothing written)."""
    from .._files import atomic_path, transaction, write_text_atomic
    from ..io import write_png

    with transaction(protect=ds.files, within=folder):  # as _check_out, at each write
        write_text_atomic(out / "report.json", json.dumps(report, indent=1) + "\n")
        for i, res in enumerate(result.residuals):
            with atomic_path(out / f"residual_{i:03d}.png") as tmp:
                _residual_png(tmp, res)
            write_png(out / f"observed_{i:03d}.png", ds.images[i])
            write_png(out / f"fitted_{i:03d}.png", ds.images[i] + res)


def _fmt(x) -> str:
    import numpy as np

    if x is None:
        return "not identified"
    a = np.asarray(x, np.float64)
    one = lambda v, f: "not identified" if v is None else format(v, f)  # noqa: E731
    if a.ndim == 0:
        return one(float(a), ".6g")
    return "(" + ", ".join(one(v, ".4g") for v in x) + ")"


def _start_line(start: dict) -> str:
    def value(name):
        v = start[name]
        return "none (a mirror)" if v is None else _fmt(v)

    names = ("ior", "exponent", "kd", "ks")
    fixed = ", ".join(start["fixed"]) or "nothing"
    return (
        f"start ({start['from']}): "
        + ", ".join(f"{n} {value(n)}" for n in names)
        + f"; kept fixed: {fixed}"
    )


def _print_summary(args, ds, report: dict, result, truth: dict | None) -> None:
    print(f"fit of {len(ds.images)} view(s), {args.model} Fresnel, {ds.shader} shader")
    print(_start_line(report["start"]))
    print()
    print("| parameter | fitted | stderr | 95% interval | truth |")
    print("|---|---|---|---|---|")
    for name, e in report["params"].items():
        lo, hi = e["interval95"]
        print(
            f"| {name} | {_fmt(e['value'])} | {_fmt(e['stderr'])} | [{_fmt(lo)}, {_fmt(hi)}] | "
            f"{_fmt(e['truth']) if 'truth' in e else '-'} |"
        )
    for name, value in report["derived"].items():
        t = _fmt(truth[name]) if truth is not None and name in truth else "-"
        print(f"| {name} (derived) | {_fmt(value)} | | | {t} |")
    print()
    state = "converged" if result.converged else "did NOT converge"
    print(
        f"{state} ({result.result}) in {result.iterations} iterations, "
        f"{result.wall_time:.1f} s; loss {result.loss:.4g}"
    )
    print(
        f"residual RMS {result.residual_rms:.3g}, the images' noise (estimated from them) "
        f"{result.noise_rms:.3g}: misfit {result.misfit:.3g} (about 1 when the model explains "
        "the images)"
    )
    for text in result.warnings:
        print(f"warning: {text}")


def _run_fit(args) -> int:
    import warnings

    from .._files import OutputFolder
    from ..io import NegativeRadianceWarning, dataset
    from ._common import _check_out_folder, _mkdir

    free = _parse_free(args.free)
    overrides = _parse_guess(args.guess)
    out: Path = args.out if args.out is not None else Path(args.dataset) / "fit"
    _check_out_folder(out)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NegativeRadianceWarning)  # probes hold a few
        ds = dataset.read(args.dataset)
    _check_out(out, ds)
    material, free = _start(ds, args.model, free, overrides)
    start = _start_report(ds, material, free, overrides)
    env = ds.environment()
    _mkdir(out)  # before fitting, held open until written (removed again if anything fails)
    with OutputFolder(out, no_links_in=ds.root, named=f"the dataset {ds.root}") as folder:
        result = _fit_views(ds, env, material, free, args.max_steps)
        truth = _truth(ds)
        report = _report(args, ds, free, start, result, truth)
        _write_outputs(out, folder, ds, result, report)
    _print_summary(args, ds, report, result, truth)
    print(f"report written to {(out / 'report.json').resolve()}")
    return 0 if result.converged else 1
