#version 330 core
// The hardware limit of the light-field renderer (bench/fetch_limit.py): per pixel, exactly
// the texture fetches the renderer's three passes made there in a measured frame, and
// nothing else (no slab math, no shading, no G-buffer writes). The light-field frame time
// divided by this shader's time says how close the renderer is to what the device can fetch.
//
// Same kind of fetches: bilinear textureLod on the light-field atlas' own texture arrays
// (geometry RGBA16, ambient RGBA8) and texelFetch on a screen-sized RGBA32F texture standing
// for the G-buffer / visibility reads. The counts come from u_counts (one texelFetch more
// per pixel than the renderer makes, stated in the report).
//
// Addresses copy the renderer's access pattern: fetches come in groups of four, one per
// camera-plane corner (four neighbouring tiles of one layer), at a focal-plane point that
// moves u_step texels per pixel, so neighbouring pixels read neighbouring texels as a real
// lookup does; each group of a pixel reads another tile set (another lookup).

uniform sampler2DArray u_ambient;
uniform sampler2DArray u_geometry;
uniform sampler2D u_screen;
uniform usampler2D u_counts;   // x geometry, y ambient, z screen fetches of this pixel
uniform vec3 u_atlas;          // atlas layer width, height (texels), layers
uniform float u_tile;          // focal-plane texels per tile side (N_st)
uniform float u_step;          // focal-plane texels per pixel

layout(location = 0) out vec4 frag_color;

uint bench_hash(uint x) {
    x ^= x >> 16;
    x *= 0x7feb352du;
    x ^= x >> 15;
    x *= 0x846ca68bu;
    x ^= x >> 16;
    return x;
}

vec3 bench_coord(uint i, vec2 st) {
    uint group = i / 4u;
    uint corner = i % 4u;
    vec2 tiles = max(floor(u_atlas.xy / u_tile) - 1.0, vec2(1.0));
    uint h = bench_hash(group * 2654435761u + 12345u);
    vec2 tile = vec2(float(h % uint(tiles.x)), float((h / 65536u) % uint(tiles.y)));
    tile += vec2(float(corner & 1u), float(corner >> 1u));
    vec2 texel = tile * u_tile + clamp(mod(st, u_tile - 1.0) + 0.5, vec2(0.5), vec2(u_tile - 0.5));
    float layer = float(bench_hash(group + 777u) % uint(u_atlas.z));
    return vec3(texel / u_atlas.xy, layer);
}

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    uvec4 n = texelFetch(u_counts, px, 0);
    vec2 st = gl_FragCoord.xy * u_step;
    vec4 acc = vec4(0.0);
    for (uint i = 0u; i < n.x; ++i)
        acc += textureLod(u_geometry, bench_coord(i, st), 0.0);
    for (uint i = 0u; i < n.y; ++i)
        acc += textureLod(u_ambient, bench_coord(i + 1000u, st), 0.0);
    ivec2 last = textureSize(u_screen, 0) - 1;
    for (uint i = 0u; i < n.z; ++i)   // a neighbour per iteration: no loop-invariant load to hoist
        acc += texelFetch(u_screen, min(px + ivec2(int(i & 1u), int((i >> 1u) & 1u)), last), 0);
    frag_color = acc;
}
