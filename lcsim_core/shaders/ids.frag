// Observer-view face-ID pass: each pixel keeps 1 + the index of the face nearest the
// observer (0 = background). The counting pass (count.frag) compares its own face
// index with this, so "visible" is decided on the very pixel grid it counts on.
out int face_id;
void main() {
    face_id = gl_PrimitiveID + 1;
}
