// Observer-view face-ID pass of the facet engine: each pixel keeps 1 + the index of the
// face nearest the observer (0 = background). Every fragment of a face lit by the Sun,
// hidden or not, also adds one to its (time step, face) fragment count: the fragment
// shader has a side effect, so it runs before the depth test for every fragment.
layout(std430, binding = 0) buffer Counts { uint cnt[]; };
uniform sampler2D face_data;
uniform int face_cols;
uniform int n_faces;
uniform int two_sided;
flat in mat3 v_rot;
flat in vec3 v_sun;
flat in vec3 v_obs;
flat in int v_k;
in vec3 v_shadow;
out int face_id;
void main() {
    int f = gl_PrimitiveID;
    vec3 N = v_rot * texelFetch(face_data, ivec2(2 * (f % face_cols), f / face_cols), 0).xyz;
    if (two_sided == 1 && !gl_FrontFacing) N = -N;
    if (dot(N, v_sun) > 0.0) atomicAdd(cnt[4u * (uint(v_k) * uint(n_faces) + uint(f))], 1u);
    face_id = f + 1;
}
