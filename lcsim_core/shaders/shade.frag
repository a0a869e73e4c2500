uniform sampler2DShadow shadow_map;  // closed meshes: the nearest back faces; open ones: both sides
uniform sampler2DShadow shadow_front; // closed meshes with front_test: the nearest front faces
uniform int front_test;
uniform float bias_front;             // texels per unit tan(incidence), front-face test
uniform sampler2D face_data;     // per face: (normal, material + 64 part), (tangent, plane offset); 2 texels
uniform int face_cols;           // faces per row of face_data
uniform int use_shadow;
uniform float bias_const;        // in depth units (1 = the whole 2 R depth range)
uniform float bias_slope;        // times the texel size (depth units) per unit tan(incidence)
uniform int two_sided;
uniform float normal_offset;     // open meshes: shadow lookups start this many Sun-view texels off the face, along N
uniform float texel_m;           // tile pixel size, m
uniform int mat_model[MAX_MATS];
uniform vec4 mat_p[MAX_MATS];
uniform vec4 mat_q[MAX_MATS];
flat in mat3 v_rot;
flat in vec3 v_sun;
flat in vec3 v_obs;
flat in vec3 v_se1;
flat in vec3 v_se2;
in vec3 v_shadow;
out float value;
void main() {
    int f = gl_PrimitiveID;
    ivec2 at = ivec2(2 * (f % face_cols), f / face_cols);
    vec4 a = texelFetch(face_data, at, 0);
    vec4 b = texelFetch(face_data, at + ivec2(1, 0), 0);
    vec3 N = a.xyz;
    vec3 U = b.xyz;
    N = v_rot * N;               // the provoking vertex belongs to the face's part
    U = v_rot * U;
    // closed meshes cull back faces, so no discard here (it would disable early depth tests)
    if (two_sided == 1 && !gl_FrontFacing) N = -N;
    float nl = dot(N, v_sun);
    float vis = 1.0;
    if (use_shadow == 1 && nl > 0.0) {
        float tan_i = sqrt(max(1.0 - nl * nl, 0.0)) / nl;
        float texel = 1.0 / float(textureSize(shadow_map, 0).x / tiles.x);
        float bias = bias_const + bias_slope * texel * min(tan_i, 10.0);
        // closed meshes: the Sun pass holds back faces, so a lit face meets the far side of its
        // own solid and a slope-scaled bias suffices. Open (two-sided) meshes: the one map holds
        // the lit face itself, and a depth bias alone leaves acne that does not shrink with the
        // resolution (open_sheet: -1 % mean, -19 % worst at 1024 px); the lookup starts off the
        // surface along N, as the facet method's (count.frag)
        vec3 sc = v_shadow;
        if (two_sided == 1) sc += shadow_shift(N * (normal_offset * texel_m), v_se1, v_se2, v_sun);
        if (two_sided == 0 && front_test == 1) {
            // also in front of the front-face map (the surface nearest the Sun) within a slope-scaled
            // bias, looked up (1 - N.L) texels off the face along N, as the facet method (count.frag):
            // a face grazed by the Sun fails it where a solid's footprint lies beyond it (the foot of
            // a step), where the back-face map alone lets light leak
            vec3 so = v_shadow + shadow_shift(N * (normal_offset * (1.0 - nl) * texel_m), v_se1, v_se2, v_sun);
            vis = min(texture(shadow_map, vec3(sc.xy, sc.z - bias)),
                      texture(shadow_front, vec3(so.xy, so.z - bias_const - bias_front * texel * min(tan_i, 10.0))));
        } else {
            vis = texture(shadow_map, vec3(sc.xy, sc.z - bias));
        }
    }
    int m = int(a.w + 0.5) % 64;      // a.w = material + 64 part
    value = vis * fr_nl(mat_model[m], mat_p[m], mat_q[m], N, v_sun, v_obs, U);
}
