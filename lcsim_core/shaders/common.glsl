// Shared by the render passes: body-frame vertices of rigid parts, orthographic
// cameras given by a per-step basis (e1, e2, D) (camera on the +D side, looking
// along -D), and the tile of the atlas for each time step (= gl_InstanceID).
uniform sampler2D part_rot;        // (3 P) x K texels: rows of each part's rotation per step
uniform vec3 pivots[MAX_PARTS];
uniform float radius;              // orthographic half-width and half-depth, m
uniform ivec2 tiles;               // tiles per atlas row, rows
uniform int first_rotated;         // parts below this number are not rotated (0 or 1)

mat3 part_rotation(int part, int k) {
    vec3 r0 = texelFetch(part_rot, ivec2(3 * part + 0, k), 0).xyz;
    vec3 r1 = texelFetch(part_rot, ivec2(3 * part + 1, k), 0).xyz;
    vec3 r2 = texelFetch(part_rot, ivec2(3 * part + 2, k), 0).xyz;
    return transpose(mat3(r0, r1, r2));     // mat3() takes columns; rows given
}

// Clip-space position of body point p in the camera (e1, e2, D), in tile k.
vec4 tile_clip(vec3 p, vec3 e1, vec3 e2, vec3 D, int k) {
    vec2 uv = vec2(dot(p, e1), dot(p, e2)) / radius;          // in [-1, 1]
    vec2 t = vec2(k % tiles.x, k / tiles.x);
    vec2 xy = (t + 0.5 + 0.5 * uv) / vec2(tiles) * 2.0 - 1.0;
    return vec4(xy, -dot(p, D) / radius, 1.0);
}

// Shadow-map coordinates moved by the body-frame offset dp (normal-offset shadow lookups).
vec3 shadow_shift(vec3 dp, vec3 e1, vec3 e2, vec3 D) {
    return vec3(0.5 * vec2(dot(dp, e1), dot(dp, e2)) / (radius * vec2(tiles)), -0.5 * dot(dp, D) / radius);
}
