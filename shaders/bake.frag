#version 330 core
// Bake fragment: everything one slab sample needs, in one pass (docs/METHOD.md §4).
// Target 0: albedo (texture × colors, linear) and a hit flag; target 1: the depth field zn,
// the diffuse field D and the octahedral normal. D is computed here from the normal and the
// ray (the headlight sits on the ray: D = max(0, n · -d) with n turned toward the viewer),
// never as a ratio of two rendered images (ill-conditioned for dark albedo, docs/METHOD.md §2).
#include "slab.glsl"

in vec3 v_normal;
in vec2 v_texcoord;
in vec3 v_color;
in float v_zn;
in vec3 v_pos;
flat in vec3 v_dir;

uniform sampler2D u_texture;   // the part's base colour (1x1 white when it has none)

layout(location = 0) out vec4 out_albedo;
layout(location = 1) out vec4 out_geometry;

void main() {
    vec3 albedo = v_color * texture(u_texture, v_texcoord).rgb;
    vec3 n = v_normal;
    float len = length(n);
    n = len > 1e-20 ? n / len : -v_dir;
    // Two-sided as render/truth.py: the geometric normal toward the viewer, the shading
    // normal to the geometric normal's side.
    vec3 ng = cross(dFdx(v_pos), dFdy(v_pos));
    float lg = length(ng);
    ng = lg > 0.0 ? ng / lg : -v_dir;
    if (dot(ng, v_dir) > 0.0) ng = -ng;
    if (dot(n, ng) < 0.0) n = -n;
    float diffuse = max(0.0, dot(n, -v_dir));
    out_albedo = vec4(albedo, 1.0);
    out_geometry = vec4(v_zn, diffuse, oct_encode(n));
}
