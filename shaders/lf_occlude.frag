#version 330 core
// Light-field renderer, pass 2 (shadows between objects, ALGORITHM.md §5 step 6): for the
// surface point P of each covered pixel (from the G-buffer) and one (light, occluder) pair,
// look the segment P -> light up in the occluder's depth field. The result is blended with
// MIN into the light's channel of a visibility target (1 in the other channels), so several
// occluders combine.
#include "lf_scene.glsl"
#include "lf_fields.glsl"
#include "lf_light.glsl"

uniform sampler2D u_gposition;
flat in int v_occluder;     // object index j
flat in int v_light;        // light index l
flat in vec3 v_light_obj;   // the light in j's object space

layout(location = 0) out vec4 vis_out;

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec4 gp = texelFetch(u_gposition, px, 0);
    int obj = int(gp.w + 0.5);
    if (gp.w < -0.5 || obj == v_occluder) discard;   // background, or the occluder itself
    ObjectRecord oj = objects[v_occluder];
    vec3 lj = v_light_obj;
    vec3 pj = (oj.world_to_obj * vec4(gp.xyz, 1.0)).xyz;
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
    int n_uv = oj.slab_rec45.z, n_st = oj.slab_rec45.w;
    // No sample of the object sees anything at the line's focal-plane point: nothing on it.
    if (lf_union(sr, r.st, r, n_uv, n_st) <= 0.0) discard;
    float texel = lf_texel(r, n_st);
    Corner c[4];
    vec4 g0[4];
    vec3 target = pj;
    bool reverse = false;
    // When the first surface lies behind the light or within a texel of it (see above), the
    // segment is looked up from P's end: a second pass of the loop (PASSES, lf_fields.glsl).
    for (int pass = 0; pass < PASSES(2); ++pass) {
        if (pass == 1) {
            target = lj;
            k = slab_of(-dir);
            r = lf_slab_ray(oj, k, pj, -dir);
            if (r.rec < 0) discard;
            sr = slab_records[r.rec];
            texel = lf_texel(r, n_st);
        }
        lf_corners(r.slope, n_uv, c);
        lf_geometry_at_st(sr, r, c, n_st, g0);   // they serve the candidate search too
        if (pass == 1) break;
        float first = 1e30;
        for (int i = 0; i < 4; ++i)
            if (g0[i].x > 0.25) first = min(first, g0[i].y);
        reverse = first < 1e29 && first <= r.o.x + u_bias_scale * texel;
        if (!reverse || DEPTH_CORRECTION == 0) break;
    }
    float unused;
#if DEPTH_CORRECTION
    float p_a = slab_local(k, target, oj.center_scale.xyz).x;
    float v = 1.0 - occlusion_at(sr, r, c, g0, n_uv, n_st, p_a, u_bias_scale * texel, texel, false, unused);
#else
    float v = light_lookup(oj, reverse ? pj : lj, reverse ? lj : pj, false, 0.0, false, unused);
#endif
    if (v >= 1.0) discard;   // lit: MIN with 1 changes nothing, skip the blend
    vec4 out_v = vec4(1.0);
    out_v[v_light % 4] = v;
    vis_out = out_v;
}
