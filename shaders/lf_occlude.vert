#version 330 core
// Light-field renderer, pass 2 proxy: the shadow volume of each occluder's convex bound (its
// k-DOP, bake/hull.py) for one light, extruded on the GPU (a draw per (light, occluder) pair of
// the CPU's list). The bound's mesh has every edge doubled by a degenerate quad
// (viewer/lightfield.py `_volume_mesh`); faces turned away from the light move along the rays
// from the light, to infinity (w = 0) or onto the pair's far-cap plane, so the quads of the
// silhouette edges become the volume's sides. Drawn with depth clamping (nothing is clipped at
// the far plane) and the depth test against the G-buffer's depth: a receiver in front of the
// volume's front face cannot be inside it.
// Only the pixels it covers can be shadowed by that occluder, so the field lookups of
// ALGORITHM.md §5 step 6 run there and nowhere else.
#include "lf_scene.glsl"
#include "bound_mesh.glsl"

uniform mat4 u_view_proj;
uniform isampler2D u_pairs;   // the listed pairs (light * MAX_OBJECTS + object), a draw each
uniform int u_pair_row;       // this draw's pair: u_pairs[u_pair_row]
uniform int u_pair;           // >= 0: draw this pair as a full-screen triangle instead
uniform sampler2D u_pair_caps;   // each pair's far-cap plane (n, d), n = 0: none, at infinity
flat out int v_occluder;
flat out int v_light;
flat out vec3 v_light_obj;   // the light in the occluder's object space (once per pair, not per pixel)

void main() {
    if (u_pair >= 0) {
        v_light = u_pair / MAX_OBJECTS;
        v_occluder = u_pair % MAX_OBJECTS;
        v_light_obj = (objects[v_occluder].world_to_obj * vec4(lights[v_light].position_type.xyz, 1.0)).xyz;
        vec2 p = vec2(float((gl_VertexID & 1) * 4 - 1), float((gl_VertexID & 2) * 2 - 1));
        gl_Position = gl_VertexID < 3 ? vec4(p, -1.0, 1.0) : vec4(2.0, 2.0, 2.0, 1.0);
        return;
    }
    // The CPU lists the pairs that may shadow something, not drawn full-screen, by program
    // (viewer/lightfield.py _upload_pairs).
    int pair = texelFetch(u_pairs, ivec2(u_pair_row, 0), 0).x;
    int l = pair / MAX_OBJECTS;
    int j = pair % MAX_OBJECTS;
    v_light = l;
    v_occluder = j;
    ObjectRecord ob = objects[j];
    v_light_obj = (ob.world_to_obj * vec4(lights[l].position_type.xyz, 1.0)).xyz;
    // the occluder's convex bound (viewer/lightfield.py _volume_mesh), object space
    vec3 p_w = (ob.obj_to_world * vec4(bound_texel(j, gl_VertexID, 0), 1.0)).xyz;
    vec3 n_w = mat3(ob.obj_to_world) * bound_texel(j, gl_VertexID, 1);   // rotation and uniform scale
    vec3 lp = lights[l].position_type.xyz;
    vec3 away = p_w - lp;
    // Faces turned from the light move along the rays from it: onto the pair's far-cap plane,
    // beyond which no receiver lies (viewer/lightfield.py _far_caps), or to infinity.
    vec4 cap = texelFetch(u_pair_caps, ivec2(u_pair_row, 0), 0);
    vec4 far = cap.xyz == vec3(0.0) ? vec4(away, 0.0)
             : vec4(lp + away * ((cap.w - dot(cap.xyz, lp)) / dot(cap.xyz, away)), 1.0);
    gl_Position = u_view_proj * (dot(n_w, away) > 0.0 ? far : vec4(p_w, 1.0));
}
