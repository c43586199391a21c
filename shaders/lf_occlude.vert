#version 330 core
// Light-field renderer, pass 2 proxy: the shadow volume of each occluder's convex bound (its
// k-DOP, core/hull.py) for one light, extruded on the GPU (a draw per (light, occluder) pair of
// the CPU's list). The bound's mesh has every edge doubled by a degenerate quad
// (render/lightfield.py `_volume_mesh`); faces turned away from the light move along the rays
// from the light, to infinity (w = 0) or onto the pair's far-cap plane, so the quads of the
// silhouette edges become the volume's sides. Drawn with depth clamping (nothing is clipped at
// the far plane) and the depth test against the G-buffer's depth: a receiver in front of the
// volume's front face cannot be inside it.
// Only the pixels it covers can be shadowed by that occluder, so the field lookups of
// docs/METHOD.md §5 step 6 run there and nowhere else.
#include "lf_scene.glsl"
#include "bound_mesh.glsl"

uniform mat4 u_view_proj;
uniform int u_pair;         // this draw's pair: light * MAX_OBJECTS + occluder
uniform int u_fullscreen;   // 1: draw it as a full-screen triangle (the camera is in its volume)
uniform vec4 u_cap;         // its far-cap plane (n, d), n = 0: none, at infinity
flat out int v_occluder;
flat out int v_light;
flat out vec3 v_light_obj;   // the light in the occluder's object space (once per pair, not per pixel)

void main() {
    int l = u_pair / MAX_OBJECTS;
    int j = u_pair % MAX_OBJECTS;
    v_light = l;
    v_occluder = j;
    if (u_fullscreen != 0) {
        v_light_obj = (objects[j].world_to_obj * vec4(lights[l].position_type.xyz, 1.0)).xyz;
        vec2 p = vec2(float((gl_VertexID & 1) * 4 - 1), float((gl_VertexID & 2) * 2 - 1));
        gl_Position = gl_VertexID < 3 ? vec4(p, -1.0, 1.0) : vec4(2.0, 2.0, 2.0, 1.0);
        return;
    }
    // A draw per pair that may shadow something, not drawn full-screen, by program
    // (render/lightfield.py _upload_lights).
    ObjectRecord ob = objects[j];
    vec3 lp = lights[l].position_type.xyz;
    v_light_obj = (ob.world_to_obj * vec4(lp, 1.0)).xyz;
    // the occluder's convex bound (render/lightfield.py _volume_mesh), object space
    vec3 p_w = (ob.obj_to_world * vec4(bound_texel(j, gl_VertexID, 0), 1.0)).xyz;
    vec3 n_w = mat3(ob.obj_to_world) * bound_texel(j, gl_VertexID, 1);   // rotation and uniform scale
    vec3 away = p_w - lp;
    // Faces turned from the light move along the rays from it: onto the pair's far-cap plane,
    // beyond which no receiver lies (render/lightfield.py _far_caps), or to infinity.
    vec4 far = u_cap.xyz == vec3(0.0) ? vec4(away, 0.0)
             : vec4(lp + away * ((u_cap.w - dot(u_cap.xyz, lp)) / dot(u_cap.xyz, away)), 1.0);
    gl_Position = u_view_proj * (dot(n_w, away) > 0.0 ? far : vec4(p_w, 1.0));
}
