// fresnelfit/gl/shaders/fresnel.glsl: Fresnel reflectance in GLSL, mirroring fresnelfit.fresnel.
//
// This file has NO #version line on purpose: it is a library of functions that Python pastes
// into a shader after the #version directive (see fresnelfit.gl.fresnel.assemble_shader).  It
// needs GLSL 3.30 or later and works in any shader stage.  Do not add a #version line here: a
// second #version in an assembled shader is a compile error.
//
// Conventions are those of fresnelfit.fresnel:
//   * cos_theta is the cosine of the angle of incidence, on the side the light comes from; it is
//     clamped to [0, 1] (the Python side rejects values more than 8 float32 ulps outside).
//   * ior is the index of the medium the light would enter (n_t), ior_outside that of the medium
//     it comes from (n_i, 1 by default).  ior < ior_outside is valid: beyond the critical angle
//     the reflectance is exactly 1.
//   * The IORs must be > 0 and k >= 0.  This is NOT checked here (the JAX version returns NaN,
//     GLSL 3.30 has no portable NaN); the result is undefined otherwise.
//
// Each function follows the JAX formula operation for operation (same intermediate quantities,
// same order of evaluation, same special cases), so that float32 results agree to a few ulps
// wherever the formula is well conditioned.

#ifndef FRESNELFIT_FRESNEL_GLSL
#define FRESNELFIT_FRESNEL_GLSL

// num / den where den != 0, fill elsewhere (fresnelfit._numerics.safe_div).
float fresnel_safe_div(float num, float den, float fill) {
    return den != 0.0 ? num / den : fill;
}

// Exact unpolarized reflectance of a smooth dielectric interface (Cook and Torrance 1982):
//   R = 1/2 ((g-c)/(g+c))^2 (1 + ((c(g+c) - eta^2)/(c(g-c) + eta^2))^2),
//   c = eta cos, eta = ior_outside / ior, g^2 = (1 - eta)(1 + eta) + c^2.
// Total internal reflection (g^2 <= 0) gives exactly 1; a relative IOR of exactly 1 gives 0.
float fresnel_exact(float cos_theta, float ior, float ior_outside) {
    float cos_i = clamp(cos_theta, 0.0, 1.0);
    float eta = ior_outside / ior;
    if (eta == 1.0) {
        return 0.0;
    }
    float c = eta * cos_i;
    // g^2 = 1 - eta^2 sin^2(theta), written so that it has no cancellation at eta = 1.
    float g2 = (1.0 - eta) * (1.0 + eta) + c * c;
    if (g2 <= 0.0) {
        return 1.0;
    }
    float g = sqrt(g2);
    float eta2 = eta * eta;
    float gpc = g + c;
    float gmc = g - c;
    float a = fresnel_safe_div(gmc, gpc, 1.0);
    float b = fresnel_safe_div(c * gpc - eta2, c * gmc + eta2, 0.0);
    float r = 0.5 * a * a * (1.0 + b * b);
    return min(r, 1.0);  // |a|, |b| <= 1; absorb the last-ulp overshoot
}

float fresnel_exact(float cos_theta, float ior) {
    return fresnel_exact(cos_theta, ior, 1.0);
}

// Exact s- and p-polarized reflectances vec2(rs, rp) of a smooth dielectric interface:
//   rs = ((c - g) / (c + g))^2, rp = ((cos - eta g) / (cos + eta g))^2,
// with c, g, eta as in fresnel_exact; (rs + rp) / 2 == fresnel_exact.
vec2 fresnel_exact_sp(float cos_theta, float ior, float ior_outside) {
    float cos_i = clamp(cos_theta, 0.0, 1.0);
    float eta = ior_outside / ior;
    if (eta == 1.0) {
        return vec2(0.0);
    }
    float c = eta * cos_i;
    float g2 = (1.0 - eta) * (1.0 + eta) + c * c;
    if (g2 <= 0.0) {
        return vec2(1.0);
    }
    float g = sqrt(g2);
    float amp_s = fresnel_safe_div(c - g, c + g, 1.0);
    float amp_p = fresnel_safe_div(cos_i - eta * g, cos_i + eta * g, 1.0);
    return vec2(amp_s * amp_s, amp_p * amp_p);
}

vec2 fresnel_exact_sp(float cos_theta, float ior) {
    return fresnel_exact_sp(cos_theta, ior, 1.0);
}

// Schlick's approximation R0 + (1 - R0)(1 - cos)^5 (Schlick 1994); r0 in [0, 1].
float fresnel_schlick(float cos_theta, float r0) {
    float m = 1.0 - clamp(cos_theta, 0.0, 1.0);
    float m2 = m * m;
    // Multiplications, not pow(): pow is exp2(log2) on many GPUs and undefined for m = 0 in
    // some drivers' fast paths; jax.numpy's integer power multiplies too.
    return r0 + (1.0 - r0) * (m2 * m2 * m);
}

// Exact unpolarized reflectance of a conductor with complex IOR eta + i k, seen from a medium
// of real IOR ior_outside (Lazanyi and Szirmay-Kalos 2005, eqs. 3-4); see
// fresnelfit.fresnel.conductor for the formula.  With k = 0 it equals fresnel_exact(cos, eta).
float fresnel_conductor(float cos_theta, float eta, float k, float ior_outside) {
    float cos_i = clamp(cos_theta, 0.0, 1.0);
    float inv = 1.0 / ior_outside;
    float n = eta * inv;
    float kk = k * inv;
    // The vacuum-like medium n = 1 + 0i reflects nothing (and the formulas are 0/0 at grazing).
    if (n == 1.0 && kk == 0.0) {
        return 0.0;
    }
    float c2 = cos_i * cos_i;
    float s2 = 1.0 - c2;
    float t0 = n * n - kk * kk - s2;
    float nk = n * kk;
    float a2b2 = sqrt(max(t0 * t0 + 4.0 * nk * nk, 0.0));
    // a^2 = (a2b2 + t0) / 2 cancels catastrophically when t0 < 0 (metals: k > n); there use
    // a^2 b^2 = (n k)^2 with the stable b^2 = (a2b2 - t0) / 2 instead.
    float p = 0.5 * (a2b2 + abs(t0));
    float a = sqrt(max(t0 >= 0.0 ? p : fresnel_safe_div(nk * nk, p, 0.0), 0.0));
    float t1 = a2b2 + c2;
    float t2 = 2.0 * a * cos_i;
    float rs = fresnel_safe_div(t1 - t2, t1 + t2, 0.0);
    float t3 = c2 * a2b2 + s2 * s2;
    float t4 = t2 * s2;
    float rp = rs * fresnel_safe_div(t3 - t4, t3 + t4, 0.0);
    return min(0.5 * (rs + rp), 1.0);
}

float fresnel_conductor(float cos_theta, float eta, float k) {
    return fresnel_conductor(cos_theta, eta, k, 1.0);
}

#endif  // FRESNELFIT_FRESNEL_GLSL
