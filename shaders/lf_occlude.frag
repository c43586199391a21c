#version 330 core
// Light-field renderer, pass 2 (shadows between objects, docs/METHOD.md §5 step 6): for the
// surface point P of each covered pixel (from the G-buffer) and one (light, occluder) pair,
// look the segment P -> light up in the occluder's depth field. The result is blended with
// MIN into the light's channel of its visibility target (1 in the other channels and in the
// other VIS_TARGETS targets of the draw), so several occluders combine.
#define LF_PASS_INDEX 1             // lf_fetch.glsl
#define LF_EARLY_FRAGMENT_TESTS 1   // depth and stencil tests cull the volumes' fragments first
#include "lf_fetch.glsl"
#include "lf_scene.glsl"
#include "lf_fields.glsl"
#include "lf_light.glsl"
#include "lf_dither.glsl"

#ifndef MESH_SHADOWS
#define MESH_SHADOWS 0
#endif
// MESH_SHADOWS 1: an occluder that casts from its mesh does so at the pixels where its mesh
// would be drawn (lf_dither.glsl), for the lights with a tile in the shadow maps of
// render/lf_mesh_shadows.py: this program skips those pixels, and the lighting pass tests
// every pixel against the light's map (lf_shade.frag).

#ifndef FIELD_MAPS
#define FIELD_MAPS 0
#endif
#if FIELD_MAPS
#define FIELD_MAP_BLOCK_ONLY 1
#include "field_shadow.glsl"
#endif
// FIELD_MAPS 1: the lights with a shadow map of the fields (render/lf_field_shadows.py) draw
// volumes only for the occluders that cast from them at some pixels, and at those alone.

#ifndef REVERSE_LOOKUP
#define REVERSE_LOOKUP 1
#endif
// REVERSE_LOOKUP 0: the program of the (light, occluder) pairs whose light lies provably far
// outside the occluder's box (kind 0: render/lf_geometry.py near_light), where the
// depth-corrected lookup's start from P's end below can never be taken. A SIMD machine runs an
// if's body whenever one fragment of the group takes it (llvmpipe whenever it is there), so
// the branch is compiled out for them.

uniform sampler2D u_gposition;
flat in int v_occluder;     // object index j
flat in int v_light;        // light index l
flat in vec3 v_light_obj;   // the light in j's object space

#ifndef VIS_TARGETS
#define VIS_TARGETS 1
#endif
// The draw's visibility targets (render/lf_occlusion.py: four lights each, light l in channel
// l % 4 of target (l / 4) % VIS_TARGETS of its group).
layout(location = 0) out vec4 vis_out0;
#if VIS_TARGETS > 1
layout(location = 1) out vec4 vis_out1;
#endif
#if VIS_TARGETS > 2
layout(location = 2) out vec4 vis_out2;
#endif
#if VIS_TARGETS > 3
layout(location = 3) out vec4 vis_out3;
#endif
#if VIS_TARGETS > 4
layout(location = 4) out vec4 vis_out4;
#endif
#if VIS_TARGETS > 5
layout(location = 5) out vec4 vis_out5;
#endif
#if VIS_TARGETS > 6
layout(location = 6) out vec4 vis_out6;
#endif
#if VIS_TARGETS > 7
layout(location = 7) out vec4 vis_out7;
#endif

// The visibility v of light v_light into its channel, 1 elsewhere (MIN-blended).
void write_visibility(float v) {
    vec4 out_v = vec4(1.0);
    out_v[v_light % 4] = v;
    int slot = (v_light / 4) % VIS_TARGETS;
    vis_out0 = slot == 0 ? out_v : vec4(1.0);
#if VIS_TARGETS > 1
    vis_out1 = slot == 1 ? out_v : vec4(1.0);
#endif
#if VIS_TARGETS > 2
    vis_out2 = slot == 2 ? out_v : vec4(1.0);
#endif
#if VIS_TARGETS > 3
    vis_out3 = slot == 3 ? out_v : vec4(1.0);
#endif
#if VIS_TARGETS > 4
    vis_out4 = slot == 4 ? out_v : vec4(1.0);
#endif
#if VIS_TARGETS > 5
    vis_out5 = slot == 5 ? out_v : vec4(1.0);
#endif
#if VIS_TARGETS > 6
    vis_out6 = slot == 6 ? out_v : vec4(1.0);
#endif
#if VIS_TARGETS > 7
    vis_out7 = slot == 7 ? out_v : vec4(1.0);
#endif
}

void main() {
    LF_COUNT_INVOCATION();
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec4 gp = LF_FETCH_SCREEN(u_gposition, px, 0);
    int obj = int(gp.w + 0.5);
    if (obj == v_occluder) discard;   // the occluder itself (the background is culled: stencil)
#if MESH_SHADOWS
    if (mesh_light(v_light) && lf_dither_mesh(gl_FragCoord.xy, object_mesh_cast(v_occluder))) discard;
#endif
#if FIELD_MAPS
    // a mapped light's occluder casts from its volume at the pixels of its volume share, from
    // the light's map at the others (field_shadow.glsl)
    if (field_map_light(v_light) && lf_dither_threshold(gl_FragCoord.xy) >= field_map_volume(v_occluder)) discard;
#endif
    ObjectRecord oj = object_record(v_occluder);
    vec3 lj = v_light_obj;
    vec3 pj = (oj.world_to_obj * vec4(gp.xyz, 1.0)).xyz;
    if (pj == lj) discard;   // P at the light: no segment (nor a direction to normalize)
    vec2 iv = lf_box_interval(oj, lj, pj - lj);
    if (iv.x >= iv.y || iv.y <= 0.0 || iv.x >= 1.0) discard;   // the segment misses the box
    // The field holds the first surface of the line only. When that surface lies behind the
    // light, or within a texel of it (a light on or inside the occluder), it hides what lies
    // between the light and P: look the segment up from P's end instead.
    vec3 dir = normalize(pj - lj);
    int k = slab_of(dir);
    SlabRay r = lf_slab_ray(oj, k, lj, dir);
    if (r.rec < 0) discard;   // not baked: casts no shadow (documented)
    SlabRecord sr = slab_records[r.rec];
    int n_uv = oj.slab_rec45.z, n_st = lf_slab_st(oj, sr);
    // No sample of the object sees anything at the line's focal-plane point: nothing on it.
    if (lf_union(sr, r.st, r, n_uv, n_st) <= 0.0) discard;
    float texel = lf_texel(r, n_st);
    Corner c[4];
    lf_corners(r.slope, n_uv, c);
    vec3 target = pj;
#if DEPTH_CORRECTION
    // The lookup (lf_light.glsl occlusion_at) as one loop, a step per pass: each fetches the
    // four samples re-aimed at a depth `aim` (at 0, the focal plane: the light ray's own
    // (s, t), whose fetches give the candidate Q). The four fetches of a step are independent
    // of each other (a GPU overlaps their latency); a step depends on the one before. The
    // same samples and sums as reaim, first_after and occluded_fraction, a corner at a time.
    // Steps: 0 candidates (again from P's end, see above, when the first surface lies at the
    // light), 1 re-aimed at Q, 2 once more (a fixed-point step, when the samples disagree on Q).
    float v = 1.0;
    int stage = 0;
    bool reverse = false;
    float aim = 0.0, tol = 0.0, bias = u_bias_scale * texel, a_light = r.o.x;
    float p_a = slab_local(k, target, oj.center_scale.xyz).x;
    vec3 q = vec3(0.0, r.st);   // lf_point(r, aim)
    vec4 sums = vec4(0.0);      // reaim's
    float occluded = 0.0, cand = 1e30, first = 1e30;
    for (int pass = 0; pass < PASSES(3 + REVERSE_LOOKUP); ++pass) {
        for (int i = 0; i < 4; ++i) {   // a constant trip count: unrolled
            vec2 st_i;
            vec4 g;
            reaim_sample(sr, r, c[i], n_uv, n_st, q, aim, tol, st_i, g, sums);
            cand = first_after(cand, g, a_light);
#if REVERSE_LOOKUP
            first = first_after(first, g, -1e30);   // the nearest surface the samples see
#endif
#if SOFT_SHADOWS
            occluded += occluded_sample(c[i], g, p_a, bias, a_light);
#endif
        }
        vec3 res = reaim_result(sums, aim);
        float step_occluded = occluded;
        sums = vec4(0.0);   // the next step's
        occluded = 0.0;
        if (stage == 0) {
#if REVERSE_LOOKUP
            if (!reverse && first < 1e29 && first <= a_light + bias) {
                // The first surface lies behind the light or within a texel of it (see
                // above): the segment is looked up from P's end, its candidates next.
                reverse = true;
                target = lj;
                k = slab_of(-dir);
                r = lf_slab_ray(oj, k, pj, -dir);
                if (r.rec < 0) discard;
                sr = slab_records[r.rec];
                n_st = lf_slab_st(oj, sr);
                texel = lf_texel(r, n_st);
                bias = u_bias_scale * texel;
                a_light = r.o.x;
                p_a = slab_local(k, target, oj.center_scale.xyz).x;
                lf_corners(r.slope, n_uv, c);
                q = vec3(0.0, r.st);
                cand = 1e30;
                continue;
            }
#endif
            aim = cand;
            if (aim > 1e29 || aim >= p_a - bias) break;   // nothing before P: lit
            tol = 3.0 * texel + bias;
            stage = 1;
        } else if (stage == 1 && res.x < COVERAGE_HIT) {
            aim = res.z;
            stage = 2;
        } else {
#if SOFT_SHADOWS
            v = 1.0 - step_occluded;
#else
            v = 1.0 - step(COVERAGE_HIT, res.x) * step(res.y, p_a - bias) * step(a_light + bias, res.y);
#endif
            break;
        }
        q = lf_point(r, aim);
    }
#else
    vec4 g0[4];
    lf_geometry_at_st(sr, r, c, n_st, g0);
    float first = first_after(g0, -1e30);   // the nearest surface the samples see
    bool reverse = first < 1e29 && first <= r.o.x + u_bias_scale * texel;
    float unused;
    float v = light_lookup(oj, reverse ? pj : lj, reverse ? lj : pj, false, 0.0, false, unused);
#endif
    if (v >= 1.0) discard;   // lit: MIN with 1 changes nothing, skip the blend
    write_visibility(v);
}
