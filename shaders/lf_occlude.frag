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
    float unused;
    vis_out = vec4(light_lookup(oj, lj, pj, false, 0.0, false, unused));
}
