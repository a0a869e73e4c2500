// Centroid sample: 1 = drawn, +1 when it is seen (observer depth of the face-ID pass,
// slope-scaled bias) and lit (shadow map), +2 when the shadow filter is undecided.
layout(std430, binding = 1) buffer Cen { uint cen[]; };
uniform sampler2DShadow shadow_map;   // nearest surface to the Sun (front faces; both sides when open)
uniform sampler2DShadow shadow_back;  // closed meshes: nearest back faces (the far side of each solid)
uniform int closed;
uniform float bias_front;             // texels per unit tan(incidence), front-face test
uniform sampler2D obs_depth;
uniform isampler2D id_map;
uniform sampler2D face_data;
uniform int face_cols;
flat in int v_face;
uniform int n_small;
uniform int use_shadow;
uniform float bias_const;
uniform float bias_slope;
flat in int v_k;
flat in int v_slot;
flat in vec3 v_off;
flat in float v_nl;
flat in float v_no;
in vec3 v_shadow;
void main() {
    float texel = 1.0 / float(textureSize(obs_depth, 0).x / tiles.x);
    float tan_o = sqrt(max(1.0 - v_no * v_no, 0.0)) / max(v_no, 1e-3);
    float d = texelFetch(obs_depth, ivec2(gl_FragCoord.xy), 0).r;
    // Seen? Two tests, as this face covers no pixel centre of its own: (a) the centroid
    // against the face-ID pass at its pixel: seen when the pixel is background, holds a
    // coplanar neighbour, or a surface less than half a pixel (+ slope) in front; (b) the
    // point one pixel off the face along N (v_off) against the depth at its own pixel
    // (like the Sun test's normal offset). (b) decides; they disagree: undecided.
    int g = texelFetch(id_map, ivec2(gl_FragCoord.xy), 0).r - 1;
    bool coplanar = false;
    if (g >= 0) {
        ivec2 ag = ivec2(2 * (g % face_cols), g / face_cols), af = ivec2(2 * (v_face % face_cols), v_face / face_cols);
        vec4 ng = texelFetch(face_data, ag, 0), nf = texelFetch(face_data, af, 0);
        float hg = texelFetch(face_data, ag + ivec2(1, 0), 0).w, hf = texelFetch(face_data, af + ivec2(1, 0), 0).w;
        coplanar = int(ng.w + 0.5) / 64 == int(nf.w + 0.5) / 64 && dot(ng.xyz, nf.xyz) > 0.999999
                   && abs(hg - hf) <= 1e-5 * radius;
    }
    bool seen_c = g < 0 || coplanar
                  || gl_FragCoord.z - d - bias_const <= texel * (0.5 + 0.75 * min(tan_o, 1.0));
    ivec2 size = textureSize(id_map, 0);
    ivec2 po = clamp(ivec2((0.5 * v_off.xy + 0.5) * vec2(size)), ivec2(0), size - 1);
    bool seen = texelFetch(id_map, po, 0).r == 0
                || 0.5 * v_off.z + 0.5 - bias_const <= texelFetch(obs_depth, po, 0).r;
    bool tie = seen != seen_c;
    float vis = 1.0;
    if (use_shadow == 1) {
        float tan_i = sqrt(max(1.0 - v_nl * v_nl, 0.0)) / v_nl;
        float stexel = 1.0 / float(textureSize(shadow_map, 0).x / tiles.x);
        float b = bias_const + bias_slope * stexel * min(tan_i, 10.0);
        vis = texture(shadow_map, vec3(v_shadow.xy, v_shadow.z - b));
        if (closed == 1)     // as count.frag
            vis = min(texture(shadow_back, vec3(v_shadow.xy, v_shadow.z - b)),
                      texture(shadow_map, vec3(v_shadow.xy, v_shadow.z - bias_const - bias_front * stexel * min(tan_i, 10.0))));
    }
    uint v = 1u + ((seen && vis >= 0.5) ? 1u : 0u) + ((tie || (vis > 0.0 && vis < 1.0)) ? 2u : 0u);
    cen[uint(v_k) * uint(n_small) + uint(v_slot)] = v;
}
