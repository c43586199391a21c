#include "slab.glsl"
#include "lf_fetch.glsl"

#ifndef COMPRESSED
#define COMPRESSED 0   // 1: vector-quantised fields (render/vq_atlas.py, lf_vq.glsl)
#endif

// Field lookups of the light-field renderer (docs/METHOD.md §5 steps 2, 4, 5).
//
// GPU layout (render/field_atlas.py): every baked slab of every object is one atlas of
// N_uv x N_uv tiles of N_st x N_st texels, placed in a layer of two 2D texture arrays:
//   u_ambient  RGBA16 : sRGB albedo (dilated into misses), diffuse D * coverage
//   u_geometry RGBA16 : depth01 * c, coverage c, octahedral normal (slab frame) * c
// Values are premultiplied by coverage, so a bilinear fetch divided by its coverage averages
// over hit samples only: interpolation never mixes the no-hit depth into a surface (no
// points invented in mid-air at silhouettes).

// Loops that a SIMD group leaves early: both sides of an if run for a whole group of
// fragments (llvmpipe masks them; GPUs diverge alike), but a loop ends once no fragment of
// the group is still in it. A rare retry written as one more pass of a loop is therefore
// paid only by the groups that need it, provided the compiler does not unroll the loop:
// PASSES(n) hides the trip count behind a uniform that is never set (always 0). The first
// pass runs for every group, even one no fragment enters (llvmpipe tests the mask at the end
// of a pass): measured, a loop over the occluders of each light's segment, in place of the
// shadow-volume pass, cost 20 ms of first passes on the demo, more than the volumes.
uniform int u_passes_offset;
#define PASSES(n) ((n) + u_passes_offset)

uniform sampler2DArray u_ambient;
uniform sampler2DArray u_geometry;
uniform vec2 u_atlas_inv;   // 1 / atlas layer size in texels

struct SlabRay {
    int k;          // slab index (SLAB_NAMES order)
    int rec;        // slab record, -1 when the slab was not baked
    vec3 o;         // ray origin in the slab frame (A, B, E), relative to the box centre
    vec2 slope;     // (u, v)
    vec2 st;        // crossing of the focal plane A = 0
    vec3 half_l;    // box half extents in the slab frame (h_a, h_b, h_e)
    vec2 window;    // tight focal-plane half windows (W_b, W_e) of this ray's own slope
    int n_uv;       // camera-plane samples per side
};

// One interpolation corner: a camera-plane sample and its weight.
struct Corner {
    ivec2 iuv;
    float w;
};

SlabRay lf_slab_ray(ObjectRecord ob, int k, vec3 o_obj, vec3 d_obj) {
    SlabRay r;
    r.k = k;
    r.rec = slab_record(ob, k);
    r.o = slab_local(k, o_obj, ob.center_scale.xyz);
    vec4 uvst = ray_to_uvst(k, o_obj, d_obj, ob.center_scale.xyz, ob.half_extent.xyz);
    r.slope = uvst.xy;
    r.st = uvst.zw;
    r.half_l = slab_half(k, ob.half_extent.xyz);
    r.window = slab_windows_at(k, ob.half_extent.xyz, r.slope);
    r.n_uv = ob.slab_rec45.z;
    return r;
}

// Focal-plane samples per side of a slab: its own (slabs of one object may differ, written in
// the slab record's w by render/lf_tables.py); vector-quantised fields have one for the object,
// and their slab record's w is their codebook base.
int lf_slab_st(ObjectRecord ob, SlabRecord sr) {
#if COMPRESSED
    return ob.slab_rec45.w;
#else
    return sr.place.w;
#endif
}

// Local (A, B, E) of the point at depth A on the ray.
vec3 lf_point(SlabRay r, float depth_a) {
    return vec3(depth_a, r.st + r.slope * depth_a);
}

// The four camera-plane samples around a slope, with bilinear weights.
void lf_corners(vec2 slope, int n_uv, out Corner c[4]) {
    vec2 f = clamp(uv_index(slope, n_uv), vec2(0.0), vec2(float(n_uv - 1)));
    ivec2 i0 = min(ivec2(floor(f)), ivec2(n_uv - 2));
    vec2 a = f - vec2(i0);
    c[0] = Corner(i0, (1.0 - a.x) * (1.0 - a.y));
    c[1] = Corner(i0 + ivec2(1, 0), a.x * (1.0 - a.y));
    c[2] = Corner(i0 + ivec2(0, 1), (1.0 - a.x) * a.y);
    c[3] = Corner(i0 + ivec2(1, 1), a.x * a.y);
}

vec2 lf_camera_slope(ivec2 iuv, int n_uv) {
    return vec2(uv_value(float(iuv.x), n_uv), uv_value(float(iuv.y), n_uv));
}

// Tight window of camera sample iuv: every tile was baked over the box's own shadow along
// its slope (slab_windows_at), so each corner maps st with its own window.
vec2 lf_tile_window(SlabRay r, ivec2 iuv) {
    return r.half_l.yz + abs(lf_camera_slope(iuv, r.n_uv)) * r.half_l.x;
}

// Atlas coordinate of focal-plane point st in the tile of camera sample iuv. Clamped half a
// texel inside the tile, so bilinear filtering never reads the neighbouring tile.
vec3 lf_atlas_coord(SlabRecord sr, ivec2 iuv, vec2 st, vec2 window, int n_st) {
    vec2 tex = clamp(st_texel(st, window, n_st) + 0.5, vec2(0.5), vec2(float(n_st) - 0.5));
    vec2 xy = vec2(sr.place.yz) + vec2(iuv) * float(n_st) + tex;
    return vec3(xy * u_atlas_inv, float(sr.place.x));
}

bool lf_inside_window(vec2 st, vec2 window) {
    return all(lessThanEqual(abs(st), window));
}

#if COMPRESSED
#include "lf_vq.glsl"
#endif

// Geometry fetch at one corner: x = coverage, y = slab-frame depth A, zw = oct normal code.
vec4 lf_geometry(SlabRecord sr, ivec2 iuv, vec2 st, SlabRay r, int n_st) {
#if COMPRESSED
    return vq_geometry(sr, iuv, st, r, n_st);
#else
    vec2 window = lf_tile_window(r, iuv);
    // Outside the tile's window this slope's rays miss the box: no surface.
    if (any(greaterThan(abs(st), window))) return vec4(0.0, r.half_l.x, 0.5, 0.5);
    vec4 g = LF_FETCH_GEOMETRY(u_geometry, lf_atlas_coord(sr, iuv, st, window, n_st), 0.0);
    float c = g.y;
    if (c < 1e-4) return vec4(0.0, r.half_l.x, 0.5, 0.5);
    return vec4(c, slab_depth_a(g.x / c * 2.0 - 1.0, r.half_l.x), g.zw / c);
#endif
}

// Union coverage at a focal-plane point: the largest coverage over every camera-plane sample
// (the slab's union tile, over the widest window, dilated by a texel so that it is
// conservative for every tile's tighter grid). Zero means every corner lookup at st would
// find nothing.
// One focal-plane texel of ray r's window, in slab units (the unit of biases and tolerances).
float lf_texel(SlabRay r, int n_st) {
    return 2.0 * max(r.window.x, r.window.y) / float(n_st);
}

float lf_union(SlabRecord sr, vec2 st, SlabRay r, int n_uv, int n_st) {
#if COMPRESSED
    return vq_union(sr, st, r, n_uv, n_st);
#else
    vec2 widest = r.half_l.yz + r.half_l.x;   // the union tile spans the widest window
    vec2 tex = clamp(st_texel(st, widest, n_st) + 0.5, vec2(0.5), vec2(float(n_st) - 0.5));
    vec2 xy = vec2(sr.union_place.yz) + tex;
    return LF_FETCH_GEOMETRY(u_geometry, vec3(xy * u_atlas_inv, float(sr.union_place.x)), 0.0).y;
#endif
}

// The four camera-plane corners' geometry at ray r's own (s, t).
void lf_geometry_at_st(SlabRecord sr, SlabRay r, Corner c[4], int n_st, out vec4 g[4]) {
    for (int i = 0; i < 4; ++i) g[i] = lf_geometry(sr, c[i].iuv, r.st, r, n_st);
}

vec4 lf_ambient(SlabRecord sr, ivec2 iuv, vec2 st, SlabRay r, int n_st) {
#if COMPRESSED
    return vq_ambient(sr, iuv, st, r, n_st);
#else
    return LF_FETCH_AMBIENT(u_ambient, lf_atlas_coord(sr, iuv, st, lf_tile_window(r, iuv), n_st), 0.0);
#endif
}

// Normal codes on the GPU are octahedral in the slab frame with the pole at -A (the bake's
// viewing direction), so the normals that face the bake rays sit far from the fold and
// bilinear filtering of codes stays continuous. Returns the local (A, B, E) normal.
vec3 lf_normal_decode(vec2 code) {
    vec3 v = oct_decode(code * 2.0 - 1.0);
    return vec3(-v.z, v.x, v.y);
}

vec3 lf_srgb_decode(vec3 c) {
    return mix(c / 12.92, pow((max(c, vec3(0.0)) + 0.055) / 1.055, vec3(2.4)), step(vec3(0.04045), c));
}

// Box of an object in object space: parametric [t0, t1] of o + t d inside the box.
vec2 lf_box_interval(ObjectRecord ob, vec3 o, vec3 d) {
    return box_interval(ob.center_scale.xyz - ob.half_extent.xyz, ob.center_scale.xyz + ob.half_extent.xyz, o, d);
}

const float COVERAGE_HIT = 0.5;

// Depth-corrected lookup (the Lumigraph's): every camera-plane sample re-aimed at the point
// of ray r at depth a, instead of reusing r's (s, t). Returns (coverage of the samples that see
// that point within tol, their mean depth, mean depth of every sample that sees a surface);
// st/g receive each corner's focal-plane point and fetch. The third value is the next guess of
// a fixed-point iteration: for a plane the error shrinks by the spread of the corner slopes
// around the ray's (a factor well under 1), so one step mends a guess that is off.
// One corner of reaim: its sample re-aimed at q (the point of ray r at depth a), fetched (st,
// g), and added to sums = (coverage within tol of a, its depth sum, coverage, depth sum).
void reaim_sample(SlabRecord sr, SlabRay r, Corner c, int n_uv, int n_st, vec3 q, float a, float tol,
                  out vec2 st, out vec4 g, inout vec4 sums) {
    st = q.yz - lf_camera_slope(c.iuv, n_uv) * q.x;
    g = lf_geometry(sr, c.iuv, st, r, n_st);
    float w = c.w * g.x * step(abs(g.y - a), tol);
    sums.x += w;
    sums.y += w * g.y;
    sums.z += c.w * g.x;
    sums.w += c.w * g.x * g.y;
}

// reaim's result from its sums.
vec3 reaim_result(vec4 sums, float a) {
    return vec3(sums.x, sums.x > 0.0 ? sums.y / sums.x : a, sums.z > 0.0 ? sums.w / sums.z : a);
}

vec3 reaim(SlabRecord sr, SlabRay r, Corner c[4], int n_uv, int n_st, float a, float tol,
           out vec2 st[4], out vec4 g[4]) {
    vec3 q = lf_point(r, a);
    vec4 sums = vec4(0.0);
    for (int i = 0; i < 4; ++i) reaim_sample(sr, r, c[i], n_uv, n_st, q, a, tol, st[i], g[i], sums);
    return reaim_result(sums, a);
}
