#version 330 core
// A cleared texel of the lights' shadow maps of the fields: nothing along its ray (the
// distance render/lf_field_shadows.py CLEAR_DISTANCE, no object).
uniform float u_clear_distance;
layout(location = 0) out vec2 map_out;

void main() {
    map_out = vec2(u_clear_distance, -1.0);
}
