// Counting pass of the facet engine: every fragment of every face lit by the Sun adds,
// for its (time step, face) pair, one to the fragment count, and when it is the face
// the observer sees at that pixel (face-ID pass), one to the visible count and its
// shadow-map visibility (0..255 fixed point) to the lit sum; fragments whose
// percentage-closer filter lands strictly between 0 and 1 count as penumbra.
// The host turns the counts into the face's visible-and-lit fraction f and
// multiplies it by the exact float64 a_i G_ij (lcsim_core.render, "facet" method).
layout(std430, binding = 0) buffer Counts { uint cnt[]; };
uniform sampler2DShadow shadow_map;
uniform isampler2D id_map;
uniform sampler2D face_data;     // per face: (normal, material), (tangent, unused); 2 texels
uniform int face_cols;
uniform int n_faces;
uniform int use_shadow;
uniform float bias_const;
uniform float bias_slope;
uniform int two_sided;
flat in mat3 v_rot;
flat in vec3 v_sun;
flat in vec3 v_obs;
flat in int v_k;
in vec3 v_shadow;
void main() {
    int f = gl_PrimitiveID;
    ivec2 at = ivec2(2 * (f % face_cols), f / face_cols);
    vec3 N = v_rot * texelFetch(face_data, at, 0).xyz;
    if (two_sided == 1 && !gl_FrontFacing) N = -N;
    float nl = dot(N, v_sun);
    if (nl <= 0.0) discard;                       // unlit side: G = 0, nothing to count
    uint base = 4u * (uint(v_k) * uint(n_faces) + uint(f));
    atomicAdd(cnt[base], 1u);
    if (texelFetch(id_map, ivec2(gl_FragCoord.xy), 0).r != f + 1) return;
    atomicAdd(cnt[base + 2u], 1u);
    float vis = 1.0;
    if (use_shadow == 1) {
        float tan_i = sqrt(max(1.0 - nl * nl, 0.0)) / nl;
        float texel = 1.0 / float(textureSize(shadow_map, 0).x / tiles.x);
        float bias = bias_const + bias_slope * texel * min(tan_i, 10.0);
        vis = texture(shadow_map, vec3(v_shadow.xy, v_shadow.z - bias));
    }
    uint q = uint(vis * 255.0 + 0.5);
    atomicAdd(cnt[base + 1u], q);
    if (q > 0u && q < 255u) atomicAdd(cnt[base + 3u], 1u);
}
