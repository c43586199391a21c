#version 330 core
// Proxy geometry of the light-field renderer (ALGORITHM.md §5 step 1): one instance per
// object, the unit cube scaled to the object's padded box and placed by its model matrix.
#include "lf_scene.glsl"

in vec3 in_corner;          // unit cube corner in [-1, 1]^3
flat out int v_obj;
out vec3 v_world;

uniform mat4 u_view_proj;

void main() {
    v_obj = gl_InstanceID;
    ObjectRecord o = objects[v_obj];
    vec3 p_obj = o.center_scale.xyz + in_corner * o.half_extent.xyz;
    vec4 world = o.obj_to_world * vec4(p_obj, 1.0);
    v_world = world.xyz;
    gl_Position = u_view_proj * world;
}
