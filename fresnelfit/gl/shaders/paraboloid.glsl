// fresnelfit/gl/shaders/paraboloid.glsl: the lecture's dual-paraboloid maps in GLSL.
//
// This file has NO #version line on purpose: it is a library of functions that Python pastes
// into a shader after the #version directive (see fresnelfit.gl.shaders.assemble_shader).  It
// needs GLSL 3.30 or later and works in any shader stage.
//
// The formulas are those of fresnelfit.envmap.DualParaboloid (README "Conventions"), for a
// direction r = (x, y, z) in the map's frame (unit length):
//   front (layer 0, z >= 0): s = 1/2 - x / (2 (1 + z)), t = 1/2 - y / (2 (1 + z));
//   back  (layer 1, z < 0):  s = 1/2 + x / (2 (1 - z)), t = 1/2 + y / (2 (1 - z)).
// Texel centres sit at half-texel offsets, s = (j + 1/2) / N, t = (i + 1/2) / N.
//
// paraboloid_clip is the lecture's vertex transform for rendering INTO such a map: the vertex
// in the map's frame (origin at the centre) is normalized, x and y are divided by 1 + z (front)
// or 1 - z (back, mirrored), and depth is the distance remapped from [near, far] to [-1, 1]
// with w = 1.  Clip-space y is 1 - 2 t (the camera convention of fresnelfit.render); a render
// target that stores row 0 at t = 0 negates it (see fresnelfit.gl.render).

#ifndef FRESNELFIT_PARABOLOID_GLSL
#define FRESNELFIT_PARABOLOID_GLSL

// vec3(s, t, layer) of direction r.
vec3 paraboloid_st(vec3 r) {
    vec3 d = normalize(r);
    if (d.z < 0.0) {
        return vec3(0.5 + d.x / (2.0 * (1.0 - d.z)), 0.5 + d.y / (2.0 * (1.0 - d.z)), 1.0);
    }
    return vec3(0.5 - d.x / (2.0 * (1.0 + d.z)), 0.5 - d.y / (2.0 * (1.0 + d.z)), 0.0);
}

// The unit direction at (s, t) of layer `layer` (continued past the rim, as the map's texels).
vec3 paraboloid_direction(vec2 st, int layer) {
    float sign = layer == 0 ? 1.0 : -1.0;
    vec2 p = sign * (1.0 - 2.0 * st);
    float r2 = dot(p, p);
    return vec3(2.0 * p, sign * (1.0 - r2)) / (1.0 + r2);
}

// The lecture's paraboloid transform of a map-frame point p for half `layer`: clip
// coordinates (w = 1) in .xyzw and, returned through `rim`, the clip distance (>= 0 on the
// half's hemisphere).
vec4 paraboloid_clip(vec3 p, int layer, float near, float far, out float rim) {
    float len = length(p);
    vec3 d = len > 0.0 ? p / len : vec3(0.0, 0.0, 1.0);
    float denom = layer == 0 ? 1.0 + d.z : 1.0 - d.z;
    denom = denom > 0.0 ? denom : 1.0;
    vec2 xy = layer == 0 ? vec2(-d.x, d.y) / denom : vec2(d.x, -d.y) / denom;
    rim = layer == 0 ? d.z : -d.z;
    float depth = (len - near) / (far - near);
    return vec4(xy, 2.0 * depth - 1.0, 1.0);
}

#endif  // FRESNELFIT_PARABOLOID_GLSL
