#version 330 core
// Light-field renderer, pass 1 for the objects drawn as their meshes (render/lf_meshes.py),
// instanced: one draw per mesh part and stencil value, each instance one object (u_draws),
// placed by its row of the scene's model block. gl_Position is that of raster.vert for the
// same matrix (the same products in the same order).
//
// Defines: MAX_OBJECTS, MAX_FIELDS, MAX_SLABS, MAX_LIGHTS (uniform block rows).
#include "lf_scene.glsl"

uniform mat4 u_view_proj;    // world -> clip of the camera
uniform sampler2D u_draws;   // per instance: object (DRAW_WIDTH texels a row)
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

const int DRAW_WIDTH = 4096;

void main() {
    int i = u_draw_base + gl_InstanceID;
    int j = int(texelFetch(u_draws, ivec2(i % DRAW_WIDTH, i / DRAW_WIDTH), 0).x + 0.5);
    mat4 model = obj_to_world_of[j];
    vec4 world = model * vec4(in_position, 1.0);
    v_world = world.xyz;
    // Uniform scale: the rotation part is its own inverse transpose up to a factor (normalised
    // per fragment).
    v_normal = mat3(model) * in_normal;
    v_uv = in_uv;
    v_color = in_color;
    v_object = j;
    gl_Position = u_view_proj * world;
}
