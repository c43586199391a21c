#version 330 core
// The hardware limit of the light-field renderer (bench/fetch_limit.py): per pixel, exactly
// the texture fetches the renderer's three passes made there in a measured frame, and
// nothing else (no slab math, no shading, no G-buffer writes). The light-field frame time
// divided by this shader's time says how close the renderer is to what the device can fetch.
//
// Same kind of fetches: bilinear textureLod on the light-field atlas' own texture arrays
// (geometry RGBA16, ambient RGBA8) and texelFetch on a screen-sized RGBA32F texture standing
// for the G-buffer / visibility reads; with VQ fields also texelFetch on the block-index
// array and bilinear fetches on the union array. The counts come from u_counts (one
// texelFetch more per pixel than the renderer makes, stated in the report).
//
// Addresses are the cheapest the renderer's pattern allows, so that the replay is a floor (a
// loose one on llvmpipe, in the renderer's favour: each loop below runs its first pass at
// every pixel, count or no count; bench/fetch_limit.py):
// fetches come in groups of four, one per camera-plane corner (four neighbouring tiles of one
// layer), at a focal-plane point that moves u_step texels per pixel (neighbouring pixels read
// neighbouring texels, as a real lookup does); each further group of a pixel reads the same
// tiles half a texel further on (as the re-aimed lookups do). No per-fetch address math
// beyond one add.

uniform sampler2DArray u_ambient;
uniform sampler2DArray u_geometry;
uniform usampler2DArray u_index;   // VQ block words (R32UI), nearest
uniform sampler2DArray u_union;    // VQ union tiles (R8), bilinear
uniform sampler2D u_screen;
uniform usampler2D u_counts;   // x geometry, y ambient, z screen, w VQ index | union << 16
uniform vec3 u_atlas;          // atlas layer width, height (texels), layers
uniform float u_tile;          // focal-plane texels per tile side (N_st)
uniform float u_step;          // focal-plane texels per pixel
uniform float u_layer;         // atlas layer read

layout(location = 0) out vec4 frag_color;

vec3 bench_corner(uint i, vec2 base, float group_step) {
    vec2 corner = vec2(float(i & 1u), float((i >> 1u) & 1u)) * u_tile;
    return vec3((base + corner + float(i >> 2u) * group_step) / u_atlas.xy, u_layer);
}

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    uvec4 n = texelFetch(u_counts, px, 0);
    // Focal-plane point of this pixel inside a tile, kept off the tile's last texel.
    vec2 base = mod(gl_FragCoord.xy * u_step, u_tile - 2.0) + 0.5;
    vec4 acc = vec4(0.0);
    for (uint i = 0u; i < n.x; ++i)
        acc += textureLod(u_geometry, bench_corner(i, base, 0.5), 0.0);
    for (uint i = 0u; i < n.y; ++i)
        acc += textureLod(u_ambient, bench_corner(i, base, 0.5), 0.0);
    uint n_index = n.w & 0xFFFFu, n_union = n.w >> 16u;
    ivec3 isize = textureSize(u_index, 0);
    uvec4 words = uvec4(0u);
    for (uint i = 0u; i < n_index; ++i)
        words += texelFetch(u_index, ivec3(min(px / 2 + ivec2(int(i & 3u), 0), isize.xy - 1), 0), 0);
    acc += vec4(words & 1u);
    vec2 usize = vec2(textureSize(u_union, 0).xy);
    for (uint i = 0u; i < n_union; ++i)
        acc += textureLod(u_union, vec3((base + float(i) * 0.5) / usize, 0.0), 0.0);
    ivec2 last = textureSize(u_screen, 0) - 1;
    for (uint i = 0u; i < n.z; ++i)   // a neighbour per iteration: no loop-invariant load to hoist
        acc += texelFetch(u_screen, min(px + ivec2(int(i & 1u), int((i >> 1u) & 1u)), last), 0);
    frag_color = acc;
}
