// Counting pass of the facet engine, drawn with the face-ID pass's depth buffer and an
// early LEQUAL depth test, so it runs only where a face is (nearly) in front: a fragment
// of the face the observer sees at that pixel (face-ID pass; the same vertex shader, so
// the same pixels) adds, for its (time step, face) pair, one to the visible count and its
// shadow-map visibility (0..255 fixed point) to the lit sum; fragments whose
// percentage-closer filter lands strictly between 0 and 1 count as penumbra. (The
// fragment count, hidden fragments included, comes from the face-ID pass.)
layout(early_fragment_tests) in;
// The host turns the counts into the face's visible-and-lit fraction f and
// multiplies it by the exact float64 a_i G_ij (lcsim_core.render, "facet" method).
layout(std430, binding = 0) buffer Counts { uint cnt[]; };
uniform sampler2DShadow shadow_map;   // nearest surface to the Sun (front faces; both sides when open)
uniform sampler2DShadow shadow_back;  // closed meshes: nearest back faces (the far side of each solid)
uniform int closed;
uniform float bias_front;             // texels per unit tan(incidence), front-face test
uniform isampler2D id_map;
uniform sampler2D face_data;     // per face: (normal, material), (tangent, unused); 2 texels
uniform int face_cols;
uniform int n_faces;
uniform int use_shadow;
uniform float bias_const;
uniform float bias_slope;
uniform float texel_m;           // tile pixel size, m
uniform float normal_offset;    // shadow lookups start this many Sun-view texels off the face, along N
uniform int two_sided;
flat in mat3 v_rot;
flat in vec3 v_sun;
flat in vec3 v_obs;
flat in int v_k;
flat in vec3 v_se1;
flat in vec3 v_se2;
in vec3 v_shadow;
void main() {
    int f = gl_PrimitiveID;
    ivec2 at = ivec2(2 * (f % face_cols), f / face_cols);
    vec3 N = v_rot * texelFetch(face_data, at, 0).xyz;
    if (two_sided == 1 && !gl_FrontFacing) N = -N;
    float nl = dot(N, v_sun);
    if (nl <= 0.0) discard;                       // unlit side: G = 0, nothing to count
    uint base = 4u * (uint(v_k) * uint(n_faces) + uint(f));
    if (texelFetch(id_map, ivec2(gl_FragCoord.xy), 0).r != f + 1) return;
    atomicAdd(cnt[base + 2u], 1u);
    float vis = 1.0;
    if (use_shadow == 1) {
        // the Sun pass holds the faces nearest the Sun; the lookup starts off the surface
        // along N (normal offset: no acne on lit faces, and a face grazed by the Sun is
        // looked up outside its own sliver), plus a small slope-scaled depth bias
        // offset x (1 - N.L) for closed meshes (the back-face map already spares lit faces);
        // the full offset for open ones, whose one map holds the lit face itself
        float off = normal_offset * (closed == 1 ? 1.0 - nl : 1.0);
        vec3 sc = v_shadow + shadow_shift(N * (off * texel_m), v_se1, v_se2, v_sun);
        float tan_i = sqrt(max(1.0 - nl * nl, 0.0)) / nl;
        float texel = 1.0 / float(textureSize(shadow_map, 0).x / tiles.x);
        if (closed == 1) {
            // lit: in front of the back-face map (exact for a lit face, which meets the far
            // side of its own solid) and of the front-face map within a slope-scaled bias
            // (which a face grazed by the Sun fails where a solid's footprint lies beyond it)
            vis = min(texture(shadow_back, vec3(sc.xy, sc.z - bias_const - bias_slope * texel * min(tan_i, 10.0))),
                      texture(shadow_map, vec3(sc.xy, sc.z - bias_const - bias_front * texel * min(tan_i, 10.0))));
        } else {
            vis = texture(shadow_map, vec3(sc.xy, sc.z - bias_const - bias_slope * texel * min(tan_i, 10.0)));
        }
    }
    uint q = uint(vis * 255.0 + 0.5);
    atomicAdd(cnt[base + 1u], q);
    if (q > 0u && q < 255u) atomicAdd(cnt[base + 3u], 1u);
}
