// Transform-feedback evaluation of fr_nl for tests: one (N, L, O, U, material) per vertex.
uniform int mat_model[MAX_MATS];
uniform vec4 mat_p[MAX_MATS];
uniform vec4 mat_q[MAX_MATS];
in vec3 in_n;
in vec3 in_l;
in vec3 in_o;
in vec3 in_u;
in float in_mat;
out float out_val;
void main() {
    int m = int(in_mat + 0.5);
    out_val = fr_nl(mat_model[m], mat_p[m], mat_q[m], in_n, in_l, in_o, in_u);
}
