"""``fresnelfit demo``: the main job, with its tables, plots, environment maps, prefiltered maps
and renders written into one folder, all or nothing."""

from __future__ import annotations

import math
import sys
import warnings
from pathlib import Path

from ._common import _FORMATS, _check_study_memory, _convert_map, _mkdir

_SUFFIX = {"markdown": ".md", "csv": ".csv", "json": ".json"}


def _demo_probe():
    from importlib.resources import as_file, files

    from .. import io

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


def _demo_render(out: Path) -> list[Path]:
    """A synthetic room baked from a reflector's centre into a cube map and a dual-paraboloid
    map by the JAX rasterizer (render to texture), with previews and the cube as EXR."""
    import data_synth

    from .. import io, render

    folder = out / "render"
    _mkdir(folder)
    room = data_synth.room(tessellation=8)
    centre = (0.5, -0.5, 0.3)
    cube = render.render_cube(room.scene, centre, 128)
    paraboloid = render.render_dual_paraboloid(room.scene, centre, 128)
    return [
        io.write_preview(folder / "room_cube.png", cube),
        io.write_preview(folder / "room_dual_paraboloid.png", paraboloid),
        *io.write_envmap(folder / "room_cube_vcross.exr", cube, "cube_vcross"),
    ]


def _run_demo(args) -> int:
    from tqdm import tqdm

    from .. import study
    from .._files import transaction, write_text_atomic

    _check_study_memory(args.samples)
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out {out} exists and is not a folder")
    _mkdir(out)
    written: list[Path] = []
    # The progress bar is a context manager: a failure ends its line before the error line.
    with (
        tqdm(total=7, desc="fresnelfit demo", unit="step", file=sys.stderr) as steps,
        transaction(),  # every result file, or none
    ):
        dielectric = study.fresnel_accuracy(n_samples=args.samples)
        steps.update()
        conductors = study.conductor_accuracy(n_samples=args.samples)
        steps.update()
        for name, result in (("fresnel", dielectric), ("conductor", conductors)):
            for fmt in _FORMATS:
                written.append(
                    write_text_atomic(out / f"{name}_accuracy{_SUFFIX[fmt]}", result.render(fmt))
                )
        steps.update()
        written.append(study.plot(dielectric, out / "fresnel_accuracy.png"))
        written.append(study.plot(conductors, out / "conductor_accuracy.png"))
        steps.update()
        probe = _demo_probe()
        written.extend(_demo_envmaps(out, probe))
        steps.update()
        written.extend(_demo_prefilter(out, probe))
        steps.update()
        written.extend(_demo_render(out))
        steps.update()
    print(dielectric.to_markdown())
    print("Files:")
    for p in written:
        print(f"  {p}")
    print(f"fresnelfit demo: results written to {out.resolve()}")
    return 0
