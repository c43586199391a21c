#version 330 core
// Light-field renderer, pass 1 for an object drawn as its mesh (render/lf_meshes.py): where the
// object's field texels would span several pixels (a close-up), its triangles write the
// G-buffer directly (surface point, normal, albedo of the material), and lighting and shadows
// still come from the fields in the later passes. The depth is the rasterised one, so early
// depth tests apply. Two-sided as the exact renderer: the geometric normal turned toward the
// eye, the shading normal brought to its side.
//
// Defines: MAX_OBJECTS, MAX_FIELDS, MAX_SLABS, MAX_LIGHTS (uniform block rows).
#include "lf_scene.glsl"
#include "slab.glsl"
#include "lf_dither.glsl"

uniform sampler2D u_albedo_texture;  // linear RGB; a 1x1 white texture for untextured parts
uniform vec3 u_cam_pos;

in vec3 v_world;
in vec3 v_normal;
in vec2 v_uv;
in vec3 v_color;
flat in int v_object;               // the instance's object (mesh_gbuffer.vert)

layout(location = 0) out vec4 g_position;   // world P, object index
layout(location = 1) out vec4 g_normal;     // world normal toward the viewer, slab index + 8
layout(location = 2) out vec4 g_albedo;     // linear albedo

void main() {
    if (!lf_dither_mesh(gl_FragCoord.xy, object_mesh_share(v_object))) discard;
    vec3 p = v_world;
    vec3 to_eye = u_cam_pos - p;
    vec3 ng = cross(dFdx(p), dFdy(p));
    float ng_len = length(ng);
    vec3 n = normalize(v_normal);
    ng = ng_len > 0.0 ? ng / ng_len : n;
    if (dot(ng, to_eye) < 0.0) ng = -ng;
    if (dot(n, ng) < 0.0) n = -n;
    vec3 d_obj = mat3(world_to_obj_of[v_object]) * (-to_eye);
    g_position = vec4(p, float(v_object));
    g_normal = vec4(n, float(slab_of(d_obj) + 8));  // + 8: drawn as mesh (debug "mesh")
    g_albedo = vec4(v_color * texture(u_albedo_texture, v_uv).rgb, 1.0);
}
