"""Make the README's rendering figures (``docs/images/*.png``).

    python docs/make_figures.py

* ``shading.png``: a real HDR probe (``courtyard.exr``, shipped in ``tests/data/envmaps``) lighting
  a glossy coated sphere with exact Fresnel, the same with Schlick's, their difference x 10, and
  a gold mirror torus (exact conductor Fresnel), each rendered by ``fresnelfit.render`` at 160^2
  with 4 x 4 samples per pixel (lighting: the probe as a 6 x 64^2 cube and its prefiltered
  chain; background: the probe itself).
* ``room_cube.png``, ``room_dual_paraboloid.png``: ``data_synth.room`` baked from a reflector's
  centre (0.5, -0.5, 0.3) into a 6 x 128^2 cube map and a 2 x 128^2 dual-paraboloid map by
  ``fresnelfit.render`` (render to texture with the JAX rasterizer).
* ``mitsuba.png``: the Mitsuba 3 comparison of ``tests/test_mitsuba.py``: top row Mitsuba's mirror
  sphere and plastic sphere (kd = 0.5), middle row fresnelfit's, bottom row |difference| x 10.

Every image is tone-mapped with the same exposure and the sRGB curve (``fresnelfit.io.write_png``).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from fresnelfit import camera as C
from fresnelfit import envmap as E
from fresnelfit import fresnel, lighting, mesh, render, shading
from fresnelfit import io as fio

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "images"


def shading_figure() -> np.ndarray:
    probe = fio.read_envmap(ROOT / "tests" / "data" / "envmaps" / "courtyard.exr")
    # Lighting from the probe as a 6 x 64^2 cube with its prefiltered chain (exact lobes over
    # every texel of the full probe per sample would take minutes); the background is the probe.
    cube = E.resample(probe, "cube", 64)
    env = lighting.Environment(
        cube, irradiance=lighting.SHIrradiance(8), specular=lighting.ChainPhong()
    )
    cam = C.Camera.look_at((0.0, 0.3, 3.2), (0, 0, 0), fov_y=math.radians(40), near=0.5, far=20)
    res, k = (160, 160), 4
    sphere = mesh.uv_sphere(48, 96)

    def draw(geometry, material):
        scene = render.Scene(geometry, shading.Coated(material, env))
        return np.asarray(render.render(scene, cam, res, supersample=k, background=probe))

    glossy = dict(kd=[0.55, 0.12, 0.08], ks=1.0, exponent=200.0)
    exact = draw(sphere, shading.Material(**glossy, fresnel=fresnel.Dielectric(1.5)))
    schlick = draw(sphere, shading.Material(**glossy, fresnel=fresnel.Schlick.from_ior(1.5)))
    torus = mesh.torus(0.75, 0.3, 96, 48)
    gold = fresnel.Conductor([0.143, 0.374, 1.442], [3.983, 2.385, 1.603])
    mirror = draw(torus, shading.Material(0.0, 1.0, None, gold))
    return np.concatenate([exact, schlick, 10 * np.abs(exact - schlick), mirror], axis=1)


def _refs():
    """``tests/reference/make_mitsuba_refs.py``, which defines the references' scene."""
    if str(ROOT / "tests") not in sys.path:
        sys.path.insert(0, str(ROOT / "tests"))
    from reference import make_mitsuba_refs

    return make_mitsuba_refs


def mitsuba_figure() -> np.ndarray:
    data = ROOT / "tests" / "data" / "mitsuba"
    meta = json.loads((data / "scenes.json").read_text())
    cam, res, sphere, env_map = _refs().fresnelfit_view(meta, data)
    env = lighting.Environment(env_map, irradiance=lighting.BruteIrradiance())
    ours = []
    for shader, k in (
        (shading.Coated(shading.Material(0.0, 1.0, None, fresnel.ConstantFresnel(1.0)), env), 16),
        (shading.Plastic(shading.Material(0.5, 1.0, None, fresnel.Dielectric(1.5)), env), 4),
    ):
        scene = render.Scene(sphere, shader)
        ours.append(np.asarray(render.render(scene, cam, res, supersample=k, background=env_map)))
    theirs = [fio.read_exr(data / f"{n}.exr")[0][..., :3] for n in ("mirror", "plastic")]
    rows = [theirs, ours, [10 * np.abs(a - b) for a, b in zip(theirs, ours, strict=True)]]
    return np.concatenate([np.concatenate(r, axis=1) for r in rows], axis=0)


def room_figures() -> list[Path]:
    import data_synth

    room = data_synth.room(tessellation=8)
    centre = (0.5, -0.5, 0.3)
    cube = render.render_cube(room.scene, centre, 128)
    paraboloid = render.render_dual_paraboloid(room.scene, centre, 128)
    return [
        fio.write_preview(OUT / "room_cube.png", cube),
        fio.write_preview(OUT / "room_dual_paraboloid.png", paraboloid),
    ]


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for path in room_figures():
        print(path)
    print(fio.write_png(OUT / "shading.png", shading_figure(), exposure=0.0))
    print(fio.write_png(OUT / "mitsuba.png", mitsuba_figure(), exposure=1.0))


if __name__ == "__main__":
    main()
