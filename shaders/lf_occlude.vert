#version 330 core
// Light-field renderer, pass 2 proxy: the shadow volume of an occluder's convex bound (its
// k-DOP, core/hull.py, or its box) for one light, extruded on the GPU. A draw is one vertex
// stream over a run of rows of the pair texture (render/lf_occlusion.py list_pairs: light,
// occluder, kind, far-cap plane), whatever their occluders' fields: k-DOPs are drawn by
// corner, vertex p * u_corner_stride + k being corner k of the volume of the pair at row p;
// boxes, which share one topology, by index, index p * u_box_rows + v being vertex v of the
// box of the pair at row p. A pair of kind 2 (the camera inside its volume) is a full-screen
// triangle, its other corners degenerate. The bound's mesh has every edge doubled by a
// degenerate quad (render/lf_geometry.py volume_mesh); faces turned away from the light move
// along the rays from the light, to infinity (w = 0) or onto the pair's far-cap plane, so the
// quads of the silhouette edges become the volume's sides. Drawn with depth clamping (nothing
// is clipped at the far plane) and the depth test against the G-buffer's depth: a receiver in
// front of the volume's front face cannot be inside it.
// Only the pixels it covers can be shadowed by that occluder, so the field lookups of
// docs/METHOD.md §5 step 6 run there and nowhere else.
#include "lf_scene.glsl"
#include "bound_mesh.glsl"

uniform mat4 u_view_proj;
uniform sampler2D u_pairs;  // two texels a pair, PAIR_WIDTH a row: (light, occluder, kind), cap (n, d)
uniform int u_box_rows;     // > 0: boxes, index = pair row * u_box_rows + box vertex; else by corner
uniform int u_mesh_offset;  // the number of fields: the boxes follow the k-DOPs
flat out int v_occluder;
flat out int v_light;
flat out vec3 v_light_obj;   // the light in the occluder's object space (once per pair, not per pixel)

vec4 pair_texel(int t) {
    return texelFetch(u_pairs, ivec2(t % PAIR_WIDTH, t / PAIR_WIDTH), 0);
}

void main() {
    int row, vertex;
    if (u_box_rows > 0) {
        row = gl_VertexID / u_box_rows;
        vertex = gl_VertexID - row * u_box_rows;
    } else {
        row = gl_VertexID / u_corner_stride;
        vertex = gl_VertexID - row * u_corner_stride;
    }
    vec4 pair = pair_texel(2 * row);
    int l = int(pair.x);
    int j = int(pair.y);
    int kind = int(pair.z);
    v_light = l;
    v_occluder = j;
    vec3 lp = lights[l].position_type.xyz;
    mat4 world_to_obj = world_to_obj_of[j];
    v_light_obj = (world_to_obj * vec4(lp, 1.0)).xyz;
    if (kind == 2) {
        vec2 p = vec2(float((vertex & 1) * 4 - 1), float((vertex & 2) * 2 - 1));
        gl_Position = vertex < 3 ? vec4(p, -1.0, 1.0) : vec4(2.0, 2.0, 2.0, 1.0);
        return;
    }
    vec4 cap = pair_texel(2 * row + 1);   // far-cap plane (n, d), n = 0: none, at infinity
    mat4 obj_to_world = obj_to_world_of[j];
    // the occluder's convex bound (render/lf_geometry.py volume_mesh), object space
    vec3 p_o, n_o;
    if (u_box_rows > 0) {
        p_o = bound_texel(object_field(j) + u_mesh_offset, vertex, 0);
        n_o = bound_texel(object_field(j) + u_mesh_offset, vertex, 1);
    } else {
        p_o = corner_texel(object_field(j), vertex, 0);
        n_o = corner_texel(object_field(j), vertex, 1);
    }
    vec3 p_w = (obj_to_world * vec4(p_o, 1.0)).xyz;
    vec3 n_w = mat3(obj_to_world) * n_o;   // rotation and uniform scale
    vec3 away = p_w - lp;
    // Faces turned from the light move along the rays from it: onto the pair's far-cap plane,
    // beyond which no receiver lies (render/lf_geometry.py far_caps), or to infinity.
    vec4 far = cap.xyz == vec3(0.0) ? vec4(away, 0.0)
             : vec4(lp + away * ((cap.w - dot(cap.xyz, lp)) / dot(cap.xyz, away)), 1.0);
    gl_Position = u_view_proj * (dot(n_w, away) > 0.0 ? far : vec4(p_w, 1.0));
}
