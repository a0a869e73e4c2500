// Evaluation of fr_nl for tests: one (N, L, O, U, material) per point, drawn as one
// pixel of a float target; the fragment shader (eval_brdf.frag) runs brdf.glsl.
uniform int width;
uniform int height;
in vec3 in_n;
in vec3 in_l;
in vec3 in_o;
in vec3 in_u;
in float in_mat;
flat out vec3 v_n;
flat out vec3 v_l;
flat out vec3 v_o;
flat out vec3 v_u;
flat out int v_mat;
void main() {
    int i = gl_VertexID;
    vec2 px = vec2(i % width, i / width) + 0.5;
    gl_Position = vec4(px / vec2(width, float(height)) * 2.0 - 1.0, 0.0, 1.0);
    v_n = in_n; v_l = in_l; v_o = in_o; v_u = in_u;
    v_mat = int(in_mat + 0.5);
}
