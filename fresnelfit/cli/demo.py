"""``fresnelfit demo``: the main job.  The Fresnel accuracy study (tables, plots), the probe in
every map kind and prefiltered, and a coated sphere and torus of a known material rendered with
exact Fresnel and fitted back with the exact model and with Schlick's
(:mod:`~fresnelfit.cli.demo_fit`), written into one folder, all or nothing."""

from __future__ import annotations

import math
import sys
import time
import warnings
from pathlib import Path

from ._common import _FORMATS, _check_out_folder, _check_study_memory, _convert_map, _mkdir

_SUFFIX = {"markdown": ".md", "csv": ".csv", "json": ".json"}


def _demo_probe(path=None):
    """The bundled probe, or the map file at ``path``."""
    from importlib.resources import as_file, files

    from .. import io

    if path is not None:
        return io.read_envmap(path)
    with as_file(files("fresnelfit").joinpath("data/courtyard.exr")) as probe_path:
        with warnings.catch_warnings():
            # The bundled probe's lossy (DWAB) compression leaves 12 pixels a hair below zero
            # (down to -1.6e-4): known, harmless, and not worth alarming a new user.
            warnings.simplefilter("ignore", io.NegativeRadianceWarning)
            return io.read_envmap(probe_path)


def _demo_envmaps(out: Path, probe) -> list[Path]:
    """The bundled probe in all five parameterizations: previews and one cube-cross EXR."""
    from .. import io

    written: list[Path] = []
    folder = out / "envmaps"
    _mkdir(folder)
    sizes = {"latlong": 256, "cube": 128, "dual_paraboloid": 192, "sphere": 256, "hemisphere": 192}
    for kind, res in sizes.items():
        m = _convert_map(probe, kind, res, 2)
        written.append(io.write_preview(folder / f"courtyard_{kind}.png", m))
        if kind == "cube":
            written.extend(io.write_envmap(folder / "courtyard_cube_vcross.exr", m, "cube_vcross"))
    return written


def _demo_prefilter(out: Path, probe) -> list[Path]:
    """The probe as a 6 x 64^2 cube, Phong-prefiltered (s = 256, 32, 4) and as irradiance
    (shown as lat-long previews, which read more easily than crosses)."""
    from .. import envmap, io, prefilter

    folder = out / "prefilter"
    _mkdir(folder)
    cube = envmap.resample(probe, "cube", 64, supersample=4)
    maps = {"mirror": cube}
    for s in (256.0, 32.0, 4.0):
        maps[f"phong{int(s)}"] = prefilter.phong(cube, s)
    maps["irradiance"] = prefilter.irradiance(cube)
    written = []
    for name, m in maps.items():
        # Irradiance is pi times brighter than the radiance around it: show E / pi.
        scale = 1 / math.pi if name == "irradiance" else 1.0
        view = envmap.resample(m, "latlong", (128, 256))
        view = envmap.LatLong(view.levels[0][0] * scale)
        written.append(io.write_preview(folder / f"courtyard_{name}.png", view))
    return written


def _run_demo(args) -> int:
    import json

    from tqdm import tqdm

    from .. import studies as study
    from .._files import transaction, write_text_atomic
    from . import demo_fit

    _check_study_memory(args.samples)
    out: Path = args.out
    _check_out_folder(out)
    truth = {"ior": args.ior, "exponent": args.exponent, "kd": args.kd}
    if not 1 < args.ior <= 4:
        raise ValueError(f"--ior must be in (1, 4] (a dielectric coating); got {args.ior}")
    if not 0 < args.exponent <= 1e4:
        raise ValueError(f"--exponent must be in (0, 1e4]; got {args.exponent}")
    if not 0 < args.kd < 1:
        raise ValueError(f"--kd must be in (0, 1); got {args.kd}")
    objects = demo_fit.OBJECTS if args.object == "both" else (args.object,)
    _mkdir(out)
    written: list[Path] = []
    t0 = time.perf_counter()
    # The progress bar is a context manager: a failure ends its line before the error line.
    with (
        tqdm(
            total=5 + 3 * len(objects), desc="fresnelfit demo", unit="step", file=sys.stderr
        ) as steps,
        transaction(),  # every result file, or none
    ):

        def step(what: str) -> None:
            steps.set_postfix_str(what)
            steps.update()

        dielectric = study.fresnel_accuracy(n_samples=args.samples)
        conductors = study.conductor_accuracy(n_samples=args.samples)
        step("Fresnel study")
        for name, result in (("fresnel", dielectric), ("conductor", conductors)):
            for fmt in _FORMATS:
                written.append(
                    write_text_atomic(out / f"{name}_accuracy{_SUFFIX[fmt]}", result.render(fmt))
                )
        written.append(study.plot(dielectric, out / "fresnel_accuracy.png"))
        written.append(study.plot(conductors, out / "conductor_accuracy.png"))
        step("plots")
        probe = _demo_probe(args.probe)
        written.extend(_demo_envmaps(out, probe))
        step("environment maps")
        written.extend(_demo_prefilter(out, probe))
        step("prefiltered maps")
        rows, files = demo_fit.run_fits(
            out, probe, objects=objects, truth=truth, resolution=args.resolution, progress=step
        )
        written.extend(files)
        fit_table = demo_fit.table(rows, truth)
        written.append(write_text_atomic(out / "fit.md", fit_table + "\n"))
        summary = {
            "probe": str(args.probe) if args.probe is not None else "bundled courtyard.exr",
            "truth": truth,
            "guess": demo_fit.GUESS,
            "fits": rows,
            "fresnel_study": "fresnel_accuracy.json",
            "conductor_study": "conductor_accuracy.json",
            "seconds": time.perf_counter() - t0,
        }
        written.append(
            write_text_atomic(out / "summary.json", json.dumps(summary, indent=1) + "\n")
        )
        step("report")
    print("Fresnel accuracy (the study; every model against exact Fresnel):")
    print(dielectric.to_markdown())
    print()
    print(
        f"Fits ({args.resolution}^2 view under the probe, from IOR {demo_fit.GUESS['ior']}, "
        f"exponent {demo_fit.GUESS['exponent']:g}, kd {demo_fit.GUESS['kd']}):"
    )
    print(fit_table)
    print()
    kinds = ", ".join(sorted({p.suffix for p in written}))
    print(f"{len(written)} files ({kinds}); took {time.perf_counter() - t0:.0f} s")
    print(f"fresnelfit demo: results written to {out.resolve()}")
    return 0
