uniform int mat_model[MAX_MATS];
uniform vec4 mat_p[MAX_MATS];
uniform vec4 mat_q[MAX_MATS];
flat in vec3 v_n;
flat in vec3 v_l;
flat in vec3 v_o;
flat in vec3 v_u;
flat in int v_mat;
out float value;
void main() {
    value = fr_nl(mat_model[v_mat], mat_p[v_mat], mat_q[v_mat], v_n, v_l, v_o, v_u);
}
