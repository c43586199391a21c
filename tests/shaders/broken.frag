#version 330 core
#include "broken_part.glsl"
out vec4 frag;
void main() { frag = vec4(helper()); }
