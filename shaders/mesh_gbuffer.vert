#version 330 core
// Light-field renderer, pass 1 for the objects drawn as their meshes (render/lf_meshes.py),
// instanced: one draw per mesh part and stencil value, each instance one object (u_draws),
// placed by its row of the scene's model block and tinted by its albedo. gl_Position is that
// of raster.vert for the same matrix (the same products in the same order).
//
// Defines: MAX_OBJECTS, MAX_FIELDS, MAX_SLABS, MAX_LIGHTS (uniform block rows).
#include "lf_scene.glsl"
#include "draw_rows.glsl"

uniform mat4 u_view_proj;    // world -> clip of the camera
uniform sampler2D u_draws;   // per instance: object, albedo (DRAW_WIDTH texels a row)
uniform int u_draw_base;     // the draw's first instance

in vec3 in_position;
in vec3 in_normal;
in vec2 in_uv;
in vec3 in_color;

out vec3 v_world;
out vec3 v_normal;
out vec2 v_uv;
out vec3 v_color;
flat out int v_object;

void main() {
    int i = u_draw_base + gl_InstanceID;
    vec4 draw = draw_row(u_draws, i);
    int j = int(draw.x + 0.5);
    mat4 model = obj_to_world_of[j];
    vec4 world = model * vec4(in_position, 1.0);
    v_world = world.xyz;
    // Uniform scale: the rotation part is its own inverse transpose up to a factor (normalised
    // per fragment).
    v_normal = mat3(model) * in_normal;
    v_uv = in_uv;
    v_color = in_color * draw.yzw;   // the mesh is uploaded white: the object's albedo
    v_object = j;
    gl_Position = u_view_proj * world;
}
