#version 330 core
// The lights' shadow maps of the fields (render/lf_field_shadows.py): each object's box drawn
// into the cube faces of each mapped light it meets, one vertex stream for all of them: index
// p * u_box_rows + v is vertex v of the box of instance p (u_draws: object, light, face,
// tile), projected by the face's 90-degree frustum and clipped to its tile of the atlas by
// clip distances.
//
// Defines: MAX_OBJECTS, MAX_FIELDS, MAX_SLABS, MAX_LIGHTS (uniform block rows), VOLUME_WIDTH.
#include "lf_scene.glsl"
#include "draw_rows.glsl"
#include "bound_mesh.glsl"
#define FIELD_MAP_BLOCK_ONLY 1
#include "field_shadow.glsl"

uniform sampler2D u_draws;   // per instance: object, light, face, tile (DRAW_WIDTH texels a row)
uniform int u_box_rows;      // distinct rows of a box in the bound meshes
uniform int u_mesh_offset;   // the number of fields: the boxes follow the k-DOPs
uniform vec2 u_atlas_size;

out vec3 v_world;
flat out int v_obj;
flat out int v_light;
flat out int v_face;

void main() {
    int i = gl_VertexID / u_box_rows;
    int vertex = gl_VertexID - i * u_box_rows;
    vec4 d = draw_row(u_draws, i);
    int j = int(d.x + 0.5), l = int(d.y + 0.5), f = int(d.z + 0.5), t = int(d.w + 0.5);
    v_obj = j;
    v_light = l;
    v_face = f;
    vec4 m = field_map_of[l];
    vec3 p_obj = bound_texel(object_field(j) + u_mesh_offset, vertex, 0);
    vec4 world = obj_to_world_of[j] * vec4(p_obj, 1.0);
    v_world = world.xyz;
    vec4 c = cube_face_clip(world.xyz - lights[l].position_type.xyz, f, m.z, m.w);
    gl_ClipDistance[0] = c.w - c.x;
    gl_ClipDistance[1] = c.w + c.x;
    gl_ClipDistance[2] = c.w - c.y;
    gl_ClipDistance[3] = c.w + c.y;
    // The face's [-1, 1] square onto its tile (linear in clip space).
    vec4 rect = field_map_rect(t, m.y);
    vec2 scale = rect.zw / u_atlas_size;
    vec2 offset = (2.0 * rect.xy + rect.zw) / u_atlas_size - 1.0;
    gl_Position = vec4(c.xy * scale + offset * c.w, c.z, c.w);
}
