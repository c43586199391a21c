#version 330 core
// Proxy geometry of the light-field renderer (docs/METHOD.md §5 step 1): every object's convex
// bound (the k-DOP of core/hull.py, as the shadow volumes use it: its triangles) placed by its
// model matrix, all objects of a lighting class in one draw. Each index of the draw's index
// buffer is (2 j + b) * u_volume_verts + v: object j, vertex v of its field's bound mesh, the
// k-DOP (b 0) or, for an object whose field texel is small on screen, the box (b 1: 12
// triangles, where the k-DOP's many would be smaller than pixels; render/lf_gbuffer.py
// BoundMeshes.proxies). Every eye ray that meets the mesh crosses the bound; a pixel whose ray
// misses it shows no surface of the object, so the fields' blur outside the object's hull (a
// halo at silhouettes) is not drawn where it would show.
#include "lf_scene.glsl"
#include "bound_mesh.glsl"

uniform mat4 u_view_proj;
uniform int u_mesh_offset;  // the number of fields: their boxes follow their k-DOPs
flat out int v_obj;
out vec3 v_world;

void main() {
    int k = gl_VertexID / u_volume_verts;
    int j = k >> 1;
    v_obj = j;
    vec3 p_obj = bound_texel(object_field(j) + (k & 1) * u_mesh_offset, gl_VertexID - k * u_volume_verts, 0);
    vec4 world = obj_to_world_of[j] * vec4(p_obj, 1.0);
    v_world = world.xyz;
    gl_Position = u_view_proj * world;
}
