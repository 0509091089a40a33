// fresnelfit/gl/shaders/hemisphere.glsl: the equidistant hemisphere map in GLSL.
//
// This file has NO #version line on purpose: it is a library of functions that Python pastes
// into a shader after the #version directive (see fresnelfit.gl.shaders.assemble_shader).  It
// needs GLSL 3.30 or later and works in any shader stage.
//
// The formulas are those of fresnelfit.envmap.Hemisphere, for a direction r = (x, y, z) in the
// map's frame: theta = atan2(sqrt(x^2 + z^2), y), (X, Z) = (2 / pi) (theta / sin theta) (x, z),
// s = (X + 1) / 2, t = (Z + 1) / 2.  Below the horizon (y < 0) the direction is clamped to the
// horizon point of the same azimuth (+X straight down).

#ifndef FRESNELFIT_HEMISPHERE_GLSL
#define FRESNELFIT_HEMISPHERE_GLSL

const float HEMISPHERE_PI = 3.14159265358979323846;

vec2 hemisphere_st(vec3 r) {
    vec3 d = normalize(r);
    float horiz = sqrt(d.x * d.x + d.z * d.z);
    vec2 xz;
    if (d.y < 0.0) {
        xz = horiz > 0.0 ? d.xz / horiz : vec2(1.0, 0.0);
    } else {
        float theta = atan(horiz, d.y);
        // theta / sin(theta), 1 at the zenith (sin(theta) = horiz for a unit vector)
        float ratio = horiz > 1e-4 ? theta / horiz : 1.0 + theta * theta / 6.0;
        xz = (2.0 / HEMISPHERE_PI) * ratio * d.xz;
    }
    return 0.5 * (xz + 1.0);
}

#endif  // FRESNELFIT_HEMISPHERE_GLSL
