#version 330 core
// Light-field renderer, after pass 1: pixels with no surface get depth 0, so the shadow
// volumes of pass 2 and the lighting pass (both depth test "<") are culled there before
// their shader runs.
uniform sampler2D u_gposition;

void main() {
    if (texelFetch(u_gposition, ivec2(gl_FragCoord.xy), 0).w >= -0.5) discard;
    gl_FragDepth = 0.0;
}
