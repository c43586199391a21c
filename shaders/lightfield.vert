#version 330 core
// Proxy geometry of the light-field renderer (docs/METHOD.md §5 step 1): a draw per object, its
// convex bound (the k-DOP of core/hull.py, as the shadow volumes use it: its triangles, then
// edge quads that have no area here) placed by its model matrix. Every eye
// ray that meets the mesh crosses it; a pixel whose ray misses it shows no surface of the
// object, so the fields' blur outside the object's hull (a halo at silhouettes) is not drawn.
#include "lf_scene.glsl"
#include "bound_mesh.glsl"

uniform mat4 u_view_proj;
// The object of this draw: one draw per object, each writing its own stencil code
// (render/lightfield.py _stencil_codes).
uniform int u_draw_object;
flat out int v_obj;
out vec3 v_world;

void main() {
    v_obj = u_draw_object;
    ObjectRecord o = objects[v_obj];
    vec3 p_obj = bound_texel(v_obj, gl_VertexID, 0);
    vec4 world = o.obj_to_world * vec4(p_obj, 1.0);
    v_world = world.xyz;
    gl_Position = u_view_proj * world;
}
