"""Make the README's Fresnel-model bias study (``docs/images/model_bias.png`` and
``docs/model_bias.md``).

    python docs/make_bias_study.py

:func:`fresnelfit.studies.bias.model_bias` over IORs 1.1 to 3.0 and exponents 16 and 128: a
sphere (``uv_sphere(32, 64)``, 48^2) under the bundled probe as a 6 x 16^2 cube (exact Phong
sums), kd = 0.3, each image fitted from IOR 1.5, exponent 40, kd 0.5 with the Fresnel
parameter, exponent and kd free.
"""

from __future__ import annotations

import warnings
from pathlib import Path

from fresnelfit import envmap, lighting
from fresnelfit import io as fio
from fresnelfit.studies.bias import model_bias

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fio.NegativeRadianceWarning)
        probe = fio.read_envmap(ROOT / "fresnelfit" / "data" / "courtyard.exr")
    env = lighting.Environment(envmap.resample(probe, "cube", 16, supersample=2))
    study = model_bias(env)
    (ROOT / "docs" / "images").mkdir(parents=True, exist_ok=True)
    study.plot(ROOT / "docs" / "images" / "model_bias.png")
    (ROOT / "docs" / "model_bias.md").write_text(study.to_markdown())
    print(study.to_markdown())


if __name__ == "__main__":
    main()
