#version 330 core
// One triangle covering the viewport, no vertex buffer (draw 3 vertices of an empty VAO).
// v_uv is (x + 0.5) / W, (y + 0.5) / H at pixel centres: [0,1] across the viewport.
out vec2 v_uv;

void main() {
    vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));  // (0,0) (2,0) (0,2)
    v_uv = p;
    gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}
