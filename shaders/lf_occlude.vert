#version 330 core
// Light-field renderer, pass 2 proxy: the shadow volume of one object's box for one light
// (the box and its extrusion away from the light, as a convex hull built on the CPU). Only
// the pixels it covers can be shadowed by that object, so the field lookups of ALGORITHM.md
// §5 step 6 run there and nowhere else. Drawn with the depth test against the G-buffer's
// depth: a receiver in front of the volume's front face cannot be inside it.
in vec3 in_position;   // world space (or clip xy when u_fullscreen)
uniform mat4 u_view_proj;
uniform int u_fullscreen;   // 1: the pair may shadow any pixel, cover the whole viewport

void main() {
    gl_Position = u_fullscreen == 1 ? vec4(in_position, 1.0) : u_view_proj * vec4(in_position, 1.0);
}
