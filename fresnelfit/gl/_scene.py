"""A :class:`fresnelfit.render.Scene` on a GL context and one draw of it: the base of
:class:`fresnelfit.gl.render.GLRenderer`.

:class:`SceneDrawer` uploads the mesh (positions, normals, the attributes as 4 floats, the
faces), checks the scene's shader (the default one, or a ``Coated``/``Plastic`` through
:class:`~fresnelfit.gl.shading.GLShading`) and the background (a constant or a
:class:`~fresnelfit.envmap.CubeMap` as a ``samplerCube``), builds the programs of each kind of
view (``"camera"``, ``"paraboloid"``, ``"background"``, once each) and draws the background
and the scene into a :class:`~fresnelfit.gl.framebuffer.RenderTarget` with the view's
uniforms (:meth:`SceneDrawer._draw`).  Which views there are is :mod:`fresnelfit.gl.render`'s.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .. import envmap as _envmap
from .. import lighting as _lighting
from .. import render as _render
from .. import shading as _shading
from ..render.shaded import _shader_name
from ._cubemap import GLCubeMap
from ._gl import (
    GL_CLIP_DISTANCE0,
    VERTEX_FULLSCREEN,
    Releasable,
    _build_program,
    _check_context,
    _cube_bindings_kept,
    _drawing_into,
    _is_live,
    _set_enabled,
)
from .context import check_gl_error
from .framebuffer import RenderTarget, check_no_feedback
from .shaders import assemble_shader, load_shader_source
from .shading import GLShading

if TYPE_CHECKING:
    import moderngl

__all__ = ["SceneDrawer"]

# The vertex stage's inputs and outputs: the position (world), normal and attributes.
_VERTEX_IO = """
in vec3 in_position;
in vec3 in_normal;
in vec4 in_attributes;
out vec3 v_position;
out vec3 v_normal;
out vec4 v_attributes;
void pass_vertex() {
    v_position = in_position;
    v_normal = in_normal;
    v_attributes = in_attributes;
}
"""

_VERTEX_CAMERA = (
    _VERTEX_IO
    + """
uniform mat4 world_to_clip;
void main() {
    gl_Position = world_to_clip * vec4(in_position, 1.0);
    pass_vertex();
}
"""
)

_VERTEX_PARABOLOID = (
    _VERTEX_IO
    + """
uniform vec3 center;
uniform int layer;
uniform float near;
uniform float far;
void main() {
    float rim;
    vec4 clip = paraboloid_clip(in_position - center, layer, near, far, rim);
    clip.y = -clip.y;  // window row i = texel row i (t increasing)
    gl_Position = clip;
    gl_ClipDistance[0] = rim;
    pass_vertex();
}
"""
)

# The view direction: -ray for a camera, toward the centre for a reflection map.
_FRAGMENT_COMMON = """
uniform int view_mode;        // 0: camera (-ray), 1: toward `eye`
uniform vec3 eye;
uniform mat4 inverse_projection;
uniform mat3 eye_to_world;
uniform vec2 viewport;
in vec3 v_position;
in vec3 v_normal;
in vec4 v_attributes;
out vec4 out_value;
vec3 camera_ray() {
    vec2 ndc = 2.0 * gl_FragCoord.xy / viewport - 1.0;
    vec4 a = inverse_projection * vec4(ndc, -1.0, 1.0);
    vec4 b = inverse_projection * vec4(ndc, 1.0, 1.0);
    return normalize(eye_to_world * (b.xyz / b.w - a.xyz / a.w));
}
vec3 view_direction() {
    if (view_mode == 0) return -camera_ray();
    vec3 d = eye - v_position;
    return dot(d, d) > 0.0 ? normalize(d) : vec3(0.0, 0.0, 1.0);
}
"""

_FRAGMENT_ATTRIBUTES = """
void main() {
    out_value = v_attributes;
}
"""

_FRAGMENT_SHADED = """
void main() {
    vec3 v = view_direction();
    vec3 n = dot(v_normal, v_normal) > 0.0 ? normalize(v_normal) : v;
    out_value = shade(n, v);
}
"""

# The background along each sample's ray: camera rays, or a paraboloid texel's direction.
_FRAGMENT_BACKGROUND = """
uniform samplerCube background;
uniform mat3 world_to_map;
uniform int ray_mode;  // 0: camera ray, 1: paraboloid texel direction of `layer`
uniform int layer;
void main() {
    vec3 ray;
    if (ray_mode == 0) {
        ray = camera_ray();
    } else {
        ray = paraboloid_direction(gl_FragCoord.xy / viewport, layer);
    }
    out_value = textureLod(background, world_to_map * ray, 0.0);
}
"""


def _mat(m) -> bytes:
    """A 4x4 or 3x3 matrix as GLSL's column-major float32 bytes."""
    return np.asarray(m, np.float32).T.tobytes()


def _channels_of(scene) -> int:
    if isinstance(scene.shader, _shading.AbstractShader):
        return scene.shader.environment.channels
    return scene.attributes.shape[1]


def _check_background(background, channels: int):
    """``("constant", [4] float32)`` or ``("map", CubeMap)``."""
    if isinstance(background, _lighting.Environment):
        background = background.map
    if isinstance(background, _envmap.AbstractEnvMap):
        if not isinstance(background, _envmap.CubeMap):
            raise ValueError(
                "a GL background map must be a CubeMap (sampled as a samplerCube); got "
                f"{type(background).__name__}"
            )
        if background.channels != channels:
            raise ValueError(
                f"the background map has {background.channels} channels; the scene has {channels}"
            )
        return "map", background
    bg = np.asarray(background, np.float64)
    if bg.ndim > 1 or (bg.ndim == 1 and bg.shape[0] not in (1, channels)):
        raise ValueError(
            f"background must be a scalar, [{channels}] or a CubeMap for GL; got shape "
            f"{list(bg.shape)}"
        )
    if not np.all(np.isfinite(bg)):
        raise ValueError("background must be finite")
    out = np.zeros(4, np.float32)
    out[:channels] = np.broadcast_to(bg.reshape(-1), (channels,))
    return "constant", out


class SceneDrawer(Releasable):
    """A :class:`fresnelfit.render.Scene` uploaded to GL once, drawn into render targets.

    **Arguments:** as :class:`fresnelfit.gl.render.GLRenderer`, which adds the views.
    """

    def __init__(
        self,
        ctx: moderngl.Context,
        scene,
        *,
        background=0.0,
        environment=None,
        cull_backfaces: bool = False,
    ):
        _check_context(ctx)
        if not isinstance(scene, _render.Scene):
            raise TypeError(f"scene must be a fresnelfit.render.Scene; got {type(scene).__name__}")
        shaded = isinstance(scene.shader, _shading.AbstractShader)
        if not shaded and scene.shader is not _render.scene.default_shader:
            raise TypeError(
                "GL renders the default shader (the scene's attributes) and fresnelfit.shading "
                f"shaders only; {_shader_name(scene.shader)} has no GL counterpart"
            )
        if not shaded and not 1 <= scene.attributes.shape[1] <= 4:
            raise ValueError(
                f"GL renders 1 to 4 attribute channels; the scene has {scene.attributes.shape[1]}"
            )
        self.ctx, self.scene = ctx, scene
        self.channels = _channels_of(scene)
        self.cull_backfaces = bool(cull_backfaces)
        self._bg_kind, bg = _check_background(background, self.channels)
        self._owned: list = []
        self._programs: dict[str, moderngl.Program] = {}
        self._vaos: dict[str, moderngl.VertexArray] = {}
        check_gl_error(ctx, "was pending before uploading a scene (left by earlier GL work)")
        try:
            self._shading = (
                GLShading(ctx, scene.shader, environment=environment) if shaded else None
            )
            if self._shading is not None:
                self._owned.append(self._shading)
            if environment is not None and not shaded:
                raise ValueError("environment= needs a scene with a fresnelfit.shading shader")
            self._bg_cube = None
            if self._bg_kind == "map":
                self._bg_cube = GLCubeMap(ctx, np.asarray(bg.faces))
                self._owned.append(self._bg_cube)
                self._bg_rotation = np.asarray(bg.rotation, np.float64)
            else:
                self._bg_colour = bg
            self._upload()
            check_gl_error(ctx, "while uploading a scene")
        except BaseException:
            self.release()
            raise

    # ---------------------------------------------------------------------------------------

    @property
    def sampled_textures(self) -> tuple:
        """The textures this renderer's draws sample (for the feedback-loop check)."""
        out = []
        if self._shading is not None:
            out.extend(self._shading.textures)
        if self._bg_cube is not None:
            out.append(self._bg_cube._texture)
        return tuple(out)

    def _upload(self) -> None:
        ctx, mesh = self.ctx, self.scene.mesh
        v = np.asarray(mesh.vertices, np.float32)
        normals = np.zeros_like(v) if mesh.normals is None else np.asarray(mesh.normals, np.float32)
        attributes = np.zeros((v.shape[0], 4), np.float32)
        if self.scene.attributes is not None:
            a = np.asarray(self.scene.attributes, np.float32)
            attributes[:, : a.shape[1]] = a
        faces = np.ascontiguousarray(np.asarray(mesh.faces), np.uint32)
        self.face_count = faces.shape[0]
        self._buffers = []
        for data in (v, normals, attributes, faces):
            buf = ctx.buffer(np.ascontiguousarray(data).tobytes())
            self._owned.append(buf)
            self._buffers.append(buf)

    def _program(self, kind: str) -> tuple[moderngl.Program, moderngl.VertexArray]:
        """``kind``: ``camera`` or ``paraboloid`` (the scene), ``background``."""
        if kind in self._programs:
            return self._programs[kind], self._vaos[kind]
        ctx = self.ctx
        common = load_shader_source("paraboloid.glsl") + _FRAGMENT_COMMON
        if kind == "background":
            vertex = assemble_shader(VERTEX_FULLSCREEN)
            fragment = assemble_shader(common + _FRAGMENT_BACKGROUND)
        else:
            source = _VERTEX_CAMERA if kind == "camera" else _VERTEX_PARABOLOID
            vertex = assemble_shader(source, ("paraboloid.glsl",))
            if self._shading is None:
                fragment = assemble_shader(common + _FRAGMENT_ATTRIBUTES)
            else:
                fragment = self._shading.fragment_shader(common + _FRAGMENT_SHADED)
        program = _build_program(
            ctx, f"GL rendering ({kind})", vertex_shader=vertex, fragment_shader=fragment
        )
        self._owned.append(program)
        if kind == "background":
            vao = ctx.vertex_array(program, [])
        else:
            vbo, nbo, abo, ibo = self._buffers
            content = [
                (buf, fmt, name)
                for buf, fmt, name in (
                    (vbo, "3f", "in_position"),
                    (nbo, "3f", "in_normal"),
                    (abo, "4f", "in_attributes"),
                )
                if name in program
            ]
            vao = ctx.vertex_array(program, content, index_buffer=ibo, index_element_size=4)
        self._owned.append(vao)
        self._programs[kind], self._vaos[kind] = program, vao
        return program, vao

    @staticmethod
    def _set(program, name: str, value) -> None:
        if name not in program:
            return  # optimized away
        if isinstance(value, bytes):
            program[name].write(value)
        else:
            program[name].value = value

    def _view_uniforms(
        self,
        program,
        *,
        world_to_clip=None,
        projection=None,
        view=None,
        eye=None,
        size=(1, 1),
        layer=0,
        near=0.01,
        far=100.0,
        center=None,
    ) -> None:
        h, w = size
        self._set(program, "viewport", (float(w), float(h)))
        if world_to_clip is not None:
            self._set(program, "world_to_clip", _mat(world_to_clip))
        if projection is not None:
            self._set(program, "inverse_projection", _mat(np.linalg.inv(projection)))
            self._set(program, "eye_to_world", _mat(np.asarray(view)[:3, :3].T))
        self._set(program, "view_mode", 0 if eye is None else 1)
        if eye is not None:
            self._set(program, "eye", tuple(float(x) for x in eye))
        if center is not None:
            self._set(program, "center", tuple(float(x) for x in center))
            self._set(program, "near", float(near))
            self._set(program, "far", float(far))
        self._set(program, "layer", int(layer))

    def _draw(self, target: RenderTarget, kind: str, **view) -> None:
        """Clear ``target``, draw the background and the scene into it (views as uniforms)."""
        import moderngl

        ctx = self.ctx
        check_no_feedback(target.attached_texture, self.sampled_textures, "this draw")
        check_gl_error(ctx, "was pending before drawing a scene (left by earlier GL work)")
        colour = self._bg_colour if self._bg_kind == "constant" else np.zeros(4, np.float32)
        # Texture units 0 (shading) and 1 (background): their cube bindings are restored after.
        with (
            _cube_bindings_kept(),
            _drawing_into(
                ctx,
                target.fbo,
                depth_test=True,
                cull_backfaces=self.cull_backfaces and kind == "camera",
            ),
        ):
            target.fbo.viewport = (0, 0, target.width, target.height)
            target.fbo.clear(*(float(c) for c in colour), depth=1.0)
            if self._bg_kind == "map":
                program, vao = self._program("background")
                self._view_uniforms(program, **view)
                self._set(program, "ray_mode", 1 if kind == "paraboloid" else 0)
                self._set(program, "world_to_map", _mat(self._bg_rotation.T))
                self._set(program, "background", 1)
                self._bg_cube._texture.use(1)
                self._bg_cube._set_filter("linear")
                ctx.disable(moderngl.DEPTH_TEST)
                vao.render(vertices=3)  # no depth test: the depth buffer stays at 1
                ctx.enable(moderngl.DEPTH_TEST)
            program, vao = self._program(kind)
            self._view_uniforms(program, **view)
            if self._shading is not None:
                self._shading.apply(program, unit=0)
            _set_enabled(GL_CLIP_DISTANCE0, kind == "paraboloid")
            try:
                vao.render(moderngl.TRIANGLES, vertices=3 * self.face_count)
            finally:
                _set_enabled(GL_CLIP_DISTANCE0, False)
            ctx.finish()
        check_gl_error(ctx, f"while drawing {self.face_count} triangles ({kind})")

    def _check_live(self) -> None:
        if not self._buffers or not _is_live(self._buffers[0]):
            raise ValueError(f"this {type(self).__name__} has been released")

    def release(self) -> None:
        """Release every GL object this renderer made (idempotent)."""
        while self._owned:
            obj = self._owned.pop()
            obj.release()
