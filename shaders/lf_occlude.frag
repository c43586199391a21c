#version 330 core
// Light-field renderer, pass 2 (shadows between objects, ALGORITHM.md §5 step 6): for the
// surface point P of each covered pixel (from the G-buffer) and one (light, occluder) pair,
// look the segment P -> light up in the occluder's depth field. The result is blended with
// MIN into the light's channel of a visibility target, so several occluders combine.
#include "lf_scene.glsl"
#include "lf_fields.glsl"
#include "lf_light.glsl"

uniform sampler2D u_gposition;
uniform int u_occluder;     // object index j
uniform int u_light;        // light index l
uniform uvec2 u_receivers;  // objects whose boxes the volume reaches (bits 0..31, 32..63)

layout(location = 0) out vec4 vis_out;

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec4 gp = texelFetch(u_gposition, px, 0);
    int obj = int(gp.w + 0.5);
    if (gp.w < -0.5 || obj == u_occluder) discard;   // background, or the occluder itself
    if (((obj < 32 ? u_receivers.x : u_receivers.y) & (1u << uint(obj % 32))) == 0u) discard;
    ObjectRecord oj = objects[u_occluder];
    vec3 lw = lights[u_light].position_type.xyz;
    vec3 lj = (oj.world_to_obj * vec4(lw, 1.0)).xyz;
    vec3 pj = (oj.world_to_obj * vec4(gp.xyz, 1.0)).xyz;
    vec2 iv = lf_box_interval(oj, lj, pj - lj);
    if (iv.x >= iv.y || iv.y <= 0.0 || iv.x >= 1.0) discard;   // the segment misses the box
    // The field holds the first surface of the line only. When that surface lies behind the
    // light, or within a texel of it (a light on or inside the occluder), it hides what lies
    // between the light and P: look the segment up from P's end instead.
    vec3 dir = normalize(pj - lj);
    int k = slab_of(dir);
    SlabRay r = lf_slab_ray(oj, k, lj, dir);
    bool reverse = false;
    if (r.rec >= 0) {
        SlabRecord sr = slab_records[r.rec];
        int n_uv = oj.slab_rec45.z, n_st = oj.slab_rec45.w;
        float texel = 2.0 * max(r.window.x, r.window.y) / float(n_st);
        Corner c[4];
        lf_corners(r.slope, n_uv, c);
        float first = 1e30;
        for (int i = 0; i < 4; ++i) {
            vec4 g0 = lf_geometry(sr, c[i].iuv, r.st, r, n_st);
            if (g0.x > 0.25) first = min(first, g0.y);
        }
        reverse = first < 1e29 && first <= r.o.x + u_bias_scale * texel;
    }
    float unused;
    vis_out = vec4(light_lookup(oj, reverse ? pj : lj, reverse ? lj : pj, false, 0.0, false, unused));
}
