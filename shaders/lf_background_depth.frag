#version 330 core
// Light-field renderer, between passes 1 and 2: pixels with no surface get depth 0, so the
// shadow volumes of pass 2 (depth test "<") are culled there before their shader runs.
uniform sampler2D u_gposition;

void main() {
    if (texelFetch(u_gposition, ivec2(gl_FragCoord.xy), 0).w >= -0.5) discard;
    gl_FragDepth = 0.0;
}
