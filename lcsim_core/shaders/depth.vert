in vec3 in_pos;
in float in_part;
in vec3 in_se1;          // per instance: Sun camera basis
in vec3 in_se2;
in vec3 in_sun;
void main() {
    int k = gl_InstanceID;
    int part = int(in_part + 0.5);
    vec3 p = in_pos;
    if (part >= first_rotated) {      // the bus (part 0) is usually not rotated
        mat3 R = part_rotation(part, k);
        p = pivots[part] + R * (in_pos - pivots[part]);
    }
    gl_Position = tile_clip(p, in_se1, in_se2, in_sun, k);
}
