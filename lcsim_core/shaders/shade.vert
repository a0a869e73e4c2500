in vec3 in_pos;
in vec3 in_normal;
in vec3 in_tangent;
in float in_part;
in float in_mat;
in vec3 in_sun;          // per instance
in vec3 in_obs;          // per instance
flat out vec3 v_normal;
flat out vec3 v_tangent;
flat out int v_mat;
flat out vec3 v_sun;
flat out vec3 v_obs;
out vec3 v_shadow;       // atlas texture coordinates and depth in the Sun view
void main() {
    int k = gl_InstanceID;
    int part = int(in_part + 0.5);
    mat3 R = part_rotation(part, step0 + k);
    vec3 p = pivots[part] + R * (in_pos - pivots[part]);
    v_normal = R * in_normal;
    v_tangent = R * in_tangent;
    v_mat = int(in_mat + 0.5);
    v_sun = in_sun;
    v_obs = in_obs;
    vec4 s = tile_clip(p, in_sun, k);
    v_shadow = vec3(0.5 * s.xy + 0.5, 0.5 * s.z + 0.5);
    gl_Position = tile_clip(p, in_obs, k);
}
