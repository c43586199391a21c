#version 330 core
// Light-field renderer, between passes 2 and 3: the depth buffer (the G-buffer's, no longer
// needed once the shadow volumes are drawn) gets a class per pixel, so that two lighting draws
// are each culled by the depth test to their own pixels before their shader runs: 0.25 for
// the objects that cannot shadow themselves (u_skip: convex primitives seen from outside,
// planes; lf_shade.frag SELF_SHADOW_LOOKUP 0), 0.75 for the others, 0.5 for the background
// (neither draw).
uniform sampler2D u_gposition;
uniform uvec2 u_skip;   // bit masks of the objects that skip the self-shadow lookup

void main() {
    float w = texelFetch(u_gposition, ivec2(gl_FragCoord.xy), 0).w;
    int obj = int(max(w, 0.0) + 0.5);
    uint bits = obj < 32 ? u_skip.x : u_skip.y;
    bool skip = ((bits >> uint(obj % 32)) & 1u) != 0u;
    gl_FragDepth = w < -0.5 ? 0.5 : (skip ? 0.25 : 0.75);
}
