"""fresnelfit._programs: compiled programs a later process runs without tracing them again.

The cross-process cases run fresh interpreters on one cache folder: the first compiles and
saves, the second must load (no compilation at all) and give bit-identical results, which are
also those of plain ``equinox.filter_jit``.  The in-process cases check what must *not* be kept
(traced calls, code from outside the package) and what the hash must tell apart.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fresnelfit import _programs, camera, fresnel, lighting, mesh, render, shading

# A 24^2 render of a coated sphere under a constant cube map: the rasterizer's programs,
# the camera's and the shader's, all through fresnelfit._programs.  The child counts the
# programs it compiled (Program._compile) and prints the image.
CHILD = r"""
import json, sys
import numpy as np
from fresnelfit import _programs, camera, envmap, fresnel, lighting, mesh, render, shading
compiled = []
original = _programs.Program._compile
def counting(self, folder, key, *args):
    compiled.append(key)
    return original(self, folder, key, *args)
_programs.Program._compile = counting
cube = envmap.CubeMap(np.full((6, 4, 4, 3), 0.5, np.float32) * np.arange(1, 4))
env = lighting.Environment(cube)
m = shading.Material(0.3, 1.0, 20.0, fresnel.Dielectric(1.5))
scene = render.Scene(mesh.uv_sphere(8, 16), shading.Coated(m, env))
cam = camera.Camera.look_at((0.3, 0.4, 2.5), (0, 0, 0), (0, 1, 0), 0.8, 1.0, 0.1, 10.0)
image = np.asarray(render.render(scene, cam, (24, 24)))
print(json.dumps({"compiled": compiled, "image": image.tolist()}))
"""


def _child(folder) -> dict:
    """The child's output with the cache in ``folder`` (``"off"``: no cache, so every program
    is plain ``equinox.filter_jit``)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env["FRESNELFIT_CACHE_DIR"] = str(folder)
    out = subprocess.run(
        [sys.executable, "-c", CHILD], capture_output=True, text=True, env=env, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_later_process_loads_the_programs_and_gets_the_same_image(tmp_path):
    first = _child(tmp_path)
    names = {k.partition("-")[0] for k in first["compiled"]}
    assert {"_project", "_rasterize", "_fragments", "_ray_directions", "image_program"} <= names
    saved = {p.stem for p in (tmp_path / "programs").glob("*.jaxprog")}
    assert set(first["compiled"]) <= saved  # every program compiled here was saved
    second = _child(tmp_path)
    assert second["compiled"] == []  # nothing traced or compiled: all loaded
    # Bit for bit: the same executables, and the same as equinox.filter_jit's.
    assert second["image"] == first["image"]
    plain = _child("off")
    assert plain["compiled"] == [] and plain["image"] == first["image"]
    assert np.asarray(first["image"]).std() > 0  # a picture, not a constant


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setenv("FRESNELFIT_CACHE_DIR", str(tmp_path))
    return tmp_path / "programs"


def _cam():
    return camera.Camera.look_at((0.2, 0.3, 3.0), (0, 0, 0), (0, 1, 0), 0.8, 1.0, 0.1, 10.0)


def test_an_eager_call_is_saved_and_equals_filter_jit(folder):
    cam, points = _cam(), np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    out = camera._project(cam, jnp.asarray(points))
    assert len(list(folder.glob("_project-*.jaxprog"))) == 1
    np.testing.assert_array_equal(out, camera._project.jitted(cam, jnp.asarray(points)))
    # Another shape or dtype is another program (the hash holds the shapes).
    camera._project(cam, jnp.asarray(points[:3]))
    assert len(list(folder.glob("_project-*.jaxprog"))) == 2


def test_traced_calls_and_disable_jit_are_not_kept(folder):
    cam = _cam()
    points = jnp.ones((4, 3), jnp.float32)
    f = lambda p: jnp.sum(camera._project(cam, p))  # noqa: E731
    g = jax.grad(f)(points)
    j = jax.jit(f)(points)
    v = jax.vmap(lambda p: camera._project(cam, p))(points[:, None, :])
    with jax.disable_jit():
        d = camera._project(cam, points)
    assert not list(folder.glob("_project-*"))  # (the camera's own were made eagerly)
    np.testing.assert_allclose(j, f(points), rtol=1e-6)  # float32 sums in another order
    assert g.shape == (4, 3) and v.shape == (4, 1, 4)
    np.testing.assert_allclose(d, camera._project(cam, points), rtol=1e-6)


def _user_shader(inputs):  # a function of this test module: its code is not in the hash
    return jnp.broadcast_to(inputs.position[..., :1] * 0 + 0.25, inputs.position.shape)


def test_static_arguments_from_other_modules_are_not_kept(folder):
    scene = render.Scene(mesh.uv_sphere(6, 12), _user_shader)
    image = render.render(scene, _cam(), (16, 16))
    assert not list(folder.glob("image_program-*"))  # the shader is user code: filter_jit
    assert list(folder.glob("_rasterize-*"))  # the rest is the package's
    assert float(jnp.max(image)) == pytest.approx(0.25)
    # A lambda (no name to hash it by) is not kept either, and still renders.
    scene = render.Scene(mesh.uv_sphere(6, 12), lambda i: jnp.ones_like(i.position))
    assert float(jnp.max(render.render(scene, _cam(), (16, 16)))) == 1.0
    assert not list(folder.glob("image_program-*"))


def test_only_package_functions_can_be_programs():
    with pytest.raises(ValueError, match="module-level functions of fresnelfit"):
        _programs.jit(_user_shader)


def test_static_bytes_depend_on_values_alone():
    # The same dictionary built in two orders, with equal strings that are distinct objects,
    # rebuilt by JAX as a call's static arguments are.
    a = {"kd": None, "ior": None, "name": "ab" + str(len("cd"))}
    b = {"name": "".join(["ab", "2"]), "ior": None, "kd": None}

    def canonical(d):
        leaves, tree = jax.tree.flatten(d)
        return tree.unflatten(leaves)

    assert _programs._static_bytes(canonical(a)) == _programs._static_bytes(canonical(b))
    c = canonical({**a, "name": "ab3"})
    assert _programs._static_bytes(c) != _programs._static_bytes(canonical(a))
    # Where the arrays are is part of it: an optional field that holds the array, or the other.
    marked = lambda *x: _programs._static_bytes(canonical(x))  # noqa: E731
    assert marked(_programs._ARRAY, None) != marked(None, _programs._ARRAY)


def test_keys_do_not_depend_on_the_process(tmp_path):
    """Hash seeds and object addresses differ between processes (a bound method's function,
    set orders): the keys of the same calls must not."""
    code = (
        "import numpy as np, fresnelfit._programs as P\n"
        "from fresnelfit import envmap\n"
        "keys = []\n"
        "k = P.Program._key\n"
        "P.Program._key = lambda self, *a: keys.append(k(self, *a)) or keys[-1]\n"
        "m = envmap.LatLong(np.ones((4, 8, 3), np.float32))\n"
        "envmap.resample(m, 'cube', 4)\n"
        "print(sorted(keys))\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env["FRESNELFIT_CACHE_DIR"] = str(tmp_path)
    runs = []
    for seed in ("1", "2"):
        env["PYTHONHASHSEED"] = seed
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
        )
        runs.append(out.stdout.strip().splitlines()[-1])
    # (the second run loads what the first saved, but makes its keys to find them)
    assert runs[0] == runs[1]
    assert "_tabulate_jit" in runs[0]


def test_the_key_tells_configurations_and_variables_apart(folder, monkeypatch):
    prog, cam = camera._project, _cam()
    leaves, treedef = jax.tree.flatten(((cam, jnp.ones((3, 3), jnp.float32)), {}))
    avals = tuple(_programs._aval(x) for x in leaves)
    static = treedef.unflatten([_programs._ARRAY] * len(leaves))

    def key(avals=avals):
        return prog._key(avals, _programs._tracing_config(), static)

    base = key()
    assert key() == base
    assert key((*avals[:-1], _programs._aval(jnp.ones((3, 3), jnp.bfloat16)))) != base
    monkeypatch.setenv("FRESNELFIT_MEMORY_LIMIT", "1G")
    assert key() != base
    monkeypatch.delenv("FRESNELFIT_MEMORY_LIMIT")
    with jax.default_matmul_precision("highest"):
        assert key() != base
    assert key() == base


def test_a_damaged_or_foreign_file_is_compiled_again(folder):
    cam, points = _cam(), jnp.ones((2, 3), jnp.float32)
    camera._project(cam, points)
    (path,) = folder.glob("_project-*.jaxprog")
    key, arrays = path.stem, jax.tree.leaves((cam, points))
    assert _programs._load(folder, key, arrays) is not None
    data = path.read_bytes()
    # Truncated, a byte flipped in the program (the checksum), not a program file, empty.
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0xFF
    for damaged in (data[: len(data) // 2], bytes(flipped), b"not a program", b""):
        path.write_bytes(damaged)
        assert _programs._load(folder, key, arrays) is None
    # Another format version, even with a valid checksum.
    meta = json.dumps({"format": _programs.FORMAT + 1, "key": key, "output": None}).encode()
    path.write_bytes(_programs._pack(meta, b"x"))
    assert _programs._load(folder, key, arrays) is None
    # A new process (here: a program with an empty memory) compiles it again and replaces it.
    camera._project._memory.clear()
    camera._project._last = None
    np.testing.assert_array_equal(camera._project(cam, points), camera._project.jitted(cam, points))
    assert _programs._load(folder, key, arrays) is not None


def test_fit_steps_are_kept(folder):
    """The fit's compiled steps hash (their solver state passes as arrays; its parameters
    pickle by name), so a later process runs them without tracing."""
    from fresnelfit import envmap, fit

    cube = envmap.CubeMap(np.full((6, 4, 4, 3), 0.5, np.float32))
    env = lighting.Environment(cube)
    sphere = mesh.uv_sphere(8, 16)
    truth = shading.Material(0.35, 1.0, 30.0, fresnel.Dielectric(1.6))
    image = render.render(render.Scene(sphere, shading.Coated(truth, env)), _cam(), (16, 16))
    guess = shading.Material(0.45, 1.0, 30.0, fresnel.Dielectric(1.6))
    fit.fit(image, sphere, _cam(), env, guess, free=("kd",), max_steps=3)
    names = {p.name.partition("-")[0] for p in folder.glob("*.jaxprog")}
    assert {"_init", "_step", "_terms", "_images"} <= names


def test_warm_has_the_program_ready_without_running_it(folder):
    """``warm`` (which a fit calls on another thread for the programs it needs after the
    solve) compiles and keeps the program; the later call then compiles nothing."""
    cam, points = _cam(), jnp.ones((7, 3), jnp.float32)
    camera._project.warm(cam, points)
    assert len(list(folder.glob("_project-*.jaxprog"))) == 1
    held = camera._project._cache_size()
    out = camera._project(cam, points)
    assert camera._project._cache_size() == held
    np.testing.assert_array_equal(out, camera._project.jitted(cam, points))
