// Decoding of vector-quantised light fields (docs/METHOD.md §6; layout in render/vq_atlas.py,
// encoder in bake/vq.py). Included by lf_fields.glsl when COMPRESSED is set: lf_geometry,
// lf_ambient and lf_union then call these, so every lookup of the renderer (eye rays, light
// rays, other objects' depth) decodes with the same interpolation as the uncompressed fields.
//
// Per lookup: one texelFetch of the block word (indices cannot be filtered), then one
// hardware-bilinear fetch inside the codeword's tile. A codeword holds its block's texels plus
// the first row and column of the next block, so the 2x2 footprint of any lookup in the
// block's range lies inside the tile (the overlap texels are a second approximation of the
// next block's first texels). Codebook samplers take the names and units of the uncompressed
// atlas: u_geometry = geometry codewords, u_ambient = ambient codewords.
//
// Defines (render/vq_atlas.py VQAtlas.defines): VQ_BU, VQ_BV, VQ_BS, VQ_BT (block shape),
// VQ_GEOMETRY_BITS, VQ_AMBIENT_BITS (block word = geometry | ambient << GB | range class <<
// (GB+AB) | d0 << (GB+AB+2)), VQ_DEPTH_RANGE0 (the depth residual's range R of class 0 in
// focal-plane texels; class k has 2^k R), VQ_DEPTH_UNIT (unit of the offset d0 in texels).

#include "lf_fetch.glsl"

uniform usampler2DArray u_vq_index;  // R32UI block words
uniform sampler2DArray u_vq_union;   // R8 union coverage tiles
uniform vec2 u_vq_book_inv;          // 1 / geometry codebook layer size in texels
uniform vec2 u_vq_ambient_inv;       // 1 / ambient codebook layer size
uniform vec2 u_vq_union_inv;         // 1 / union layer size
uniform ivec2 u_vq_tiles;            // codeword tiles per row, per layer

vec3 lf_normal_decode(vec2 code);  // lf_fields.glsl

const uint VQ_GEOMETRY_MASK = (1u << uint(VQ_GEOMETRY_BITS)) - 1u;
const uint VQ_AMBIENT_MASK = (1u << uint(VQ_AMBIENT_BITS)) - 1u;
const int VQ_DEPTH_SHIFT = VQ_GEOMETRY_BITS + VQ_AMBIENT_BITS;
const ivec2 VQ_PATCH = ivec2(VQ_BS + 1, VQ_BT + 1);

// Block word of camera sample iuv at continuous texel coordinate tex (texel centres at j + 0.5,
// already clamped to the tile); local = the coordinate inside the codeword's tile.
uint vq_word(SlabRecord sr, ivec2 iuv, vec2 tex, int n_st, out vec2 local) {
    ivec2 nb = (ivec2(n_st) + ivec2(VQ_BS, VQ_BT) - 1) / ivec2(VQ_BS, VQ_BT);
    ivec2 b = clamp(ivec2(floor((tex - 0.5) / vec2(VQ_BS, VQ_BT))), ivec2(0), nb - 1);
    ivec2 ub = iuv / ivec2(VQ_BU, VQ_BV);
    ivec2 sub = iuv - ub * ivec2(VQ_BU, VQ_BV);
    local = vec2(sub * VQ_PATCH) + tex - vec2(b * ivec2(VQ_BS, VQ_BT));
    return LF_FETCH_VQ_INDEX(u_vq_index, ivec3(sr.place.yz + ub * nb + b, sr.place.x), 0).r;
}

// Codebook texture coordinate of position local inside codeword slot (inv: 1 / layer size).
// Float arithmetic (exact below 2^24 codewords): integer division is slow on some devices.
vec3 vq_book_coord(int slot, vec2 local, vec2 inv) {
    float row = floor((float(slot) + 0.5) / float(u_vq_tiles.x));
    float col = float(slot) - row * float(u_vq_tiles.x);
    float rows_per_layer = float(u_vq_tiles.y / u_vq_tiles.x);
    float layer = floor((row + 0.5) / rows_per_layer);
    row -= layer * rows_per_layer;
    vec2 tile = vec2(col, row) * vec2(ivec2(VQ_BU, VQ_BV) * VQ_PATCH);
    return vec3((tile + local) * inv, layer);
}

// A focal-plane texel of a tile (window = its tight window) in depth01 units.
float vq_texel01(vec2 window, SlabRay r, int n_st) {
    return max(window.x, window.y) / (float(n_st) * r.half_l.x);
}

// Unit of a block's depth offset d0: VQ_DEPTH_UNIT texels of the block's first camera-plane
// sample, at least 1/63 of depth01 (6 bits span the box; bake/vq_codec.py depth_units).
float vq_depth_unit(SlabRay r, ivec2 iuv, int n_st) {
    ivec2 first = (iuv / ivec2(VQ_BU, VQ_BV)) * ivec2(VQ_BU, VQ_BV);
    return max(VQ_DEPTH_UNIT * vq_texel01(lf_tile_window(r, first), r, n_st), 1.0 / 63.0);
}

vec2 vq_tex(vec2 st, vec2 window, int n_st) {
    return clamp(st_texel(st, window, n_st) + 0.5, vec2(0.5), vec2(float(n_st) - 0.5));
}

// As lf_geometry: x = coverage, y = slab-frame depth A, zw = oct normal code in [0, 1].
vec4 vq_geometry(SlabRecord sr, ivec2 iuv, vec2 st, SlabRay r, int n_st) {
    vec2 window = lf_tile_window(r, iuv);
    if (any(greaterThan(abs(st), window))) return vec4(0.0, r.half_l.x, 0.5, 0.5);
    vec2 local;
    uint w = vq_word(sr, iuv, vq_tex(st, window, n_st), n_st, local);
    vec4 g = LF_FETCH_GEOMETRY(u_geometry, vq_book_coord(sr.place.w + int(w & VQ_GEOMETRY_MASK), local, u_vq_book_inv), 0.0);
    float c = g.y;
    if (c < 1e-4) return vec4(0.0, r.half_l.x, 0.5, 0.5);
    // Centred channels: 128 + 127 v per texel, an affine map, so filtering commutes with it.
    vec3 cv = (g.xzw * 255.0 - 128.0) / 127.0;
    float texel01 = vq_texel01(window, r, n_st);
    uint depth_byte = w >> uint(VQ_DEPTH_SHIFT);   // range class (2 bits), d0 (6 bits)
    float range = VQ_DEPTH_RANGE0 * float(1u << (depth_byte & 3u));
    float depth01 = float(depth_byte >> 2u) * vq_depth_unit(r, iuv, n_st) + cv.x / c * range * texel01;
    return vec4(c, slab_depth_a(depth01 * 2.0 - 1.0, r.half_l.x), cv.yz / c * 0.5 + 0.5);
}

// As lf_ambient: rgb = sRGB albedo, a = D * coverage. D is not stored: in this project
// D = max(0, -n.d) exactly, so it follows from the decoded normal and the sample's slope (the
// compiler drops that geometry fetch wherever .a is unused, i.e. with the normal field).
vec4 vq_ambient(SlabRecord sr, ivec2 iuv, vec2 st, SlabRay r, int n_st) {
    vec2 window = lf_tile_window(r, iuv);
    vec2 local;
    uint w = vq_word(sr, iuv, vq_tex(st, window, n_st), n_st, local);
    int slot = sr.union_place.w + int((w >> uint(VQ_GEOMETRY_BITS)) & VQ_AMBIENT_MASK);
    vec3 rgb = LF_FETCH_AMBIENT(u_ambient, vq_book_coord(slot, local, u_vq_ambient_inv), 0.0).rgb;
    vec4 g = vq_geometry(sr, iuv, st, r, n_st);
    vec3 d = normalize(vec3(1.0, lf_camera_slope(iuv, r.n_uv)));
    float diffuse = max(0.0, -dot(lf_normal_decode(g.zw), d));
    return vec4(rgb, diffuse * g.x);
}

// As lf_union: the largest coverage over every camera-plane sample near st.
float vq_union(SlabRecord sr, vec2 st, SlabRay r, int n_uv, int n_st) {
    vec2 widest = r.half_l.yz + r.half_l.x;
    vec2 xy = vec2(sr.union_place.yz) + vq_tex(st, widest, n_st);
    return LF_FETCH_VQ_UNION(u_vq_union, vec3(xy * u_vq_union_inv, float(sr.union_place.x)), 0.0).r;
}
