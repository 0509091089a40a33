// fresnelfit/gl/shaders/latlong.glsl: lat-long (equirectangular) texture coordinates in GLSL.
//
// This file has NO #version line on purpose: it is a library of functions that Python pastes
// into a shader after the #version directive (see fresnelfit.gl.shaders.assemble_shader).  It
// needs GLSL 3.30 or later and works in any shader stage.
//
// The formulas are those of fresnelfit.envmap.LatLong (README "Conventions"), for a direction
// r in the map's frame (it need not be normalized; it must not be zero):
//   u = atan2(x, -z) / (2 pi) wrapped to [0, 1), v = acos(y) / pi,
// so v = 0 is +Y (row 0, the zenith), u = 0 is -Z, u = 1/4 is +X, u = 1/2 is +Z, u = 3/4 is -X.
// v is computed as atan2(sqrt(x^2 + z^2), y) / pi, which equals acos(y) for unit vectors and is
// well conditioned at the poles.  At the poles (x = z = 0) u is 0.  Texel centres sit at
// half-texel offsets, u = (j + 1/2) / W, v = (i + 1/2) / H.  As with jnp.mod in float32, u can
// round to exactly 1.0 for directions a hair west of the seam (the same texel column as 0.0
// under GL_REPEAT).

#ifndef FRESNELFIT_LATLONG_GLSL
#define FRESNELFIT_LATLONG_GLSL

const float LATLONG_PI = 3.14159265358979323846;

// (u, v) of direction r.
vec2 latlong_st(vec3 r) {
    vec3 d = normalize(r);
    bool pole = d.x == 0.0 && d.z == 0.0;
    float phi = pole ? 0.0 : atan(d.x, -d.z);  // GLSL atan(y, x) is undefined at (0, 0)
    float u = phi / (2.0 * LATLONG_PI);
    u = u - floor(u);
    float v = atan(sqrt(d.x * d.x + d.z * d.z), d.y) / LATLONG_PI;
    return vec2(u, v);
}

// The unit direction at (u, v): the inverse of latlong_st.
vec3 latlong_direction(vec2 st) {
    float phi = 2.0 * LATLONG_PI * st.x;
    float theta = LATLONG_PI * st.y;
    float sin_theta = sin(theta);
    return vec3(sin_theta * sin(phi), cos(theta), -sin_theta * cos(phi));
}

#endif  // FRESNELFIT_LATLONG_GLSL
