// Shared by the render passes: body-frame vertices of rigid parts, orthographic
// cameras along a unit direction D, and the tile of the atlas for each time step.
uniform sampler2D part_rot;        // (3 P) x K texels: rows of each part's rotation per step
uniform vec3 pivots[MAX_PARTS];
uniform float radius;              // orthographic half-width and half-depth, m
uniform ivec2 tiles;               // tiles per atlas row, rows
uniform int step0;                 // first step of this call in part_rot

void basis(vec3 D, out vec3 e1, out vec3 e2) {
    vec3 a = abs(D.x) < 0.9 ? vec3(1.0, 0.0, 0.0) : vec3(0.0, 1.0, 0.0);
    e1 = normalize(cross(a, D));
    e2 = cross(D, e1);
}

mat3 part_rotation(int part, int k) {
    vec3 r0 = texelFetch(part_rot, ivec2(3 * part + 0, k), 0).xyz;
    vec3 r1 = texelFetch(part_rot, ivec2(3 * part + 1, k), 0).xyz;
    vec3 r2 = texelFetch(part_rot, ivec2(3 * part + 2, k), 0).xyz;
    return transpose(mat3(r0, r1, r2));     // mat3() takes columns; rows given
}

// Clip-space position of body point p seen along D (camera on the +D side), in tile k.
vec4 tile_clip(vec3 p, vec3 D, int k) {
    vec3 e1, e2;
    basis(D, e1, e2);
    vec2 uv = vec2(dot(p, e1), dot(p, e2)) / radius;          // in [-1, 1]
    vec2 t = vec2(k % tiles.x, k / tiles.x);
    vec2 xy = (t + 0.5 + 0.5 * uv) / vec2(tiles) * 2.0 - 1.0;
    return vec4(xy, -dot(p, D) / radius, 1.0);
}
