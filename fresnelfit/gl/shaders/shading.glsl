// fresnelfit/gl/shaders/shading.glsl: fresnelfit.shading's Coated and Plastic in GLSL.
//
// This file has NO #version line on purpose: it is a library that Python pastes into a fragment
// shader after the #version directive, after fresnel.glsl and sh.glsl, with these defines in
// front (fresnelfit.gl.shading writes them):
//   SHADING_MODEL   0 Coated, 1 Plastic
//   FRESNEL_MODEL   0 Dielectric(ior = a, ior_outside = b), 1 Schlick(r0 = a),
//                   2 Conductor(eta = a, k = b, ior_outside = c)      (per channel, vec4)
//   SPECULAR        0 mirror (the map itself), 1 prefiltered chain in the mip levels
//   CHAIN_LEVELS    the chain's number of levels (SPECULAR 1)
//   SH_MAX_BANDS    the SH bands of the irradiance (sh.glsl)
//
// With c = clamp(n . v, 0, 1), F = F(c), r = 2 (n . v) n - v (fresnelfit.shading):
//   Coated:  L = (1 - F) kd E(n) / pi + F ks S(r)
//   Plastic: L = F ks S(r) + kd / (eta^2 (1 - F_dr(1 / eta))) (1 - F) G(n) / pi
// E(n) = int L(l) max(0, n . l) dl and G(n) = int (1 - F(n . l)) L(l) max(0, n . l) dl come from
// the map's SH coefficients (the uniform block ShadingSH), each band scaled by its Funk-Hecke
// factor, integrated here by Gauss-Legendre quadrature of the kernel on [0, 1].  S(r) is the
// map's radiance along r (mirror) or the Phong-prefiltered chain read with textureLod at the
// exponent's level coordinate: log2(exponent) interpolated piecewise-linearly between the
// levels' log2(exponents), the two integer levels around it blended linearly (as
// fresnelfit.prefilter.PrefilteredChain.sample; GL's own trilinear filter would quantize the
// blend weight).

#ifndef FRESNELFIT_SHADING_GLSL
#define FRESNELFIT_SHADING_GLSL

#define SHADING_QUAD_NODES 64

uniform vec4 kd;
uniform vec4 ks;
uniform vec4 fresnel_a;
uniform vec4 fresnel_b;
uniform vec4 fresnel_c;
uniform int sh_bands;
uniform float quad_nodes[SHADING_QUAD_NODES];    // Gauss-Legendre nodes on [0, 1]
uniform float quad_weights[SHADING_QUAD_NODES];  // and weights
uniform samplerCube environment;
uniform mat3 world_to_map;  // the map's frame: d_map = R^T d (fresnelfit.envmap)
layout(std140) uniform ShadingSH {
    vec4 sh_coefficients[SH_MAX_COEFFS];
};
#if SPECULAR == 1
uniform float exponent;
uniform float chain_log2[CHAIN_LEVELS];  // log2 of the levels' exponents (decreasing)
#endif

vec4 shading_fresnel(float c) {
    vec4 f;
    for (int i = 0; i < 4; ++i) {
#if FRESNEL_MODEL == 0
        f[i] = fresnel_exact(c, fresnel_a[i], fresnel_b[i]);
#elif FRESNEL_MODEL == 1
        f[i] = fresnel_schlick(c, fresnel_a[i]);
#else
        f[i] = fresnel_conductor(c, fresnel_a[i], fresnel_b[i], fresnel_c[i]);
#endif
    }
    return f;
}

// Mitsuba 3's fit of the diffuse Fresnel reflectance (fresnelfit.shading.fresnel_diffuse_reflectance).
float shading_diffuse_reflectance(float eta) {
    if (eta < 1.0) {
        return -1.4399 * eta * eta + 0.7099 * eta + 0.6681 + 0.0636 / eta;
    }
    float x = 1.0 / eta;
    return 0.919317 + x * (-3.4793 + x * (6.75335 + x * (-7.80989 + x * (4.98554 + x * -1.36881))));
}

// The Funk-Hecke factor of band l for the kernel k(t) = w(t) max(t, 0), w = 1 (Coated) or
// 1 - F(t) (Plastic), per channel: 2 pi sum_q w_q k(t_q) P_l(t_q).  It is the same for every
// pixel, so fresnelfit.gl.shading evaluates it once per shader in a pass of its own (one
// fragment per band) and hands the results to the shading pass as sh_factors.
vec4 shading_band_factor(int l) {
    vec4 factor = vec4(0.0);
    float p[SH_MAX_BANDS + 1];
    for (int q = 0; q < SHADING_QUAD_NODES; ++q) {
        float t = quad_nodes[q];
#if SHADING_MODEL == 1
        vec4 k = (1.0 - shading_fresnel(t)) * t;
#else
        vec4 k = vec4(t);
#endif
        sh_legendre(t, sh_bands, p);
        factor += (2.0 * SH_PI * quad_weights[q] * p[l]) * k;
    }
    return factor;
}

uniform vec4 sh_factors[SH_MAX_BANDS + 1];  // shading_band_factor(0 .. bands)

// The SH irradiance-like integral int k(n . l) L(l) dl at unit n: each band of the map's
// coefficients scaled by its factor, summed.
vec4 shading_irradiance(vec3 n) {
    vec4 scaled[SH_MAX_COEFFS];
    for (int l = 0; l <= sh_bands; ++l) {
        for (int m = -l; m <= l; ++m) {
            scaled[l * (l + 1) + m] = sh_coefficients[l * (l + 1) + m] * sh_factors[l];
        }
    }
    return sh_evaluate(scaled, n, sh_bands);
}

vec4 shading_specular(vec3 r_world) {
    vec3 r = world_to_map * r_world;
#if SPECULAR == 1
    float s = log2(clamp(exponent, exp2(chain_log2[CHAIN_LEVELS - 1]), exp2(chain_log2[0])));
    float level = 0.0;
    for (int l = 0; l < CHAIN_LEVELS - 1; ++l) {
        float hi = chain_log2[l], lo = chain_log2[l + 1];
        if (s <= hi && s >= lo) {
            level = float(l) + (hi - s) / (hi - lo);
        }
    }
    level = s <= chain_log2[CHAIN_LEVELS - 1] ? float(CHAIN_LEVELS - 1) : level;
    float base = min(floor(level), float(CHAIN_LEVELS - 2));
    float frac = level - base;
    vec4 a = textureLod(environment, r, base);
    vec4 b = textureLod(environment, r, base + 1.0);
    return (1.0 - frac) * a + frac * b;
#else
    return textureLod(environment, r, 0.0);
#endif
}

// Outgoing radiance at unit normal n seen from unit direction v (toward the eye).
vec4 shade(vec3 n, vec3 v) {
    float nv = dot(n, v);
    vec3 r = 2.0 * nv * n - v;
    vec4 f = shading_fresnel(clamp(nv, 0.0, 1.0));
    vec4 specular = f * ks * shading_specular(r);
#if SHADING_MODEL == 1
    // Plastic needs a Dielectric: eta = ior / ior_outside per channel.
    vec4 eta = fresnel_a / fresnel_b;
    vec4 scale;
    for (int i = 0; i < 4; ++i) {
        scale[i] = 1.0 / (eta[i] * eta[i] * (1.0 - shading_diffuse_reflectance(1.0 / eta[i])));
    }
    return specular + kd * scale * (1.0 - f) * shading_irradiance(n) / SH_PI;
#else
    return (1.0 - f) * kd * shading_irradiance(n) / SH_PI + specular;
#endif
}

#endif  // FRESNELFIT_SHADING_GLSL
