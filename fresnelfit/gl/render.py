"""Scenes rendered by OpenGL: the GL reference for :mod:`fresnelfit.render`.

The same :class:`fresnelfit.render.Scene` (mesh, shader, attributes) is drawn by GL, from a
camera (:func:`render`), into the six faces of a cube map from a reflector's centre
(:func:`render_cube`) and into a dual-paraboloid map with the lecture's paraboloid transform in a
vertex shader (:func:`render_dual_paraboloid`).  Results are NumPy arrays in fresnelfit's
conventions (row 0 at the top of a camera image; cube faces in GL order with texel row ``i`` at
``t = (i + 1/2) / N``; paraboloid halves front then back), so they compare with the JAX results
with no flips.

    ctx = fresnelfit.gl.create_context()
    image = fresnelfit.gl.render.render(ctx, scene, camera, (H, W), supersample=2)
    faces = fresnelfit.gl.render.render_cube(ctx, scene, centre, 256, method="fbo")
    faces = fresnelfit.gl.render.render_cube(ctx, scene, centre, 256, method="copy")
    halves = fresnelfit.gl.render.render_dual_paraboloid(ctx, scene, centre, 256)

    with fresnelfit.gl.render.GLRenderer(ctx, scene) as r:  # upload once, draw many times
        cube = r.render_cube_texture(centre, 256, mipmaps=True)  # a moderngl.TextureCube
        with GLRenderer(ctx, mirror_scene, environment=cube) as m:  # dynamic reflections
            image = m.render(camera, (H, W))

**Shading.**  The default shader (the scene's attributes, 1 to 4 channels) and the
:mod:`fresnelfit.shading` shaders (:class:`~fresnelfit.gl.shading.GLShading`: ``Coated``,
``Plastic``) have GL counterparts; other Python shaders do not (``TypeError``).  The view
direction is ``-ray`` for a camera (the ray through the sample, from the inverse projection of
its window position, as :meth:`fresnelfit.camera.Camera.ray_directions`) and the unit vector
toward the centre for the reflection maps; normals are interpolated and normalized per sample.
``background`` is a constant (scalar or ``[C]``) or a :class:`~fresnelfit.envmap.CubeMap`
(or an :class:`~fresnelfit.shading.Environment` of one) looked up along each sample's ray.
``supersample=k`` (camera views) draws ``kH x kW`` samples and averages each ``k x k`` block
(the box filter of :func:`fresnelfit.render.render`).

**The two render-to-texture methods** (``method=``, :meth:`GLRenderer.render_cube_texture`):

* ``"fbo"``: each face of a float32 cube texture is attached in turn to a framebuffer
  (``glFramebufferTexture2D`` with ``GL_TEXTURE_CUBE_MAP_POSITIVE_X + face``; see
  :class:`~fresnelfit.gl.framebuffer.RenderTarget`) and drawn into directly;
* ``"copy"``: each face is drawn into a 2D texture and copied into the cube face on the GPU
  (``glCopyTexSubImage2D``), one extra copy per face.

Both produce the same texels.  Face ``k`` is drawn with the view along the GL table's ``ma``,
``sc`` to the right and ``tc`` up in window coordinates, so that window row ``i`` lands in
texel row ``i`` (``t`` increasing), as GL's ``samplerCube`` reads it.  ``mipmaps=True``
generates the texture's mip chain (``glGenerateMipmap``: 2x2 box averages, as
``with_mipmaps(weighting="box")``).  Drawing into a texture the scene's shader or background
samples is a feedback loop: :func:`fresnelfit.gl.framebuffer.check_no_feedback` raises
``ValueError`` before the draw.

**Dual paraboloid.**  The vertex shader applies ``paraboloid_clip`` (``shaders/paraboloid.glsl``,
the lecture's transform, as :func:`fresnelfit.render.render_dual_paraboloid`) and clips the
rim with ``gl_ClipDistance[0]``; clip-space ``y`` is negated so that window row ``i`` is texel
row ``i``.

Every draw checks ``ctx.error`` before and after (raising
:class:`~fresnelfit.gl.context.GLError`), uses the depth test ``GL_LESS`` with float32 depth
and no other state (:func:`fresnelfit.gl.raster._drawing_into`), and restores the context's
settings, framebuffer and texture bindings afterwards.
"""

from __future__ import annotations

import contextlib
from typing import TYPE_CHECKING

import numpy as np

from .. import camera as _camera
from .. import envmap as _envmap
from .. import render as _render
from .. import shading as _shading
from .._validate import check_resolution
from .context import check_gl_error
from .envmap import _VERTEX_FULLSCREEN, GLCubeMap, _build_program
from .framebuffer import RenderTarget, check_no_feedback
from .fresnel import _check_context, _is_live
from .raster import _drawing_into
from .shaders import assemble_shader, load_shader_source
from .shading import GLShading

if TYPE_CHECKING:
    import moderngl

__all__ = ["METHODS", "GLRenderer", "render", "render_cube", "render_dual_paraboloid"]

#: Render-to-texture methods of :func:`render_cube`; the first is the default.
METHODS = ("fbo", "copy")

_VERTEX_CAMERA = """
uniform mat4 world_to_clip;
in vec3 in_position;
in vec3 in_normal;
in vec4 in_attributes;
out vec3 v_position;
out vec3 v_normal;
out vec4 v_attributes;
void main() {
    gl_Position = world_to_clip * vec4(in_position, 1.0);
    v_position = in_position;
    v_normal = in_normal;
    v_attributes = in_attributes;
}
"""

_VERTEX_PARABOLOID = """
uniform vec3 center;
uniform int layer;
uniform float near;
uniform float far;
in vec3 in_position;
in vec3 in_normal;
in vec4 in_attributes;
out vec3 v_position;
out vec3 v_normal;
out vec4 v_attributes;
void main() {
    float rim;
    vec4 clip = paraboloid_clip(in_position - center, layer, near, far, rim);
    clip.y = -clip.y;  // window row i = texel row i (t increasing)
    gl_Position = clip;
    gl_ClipDistance[0] = rim;
    v_position = in_position;
    v_normal = in_normal;
    v_attributes = in_attributes;
}
"""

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
    if isinstance(background, _shading.Environment):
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


def _box(image: np.ndarray, k: int) -> np.ndarray:
    if k == 1:
        return image
    h, w = image.shape[0] // k, image.shape[1] // k
    return image.reshape(h, k, w, k, *image.shape[2:]).mean(axis=(1, 3), dtype=np.float64)


class GLRenderer:
    """A :class:`fresnelfit.render.Scene` uploaded to GL once and drawn many times.

    **Arguments:** ``ctx``; ``scene``; ``background`` (keyword): a constant or a cube map
    (module docstring); ``environment``: a ``moderngl.TextureCube`` the scene's mirror shader
    samples instead of its own map (:class:`~fresnelfit.gl.shading.GLShading`);
    ``cull_backfaces`` (camera views only, as :func:`fresnelfit.raster.rasterize`).

    Methods: :meth:`render` (a camera view), :meth:`render_cube_texture` (into a cube texture,
    either method), :meth:`render_cube` (its faces read back), :meth:`render_dual_paraboloid`.
    Use as a context manager or call :meth:`release`.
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
        if not shaded and scene.shader is not _render._default_shader:
            raise TypeError(
                "GL renders the default shader (the scene's attributes) and fresnelfit.shading "
                f"shaders only; {_render._shader_name(scene.shader)} has no GL counterpart"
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
            vertex = assemble_shader(_VERTEX_FULLSCREEN)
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
            _drawing_into(ctx, target.fbo, self.cull_backfaces and kind == "camera"),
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
            _clip_distance(kind == "paraboloid")
            try:
                vao.render(moderngl.TRIANGLES, vertices=3 * self.face_count)
            finally:
                _clip_distance(False)
            ctx.finish()
        check_gl_error(ctx, f"while drawing {self.face_count} triangles ({kind})")

    # ---- camera views ----------------------------------------------------------------------

    def render(self, camera, resolution, *, supersample: int = 1) -> np.ndarray:
        """The scene seen by ``camera`` (a :class:`fresnelfit.camera.Camera`): float32
        ``[H, W, C]``, row 0 at the top; ``supersample`` as :func:`fresnelfit.render.render`."""
        self._check_live()
        _render._check_camera(camera)
        h, w = check_resolution(resolution)
        k = _render._check_supersample(supersample)
        view = np.asarray(camera.view, np.float64)
        projection = np.asarray(camera.projection, np.float64)
        with RenderTarget(self.ctx, (k * h, k * w)) as target:
            self._draw(
                target,
                "camera",
                world_to_clip=projection @ view,
                projection=projection,
                view=view,
                size=(k * h, k * w),
            )
            image = target.read()[::-1, :, : self.channels]  # window row 0 is the bottom
        return _box(image, k).astype(np.float32)

    # ---- cube maps -----------------------------------------------------------------------

    def render_cube_texture(
        self,
        center,
        resolution: int,
        *,
        near: float = 0.01,
        far: float = 100.0,
        method: str = "fbo",
        mipmaps: bool = False,
        into=None,
    ) -> moderngl.TextureCube:
        """Render the six faces from ``center`` into a float32 cube texture (GL face order,
        world-aligned: GLSL's ``texture(cube, d)`` is what a ray from ``center`` along ``d``
        sees) by ``method`` ``"fbo"`` or ``"copy"`` (module docstring); ``mipmaps=True`` then
        runs ``glGenerateMipmap``.  ``into``: an existing RGBA float32 cube texture of
        ``resolution`` texels to draw into (else a new one, which the caller releases).
        Raises ``ValueError`` for a feedback loop (``into`` sampled by this renderer)."""
        self._check_live()
        c = _render._check_center(center)
        _render._check_near_far(near, far)
        n = _render._check_size(resolution)
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}; got {method!r}")
        ctx = self.ctx
        if into is None:
            cube = ctx.texture_cube((n, n), 4, dtype="f4")
        else:
            if not _is_live(into) or tuple(into.size) != (n, n):
                raise ValueError(f"into must be a live {n}x{n} cube texture")
            cube = into
        check_no_feedback(cube, self.sampled_textures, "rendering into this cube texture")
        projection = np.asarray(_camera.perspective(np.pi / 2, 1.0, near, far), np.float64)
        try:
            with RenderTarget(ctx, n) as target:
                for face in range(6):
                    # GL's orientation of face k: fresnelfit's mirrored face view with eye y
                    # flipped (y = +tc), so that window row i is texel row i.
                    view = np.diag([1.0, -1.0, 1.0, 1.0]) @ _render._cube_face_view(face, c)
                    if method == "fbo":
                        target.attach_cube_face(cube, face)
                    self._draw(
                        target,
                        "camera",
                        world_to_clip=projection @ view,
                        projection=projection,
                        view=view,
                        size=(n, n),
                    )
                    if method == "copy":
                        target.copy_to_cube_face(cube, face)
                if method == "fbo":
                    target.attach_own_texture()
            if mipmaps:
                cube.build_mipmaps()
            check_gl_error(ctx, f"while rendering a {n}x{n} cube map ({method})")
        except BaseException:
            if into is None:
                cube.release()
            raise
        return cube

    def render_cube(self, center, resolution: int, **kw) -> np.ndarray:
        """:meth:`render_cube_texture` read back: float32 ``[6, N, N, C]`` (GL face order, row
        ``i`` at ``t = (i + 1/2) / N``), or with ``mipmaps=True`` a list of such arrays, one per
        mip level (``[6, N >> l, N >> l, C]``)."""
        mipmaps = kw.get("mipmaps", False)
        cube = self.render_cube_texture(center, resolution, **kw)
        try:
            levels = read_cube(cube, self.channels, all_levels=mipmaps)
        finally:
            if kw.get("into") is None:
                cube.release()
        return levels if mipmaps else levels[0]

    # ---- dual paraboloid -----------------------------------------------------------------

    def render_dual_paraboloid(
        self, center, resolution: int, *, near: float = 0.01, far: float = 100.0
    ) -> np.ndarray:
        """The lecture's dual-paraboloid map from ``center``: float32 ``[2, N, N, C]`` (front,
        back; row ``i`` at ``t = (i + 1/2) / N``), as
        :func:`fresnelfit.render.render_dual_paraboloid`."""
        self._check_live()
        c = _render._check_center(center)
        _render._check_near_far(near, far)
        n = _render._check_size(resolution)
        halves = []
        with RenderTarget(self.ctx, n) as target:
            for layer in (0, 1):
                self._draw(
                    target,
                    "paraboloid",
                    eye=c,
                    center=c,
                    layer=layer,
                    near=near,
                    far=far,
                    size=(n, n),
                )
                halves.append(target.read()[:, :, : self.channels])
        return np.stack(halves)

    # ---------------------------------------------------------------------------------------

    def _check_live(self) -> None:
        if not self._buffers or not _is_live(self._buffers[0]):
            raise ValueError("this GLRenderer has been released")

    def release(self) -> None:
        """Release every GL object this renderer made (idempotent)."""
        while self._owned:
            obj = self._owned.pop()
            obj.release()

    def __enter__(self) -> GLRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


@contextlib.contextmanager
def _cube_bindings_kept(units=(0, 1)):
    """Restore the active texture unit and the cube-map bindings of ``units`` on exit."""
    import ctypes

    from .raster import _get_ints, _gl

    active = _get_ints(0x84E0)[0]  # GL_ACTIVE_TEXTURE
    select = _gl("glActiveTexture", None, ctypes.c_uint)
    bind = _gl("glBindTexture", None, ctypes.c_uint, ctypes.c_uint)
    bound = []
    for unit in units:
        select(0x84C0 + unit)  # GL_TEXTURE0 + unit
        bound.append(_get_ints(0x8514)[0])  # GL_TEXTURE_BINDING_CUBE_MAP
    select(active)
    try:
        yield
    finally:
        for unit, glo in zip(units, bound, strict=True):
            select(0x84C0 + unit)
            bind(0x8513, glo)  # GL_TEXTURE_CUBE_MAP
        select(active)


def _clip_distance(on: bool) -> None:
    from .raster import _set_enabled

    _set_enabled(0x3000, on)  # GL_CLIP_DISTANCE0


def read_cube(cube, channels: int = 4, *, all_levels: bool = False) -> list[np.ndarray]:
    """A float32 cube texture's faces: ``[6, N, N, channels]`` per mip level (level 0 only
    unless ``all_levels``), texel row ``i`` at ``t = (i + 1/2) / N``."""
    import ctypes

    from .envmap import _GL_FLOAT, _GL_FORMATS, _GL_TEXTURE_CUBE_MAP_POSITIVE_X
    from .raster import _gl

    n = cube.size[0]
    levels = (n.bit_length()) if all_levels else 1
    out = []
    get_image = _gl(
        "glGetTexImage",
        None,
        ctypes.c_uint,
        ctypes.c_int,
        ctypes.c_uint,
        ctypes.c_uint,
        ctypes.c_void_p,
    )
    cube.use(0)
    for level in range(levels):
        side = max(1, n >> level)
        faces = np.empty((6, side, side, 4), np.float32)
        for k in range(6):
            get_image(
                _GL_TEXTURE_CUBE_MAP_POSITIVE_X + k,
                level,
                _GL_FORMATS[4],
                _GL_FLOAT,
                faces[k].ctypes.data,
            )
        out.append(faces[..., :channels].copy())
    return out


# --------------------------------------------------------------------------------------------
# One-shot API


def render(ctx, scene, camera, resolution, *, supersample=1, background=0.0, cull_backfaces=False):
    """GL's :func:`fresnelfit.render.render`: float32 ``[H, W, C]``, row 0 at the top (see the
    module docstring for the shaders and backgrounds GL supports)."""
    with GLRenderer(ctx, scene, background=background, cull_backfaces=cull_backfaces) as r:
        return r.render(camera, resolution, supersample=supersample)


def render_cube(
    ctx,
    scene,
    center,
    resolution,
    *,
    near=0.01,
    far=100.0,
    background=0.0,
    method="fbo",
    mipmaps=False,
):
    """GL's :func:`fresnelfit.render.render_cube` by ``method`` ``"fbo"`` or ``"copy"``:
    float32 ``[6, N, N, C]`` faces (a list per mip level with ``mipmaps=True``)."""
    with GLRenderer(ctx, scene, background=background) as r:
        return r.render_cube(center, resolution, near=near, far=far, method=method, mipmaps=mipmaps)


def render_dual_paraboloid(ctx, scene, center, resolution, *, near=0.01, far=100.0, background=0.0):
    """GL's :func:`fresnelfit.render.render_dual_paraboloid`: float32 ``[2, N, N, C]``
    (front, back), by the paraboloid vertex shader."""
    with GLRenderer(ctx, scene, background=background) as r:
        return r.render_dual_paraboloid(center, resolution, near=near, far=far)
