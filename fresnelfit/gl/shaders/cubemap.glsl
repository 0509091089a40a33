// fresnelfit/gl/shaders/cubemap.glsl: cube-map texture coordinates and lookups in GLSL.
//
// This file has NO #version line on purpose: it is a library of functions that Python pastes
// into a shader after the #version directive (see fresnelfit.gl.shaders.assemble_shader).  It
// needs GLSL 3.30 or later and works in any shader stage (cubemap_sample uses textureLod, so it
// needs no derivatives).
//
// Conventions are fresnelfit's (README "Cube maps"), which are OpenGL's:
//   * faces in GL order +X, -X, +Y, -Y, +Z, -Z: face = 2 * axis + (component < 0 ? 1 : 0);
//   * the face is the axis of the direction's largest |component|, and within it (sc, tc, ma)
//     follow the OpenGL specification's table, s = (sc / |ma| + 1) / 2, t = (tc / |ma| + 1) / 2:
//
//       face   sc    tc    ma
//       +X    -rz   -ry    rx
//       -X    +rz   -ry    rx
//       +Y    +rx   +rz    ry
//       -Y    +rx   -rz    ry
//       +Z    +rx   -ry    rz
//       -Z    -rx   -ry    rz
//
//   * texel (row i, column j) of a face has its centre at s = (j + 1/2) / N, t = (i + 1/2) / N.
//
// Exact ties between |components| are implementation-defined in GL.  cubemap_face breaks them
// the way Mesa's llvmpipe samplerCube does (checked in tests/test_gl_cubemap.py): z wins a tie
// with x or y, and y wins a tie with x.  The directions need not be normalized; they must not
// be zero.

#ifndef FRESNELFIT_CUBEMAP_GLSL
#define FRESNELFIT_CUBEMAP_GLSL

// GL face index 0..5 of direction r.
int cubemap_face(vec3 r) {
    vec3 a = abs(r);
    if (a.z >= max(a.x, a.y)) {
        return r.z < 0.0 ? 5 : 4;
    }
    if (a.y >= a.x) {
        return r.y < 0.0 ? 3 : 2;
    }
    return r.x < 0.0 ? 1 : 0;
}

// (sc, tc, ma) of direction r on face `face`, per the table above.
vec3 cubemap_sc_tc_ma(vec3 r, int face) {
    if (face == 0) return vec3(-r.z, -r.y, r.x);
    if (face == 1) return vec3(r.z, -r.y, r.x);
    if (face == 2) return vec3(r.x, r.z, r.y);
    if (face == 3) return vec3(r.x, -r.z, r.y);
    if (face == 4) return vec3(r.x, -r.y, r.z);
    return vec3(-r.x, -r.y, r.z);
}

// Texture coordinates (s, t) in [0, 1] of direction r on face `face`.
vec2 cubemap_face_st(vec3 r, int face) {
    vec3 stm = cubemap_sc_tc_ma(r, face);
    return 0.5 * (stm.xy / abs(stm.z) + 1.0);
}

// vec3(s, t, face) of direction r: its face and the texture coordinates on it.
vec3 cubemap_st(vec3 r) {
    int face = cubemap_face(r);
    return vec3(cubemap_face_st(r, face), float(face));
}

// The (unnormalized) direction of the point (s, t) of face `face`: the point of the face's
// plane |ma| = 1 that cubemap_face_st maps to (s, t).  The inverse of cubemap_st.
vec3 cubemap_direction(int face, vec2 st) {
    vec2 c = 2.0 * st - 1.0;  // (sc, tc) / |ma| with |ma| = 1
    if (face == 0) return vec3(1.0, -c.y, -c.x);
    if (face == 1) return vec3(-1.0, -c.y, c.x);
    if (face == 2) return vec3(c.x, 1.0, c.y);
    if (face == 3) return vec3(c.x, -1.0, -c.y);
    if (face == 4) return vec3(c.x, -c.y, 1.0);
    return vec3(-c.x, -c.y, -1.0);
}

// The cube texture's value in direction r at mip level `lod` (0 = full resolution), filtered as
// the texture's filter says (seamlessly across faces when GL_TEXTURE_CUBE_MAP_SEAMLESS is on,
// as moderngl turns it on).  textureLod, not texture: no implicit derivatives, so the result
// does not depend on neighbouring fragments or the shader stage.
vec4 cubemap_sample(samplerCube cube, vec3 r, float lod) {
    return textureLod(cube, r, lod);
}

#endif  // FRESNELFIT_CUBEMAP_GLSL
