// Centroid samples of the facet engine for faces too small to be sure of a fragment:
// one point per (small face, step) at the face's centroid, in the observer view.
uniform sampler2D face_data;
uniform int face_cols;
uniform int two_sided;
uniform int closed;             // closed mesh (count.frag)
uniform float normal_offset;   // in tile pixels (see count.frag)
uniform float texel_m;         // tile pixel size, m
in vec3 in_cen;
in float in_part;
in float in_face;
in float in_rin;        // the face's inradius, m
in vec3 in_se1;
in vec3 in_se2;
in vec3 in_sun;
in vec3 in_oe1;
in vec3 in_oe2;
in vec3 in_obs;
flat out int v_k;
flat out int v_slot;
flat out int v_face;
flat out vec3 v_off;    // observer-view clip coordinates of the point one pixel off the face along N
flat out float v_nl;
flat out float v_no;
out vec3 v_shadow;
void main() {
    int k = gl_InstanceID;
    int part = int(in_part + 0.5);
    int f = int(in_face + 0.5);
    vec3 p = in_cen;
    mat3 R = mat3(1.0);
    if (part >= first_rotated) {
        R = part_rotation(part, k);
        p = pivots[part] + R * (in_cen - pivots[part]);
    }
    vec3 N = R * texelFetch(face_data, ivec2(2 * (f % face_cols), f / face_cols), 0).xyz;
    if (two_sided == 1 && dot(N, in_obs) < 0.0) N = -N;
    v_nl = dot(N, in_sun);
    v_no = dot(N, in_obs);
    v_k = k;
    v_slot = gl_VertexID;
    v_face = f;
    vec4 s = tile_clip(p, in_se1, in_se2, in_sun, k);
    v_shadow = vec3(0.5 * s.xy + 0.5, 0.5 * s.z + 0.5)
               + shadow_shift(N * (normal_offset * (closed == 1 ? 1.0 - max(v_nl, 0.0) : 1.0) * texel_m), in_se1, in_se2, in_sun);
    v_off = tile_clip(p + N * texel_m, in_oe1, in_oe2, in_obs, k).xyz;     // one pixel off, along N
    gl_PointSize = 1.0;
    // clipped away: unlit, facing away, or sure to have fragments of its own (projected
    // inradius >= inradius x N.O > 0.75 px: the face contains a pixel centre)
    if (v_nl <= 0.0 || v_no <= 0.0 || in_rin * v_no > 0.75 * texel_m) gl_Position = vec4(2.0, 2.0, 2.0, 1.0);
    else gl_Position = tile_clip(p, in_oe1, in_oe2, in_obs, k);
}
