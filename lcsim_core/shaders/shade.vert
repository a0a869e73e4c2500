in vec3 in_pos;
in float in_part;
in vec3 in_se1;          // per instance: Sun and observer camera bases
in vec3 in_se2;
in vec3 in_sun;
in vec3 in_oe1;
in vec3 in_oe2;
in vec3 in_obs;
flat out mat3 v_rot;     // the part's rotation (same for every vertex of a part)
flat out vec3 v_sun;
flat out vec3 v_obs;
flat out int v_k;        // time step in the batch (the counting pass)
flat out vec3 v_se1;     // Sun image axes (normal-offset shadow lookups)
flat out vec3 v_se2;
out vec3 v_shadow;       // atlas texture coordinates and depth in the Sun view
void main() {
    int k = gl_InstanceID;
    int part = int(in_part + 0.5);
    vec3 p = in_pos;
    mat3 R = mat3(1.0);
    if (part >= first_rotated) {
        R = part_rotation(part, k);
        p = pivots[part] + R * (in_pos - pivots[part]);
    }
    v_rot = R;
    v_k = k;
    v_se1 = in_se1;
    v_se2 = in_se2;
    v_sun = in_sun;
    v_obs = in_obs;
    vec4 s = tile_clip(p, in_se1, in_se2, in_sun, k);
    v_shadow = vec3(0.5 * s.xy + 0.5, 0.5 * s.z + 0.5);
    gl_Position = tile_clip(p, in_oe1, in_oe2, in_obs, k);
}
