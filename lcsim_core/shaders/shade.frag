uniform sampler2DShadow shadow_map;
uniform int use_shadow;
uniform float bias_const;        // in depth units (1 = the whole 2 R depth range)
uniform float bias_slope;        // times the texel size (depth units) per unit tan(incidence)
uniform int two_sided;
uniform int mat_model[MAX_MATS];
uniform vec4 mat_p[MAX_MATS];
uniform vec4 mat_q[MAX_MATS];
flat in vec3 v_normal;
flat in vec3 v_tangent;
flat in int v_mat;
flat in vec3 v_sun;
flat in vec3 v_obs;
in vec3 v_shadow;
out float value;
void main() {
    vec3 N = normalize(v_normal);
    if (!gl_FrontFacing) {
        if (two_sided == 0) discard;
        N = -N;
    }
    float nl = dot(N, v_sun);
    float vis = 1.0;
    if (use_shadow == 1 && nl > 0.0) {
        float tan_i = sqrt(max(1.0 - nl * nl, 0.0)) / nl;
        float texel = 1.0 / float(textureSize(shadow_map, 0).x / tiles.x);
        float bias = bias_const + bias_slope * texel * min(tan_i, 10.0);
        vis = texture(shadow_map, vec3(v_shadow.xy, v_shadow.z - bias));
    }
    value = vis * fr_nl(mat_model[v_mat], mat_p[v_mat], mat_q[v_mat], N, v_sun, v_obs,
                        normalize(v_tangent));
}
