#version 330 core
// Writes the VALUE define, the pixel-centre uv and gl_FragCoord: checks defines and the
// fullscreen-triangle conventions of run_fragment_test.
in vec2 v_uv;
out vec4 frag;
uniform float u_scale;

void main() {
    frag = vec4(VALUE * u_scale, v_uv, gl_FragCoord.x + 1000.0 * gl_FragCoord.y);
}
