// BRDFs of lcsim_core.brdf in GLSL, as fr * max(N.L, 0) for N.L > 0 and N.O > 0
// (the observer cosine N.O comes from the orthographic projection of the pixel).
// Each model mirrors BRDF._g / (N.O) of the numpy implementation; tested against it
// (tests/test_render_shadow.py::test_glsl_brdf_matches_numpy).
// Model ids: see lcsim_core.render._GLSL_MODEL.  p = (C_d, C_s, a, b), q = (c, d, 0, 0).

const float PI = 3.14159265358979;
const float INV_PI = 0.318309886183791;
const float TINY = 1e-12;
const float GRAZING_COS = 1e-5;   // faces this close to grazing are unlit (lcsim_core.brdf.GRAZING_COS is the
                                   // float64 counterpart, 1e-9; float32 dot products need the wider band)

float pow0(float x, float n) {            // x^n for x >= 0, with 0^0 = 1
    return n == 0.0 ? 1.0 : (x > 0.0 ? pow(x, n) : 0.0);
}

float schlick(float c, float f0) {
    float m = 1.0 - c;
    float m2 = m * m;
    return f0 + (1.0 - f0) * m2 * m2 * m;
}

float fresnel_dielectric(float c, float n) {
    float g2 = n * n + c * c - 1.0;
    if (g2 < 0.0) return 1.0;
    float g = sqrt(g2);
    float gm = g - c, gp = max(g + c, TINY);
    float a = (c * gp - 1.0) / (c * gm + 1.0);
    return 0.5 * (gm / gp) * (gm / gp) * (1.0 + a * a);
}

float beckmann(float nh, float alpha) {
    if (nh <= 0.0) return 0.0;
    float c2 = max(nh * nh, TINY);
    float a2 = alpha * alpha;
    return exp((c2 - 1.0) / (a2 * c2)) / (PI * a2 * c2 * c2);
}

// gaussian_panel (seed 001 eqs 21-23): fr (N.L) = C_d/pi (N.L) + C_s g(theta*) (N.L) / H(N.L), with
// g = exp(-2 sin^2 theta* / sigma^2) on the forward lobe (R.O > 0) and H the hemisphere integral of
// g cos(theta_r): its closed form without the horizon, (N.L) / p.z, plus the horizon's excess near
// grazing, H(0) (1 - (N.L)/(1.5 sigma))^4 (fitted to the numpy quadrature: within 1.2 % for
// sigma <= 0.2, exact where the lobe clears the horizon). p = (C_d, C_s, 2 / (pi sigma^2 (1 - exp(-2/sigma^2))),
// 2 / sigma^2), q = (H(0), 1.5 sigma, 0, 0); q = 0 gives the closed form alone (lcsim_core.brdf.GaussianPanel).
float gaussian_panel_fr_nl(vec4 p, vec4 q, float nl, vec3 dRO) {
    float diff = p.x * INV_PI * nl;
    float d2 = dot(dRO, dRO);                           // |R - O|^2 = 2 (1 - R.O)
    if (d2 >= 2.0) return diff;                         // theta* >= 90 deg: no lobe
    float s2 = 0.5 * d2 * (2.0 - 0.5 * d2);             // sin^2 theta* = (1 - R.O)(1 + R.O)
    float H = nl / p.z;
    if (q.y > 0.0 && nl < q.y) {
        float u = 1.0 - nl / q.y;
        u *= u;
        H += q.x * u * u;
    }
    return diff + p.y * exp(-p.w * s2) * nl / max(H, TINY);
}

float fr_nl(int model, vec4 p, vec4 q, vec3 N, vec3 L, vec3 O, vec3 U) {
    float nl = dot(N, L), no = dot(N, O), lo = dot(L, O);
    if (nl < GRAZING_COS || no < GRAZING_COS) return 0.0;
    float cd = p.x, cs = p.y;
    float diff = cd * INV_PI * nl;
    if (model == 0) {                                   // lambertian
        return diff;
    }
    vec3 R = 2.0 * nl * N - L;
    vec3 dRO = R - O;
    float ro = 1.0 - 0.5 * dot(dRO, dRO);               // R.O, accurate near the glint
    if (model == 1 || model == 2) {                     // phong (2.20), phong_modified
        float n = p.z;
        float spec = cs * (n + 2.0) / (2.0 * PI) * pow0(max(ro, 0.0), n);
        return model == 1 ? diff + spec : diff + spec * nl;
    }
    float norm = sqrt(max(2.0 + 2.0 * lo, TINY));
    float hl = 0.5 * norm;
    float nh = (nl + no) / norm;
    if (model == 3) {                                   // blinn_phong
        float n = p.z;
        float spec4 = cs * (n + 2.0) / (2.0 * PI) * pow0(max(nh, 0.0), n);
        return diff + 0.25 * spec4 / no;
    }
    if (model == 4) {                                   // glossy (angle between R and O)
        float s = p.z;
        float psi = acos(clamp(ro, -1.0, 1.0));   // llvmpipe acos: ~5e-4 relative on the lobe
        return diff + cs / (2.0 * PI * s * s) * exp(-0.5 * psi * psi / (s * s));
    }
    if (model == 5 || model == 6) {                     // cook_torrance, schlick / full Fresnel
        float d = beckmann(nh, p.z);
        float g = max(min(1.0, 2.0 * nh * min(nl, no) / hl), 0.0);
        float f = model == 5 ? schlick(hl, cs) : fresnel_dielectric(hl, p.w);
        return diff + 0.25 * d * g * f / no;
    }
    if (model == 7) {                                   // oren_nayar
        float s2 = p.z * p.z;
        float A = 1.0 - 0.5 * s2 / (s2 + 0.33);
        float B = 0.45 * s2 / (s2 + 0.09);
        float t = max(lo - nl * no, 0.0) / max(max(nl, no), TINY);
        return cd * INV_PI * (A + B * t) * nl;
    }
    if (model == 8) {                                   // ashikhmin_shirley
        float nu = p.z, nv = p.w;
        float e;
        if (nu == nv) {
            e = nu;
        } else {
            vec3 V = cross(N, U);
            float hu = dot(L + O, U) / norm, hv = dot(L + O, V) / norm;
            float s = hu * hu + hv * hv;
            e = s <= TINY ? 0.5 * (nu + nv) : (nu * hu * hu + nv * hv * hv) / s;
        }
        float spec = sqrt((nu + 1.0) * (nv + 1.0)) / (8.0 * PI) * pow0(max(nh, 0.0), e)
                     * schlick(hl, cs) / (hl * max(max(nl, no), TINY));
        float a = 1.0 - pow(1.0 - 0.5 * nl, 5.0);
        float b = 1.0 - pow(1.0 - 0.5 * no, 5.0);
        return (spec + 28.0 * cd / (23.0 * PI) * (1.0 - cs) * a * b) * nl;
    }
    if (model == 9) {                                   // lambert_mirror (vMF lobe)
        float kappa = p.z;                              // 4 / width^2
        float lobe = p.w * exp(-kappa * 0.5 * dot(dRO, dRO));   // p.w = C_s kappa / (2 pi (1 - e^-2k))
        return diff + lobe * nl / no;
    }
    if (model == 10) return gaussian_panel_fr_nl(p, q, nl, dRO);
    return 0.0;
}
