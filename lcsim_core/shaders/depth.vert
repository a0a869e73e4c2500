in vec3 in_pos;
in float in_part;
in vec3 in_sun;          // per instance
void main() {
    int k = gl_InstanceID;
    int part = int(in_part + 0.5);
    mat3 R = part_rotation(part, step0 + k);
    vec3 p = pivots[part] + R * (in_pos - pivots[part]);
    gl_Position = tile_clip(p, in_sun, k);
}
