// fresnelfit/gl/shaders/sphere.glsl: sphere-map (GL_SPHERE_MAP) texture coordinates in GLSL.
//
// This file has NO #version line on purpose: it is a library of functions that Python pastes
// into a shader after the #version directive (see fresnelfit.gl.shaders.assemble_shader).  It
// needs GLSL 3.30 or later and works in any shader stage.
//
// The formulas are those of fresnelfit.envmap.SphereMap (README "Conventions"), OpenGL's
// GL_SPHERE_MAP: for the direction r in the map's eye frame (the viewer looks down -Z),
// normalized first (it must not be zero),
//   m = 2 sqrt(rx^2 + ry^2 + (rz + 1)^2), s = rx / m + 1/2, t = ry / m + 1/2.
// r = +Z maps to the centre (1/2, 1/2); r = -Z is singular (the whole rim): where
// m^2 <= 1e-12 the rim point (1, 1/2) is returned, as fresnelfit does.  Close to -Z the
// mapping is ill-conditioned in float32 (rz + 1 cancels).

#ifndef FRESNELFIT_SPHERE_GLSL
#define FRESNELFIT_SPHERE_GLSL

// (s, t) of direction r.
vec2 spheremap_st(vec3 r) {
    vec3 d = normalize(r);
    float zp = d.z + 1.0;
    float m2 = d.x * d.x + d.y * d.y + zp * zp;
    if (m2 <= 1e-12) {
        return vec2(1.0, 0.5);
    }
    float inv_m = 0.5 / sqrt(m2);
    return vec2(d.x * inv_m + 0.5, d.y * inv_m + 0.5);
}

// The unit direction at (s, t): the mirror ball's reflection of the view direction at the
// ball's point (2 s - 1, 2 t - 1); points outside the unit disk are moved onto its rim.
vec3 spheremap_direction(vec2 st) {
    vec2 p = 2.0 * st - 1.0;
    float r2 = dot(p, p);
    if (r2 > 1.0) {
        p *= inversesqrt(r2);
    }
    float nz = sqrt(max(1.0 - dot(p, p), 0.0));  // the ball's normal is (p, nz)
    return vec3(2.0 * nz * p, 2.0 * nz * nz - 1.0);
}

#endif  // FRESNELFIT_SPHERE_GLSL
