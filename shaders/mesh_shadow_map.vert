#version 330 core
// Shadow maps of the objects drawn as meshes (render/lf_mesh_shadows.py), instanced: each
// instance is one caster in one light's tile (u_draws), placed by the scene's model block,
// projected by the tile's frustum and clipped to the tile by clip distances.
//
// Defines: MAX_OBJECTS, MAX_FIELDS, MAX_SLABS, MAX_LIGHTS (uniform block rows).
#include "lf_scene.glsl"
#include "draw_rows.glsl"
#define MESH_SHADOW_BLOCK_ONLY 1
#include "mesh_shadow.glsl"

uniform sampler2D u_draws;   // per instance: caster, tile (DRAW_WIDTH texels a row)
uniform int u_draw_base;     // the draw's first instance
uniform vec2 u_atlas_size;

in vec3 in_position;
out vec3 v_world;
flat out vec3 v_light;
flat out vec2 v_range;       // near, far of the tile
flat out float v_share;      // the caster's mesh share

void main() {
    int i = u_draw_base + gl_InstanceID;
    vec4 d = draw_row(u_draws, i);
    int j = int(d.x + 0.5), t = int(d.y + 0.5);
    mat4 vp = tile_vp[t];
    vec4 rect = tile_rect[t];
    v_range = tile_range[t].xy;
    v_light = lights[int(tile_range[t].w + 0.5)].position_type.xyz;
    v_share = object_mesh_share(j);
    vec4 world = obj_to_world_of[j] * vec4(in_position, 1.0);
    v_world = world.xyz;
    vec4 c = vp * world;
    gl_ClipDistance[0] = c.w - c.x;
    gl_ClipDistance[1] = c.w + c.x;
    gl_ClipDistance[2] = c.w - c.y;
    gl_ClipDistance[3] = c.w + c.y;
    // The frustum's [-1, 1] square onto the tile's part of the atlas (linear in clip space).
    vec2 scale = rect.zw / u_atlas_size;
    vec2 offset = (2.0 * rect.xy + rect.zw) / u_atlas_size - 1.0;
    gl_Position = vec4(c.xy * scale + offset * c.w, c.z, c.w);
}
