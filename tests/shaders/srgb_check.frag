#version 330 core
// GLSL srgb_encode / srgb_decode of common.glsl on texel values, for comparison with NumPy.
#include "common.glsl"
uniform sampler2D u_values;
out vec4 frag;

void main() {
    float x = texelFetch(u_values, ivec2(gl_FragCoord.xy), 0).r;
    frag = vec4(srgb_encode(x), srgb_decode(x), srgb_encode(vec3(x)).g, LS_EPS);
}
