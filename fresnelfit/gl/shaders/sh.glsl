// fresnelfit/gl/shaders/sh.glsl: real spherical harmonics in GLSL, fresnelfit.sh's basis.
//
// This file has NO #version line on purpose: it is a library of functions that Python pastes
// into a shader after the #version directive (see fresnelfit.gl.shaders.assemble_shader).
//
// The basis is fresnelfit.sh's (README "Conventions"): real, orthonormal, polar axis +z, no
// Condon-Shortley phase, flat index i = l (l + 1) + m.  It is written here independently, from
// the textbook definition: Y_l0 = K_l0 P_l^0(z), Y_lm = sqrt(2) K_lm P_l^m(z) cos(m phi) and
// Y_l,-m = sqrt(2) K_lm P_l^m(z) sin(m phi), K_lm = sqrt((2l + 1) / (4 pi) (l - m)! / (l + m)!),
// with sin^m(theta) cos(m phi) = Re (x + i y)^m and sin^m(theta) sin(m phi) = Im (x + i y)^m,
// so that P_l^m / sin^m is the polynomial Q_lm(z) of the recurrence
//   Q_mm = (2m - 1)!!, Q_m+1,m = (2m + 1) z Q_mm,
//   Q_lm = ((2l - 1) z Q_l-1,m - (l + m - 1) Q_l-2,m) / (l - m).
//
// Zonal convolution (sh_zonal_factors) by the Funk-Hecke theorem: a kernel k(n . l) scales band
// l by A_l = 2 pi int_0^1 k(t) P_l(t) dt, here by Gauss-Legendre quadrature on nodes the caller
// passes (the kernel vanishes below the horizon).

#ifndef FRESNELFIT_SH_GLSL
#define FRESNELFIT_SH_GLSL

#ifndef SH_MAX_BANDS
#define SH_MAX_BANDS 4
#endif
#define SH_MAX_COEFFS ((SH_MAX_BANDS + 1) * (SH_MAX_BANDS + 1))

const float SH_PI = 3.14159265358979323846;

// (l - m)! / (l + m)! as a product, well inside float32's range for l <= 8.
float sh_factorial_ratio(int l, int m) {
    float r = 1.0;
    for (int k = l - m + 1; k <= l + m; ++k) {
        r /= float(k);
    }
    return r;
}

// sum_i c_i Y_i(d) over bands 0..bands for unit d, with c_i = coeffs[i] (up to 4 channels).
vec4 sh_evaluate(vec4 coeffs[SH_MAX_COEFFS], vec3 d, int bands) {
    vec4 total = vec4(0.0);
    vec2 power = vec2(1.0, 0.0);  // (x + i y)^m
    float q_mm = 1.0;             // (2m - 1)!!
    for (int m = 0; m <= bands; ++m) {
        float q_prev = 0.0;
        float q = q_mm;
        for (int l = m; l <= bands; ++l) {
            if (l == m + 1) {
                q_prev = q;
                q = float(2 * m + 1) * d.z * q_mm;
            } else if (l > m + 1) {
                float next = (float(2 * l - 1) * d.z * q - float(l + m - 1) * q_prev) / float(l - m);
                q_prev = q;
                q = next;
            }
            float k = sqrt(float(2 * l + 1) / (4.0 * SH_PI) * sh_factorial_ratio(l, m));
            if (m == 0) {
                total += coeffs[l * (l + 1)] * (k * q);
            } else {
                float f = sqrt(2.0) * k * q;
                total += coeffs[l * (l + 1) + m] * (f * power.x);
                total += coeffs[l * (l + 1) - m] * (f * power.y);
            }
        }
        power = vec2(power.x * d.x - power.y * d.y, power.x * d.y + power.y * d.x);
        q_mm *= float(2 * m + 1);
    }
    return total;
}

// The Legendre polynomials P_0(t) .. P_bands(t) (Bonnet's recurrence) into p.
void sh_legendre(float t, int bands, out float p[SH_MAX_BANDS + 1]) {
    p[0] = 1.0;
    if (bands >= 1) p[1] = t;
    for (int l = 2; l <= bands; ++l) {
        p[l] = (float(2 * l - 1) * t * p[l - 1] - float(l - 1) * p[l - 2]) / float(l);
    }
}

#endif  // FRESNELFIT_SH_GLSL
