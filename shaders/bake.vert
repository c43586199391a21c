#version 330 core
// Bake of one slab (docs/METHOD.md §4): one instance per camera-plane sample (u_i, v_j).
// The camera plane is at infinity, so each uv sample is a direction of slope (u, v); the
// "camera" is an orthographic projection sheared along it: local (A, B, E) goes to the
// focal-plane coordinates (s, t) = (B - u A, E - v A), scaled to the sample's tight window [-W, W]², with A
// as depth. Each instance draws into its own tile of a 2D atlas; gl_ClipDistance keeps a
// triangle inside its tile (every point of the box projects inside the window anyway, the
// planes are a guard).
#include "slab.glsl"

in vec3 in_position;
in vec3 in_normal;
in vec2 in_texcoord;
in vec3 in_color;

uniform int u_slab;
uniform vec3 u_center;
uniform vec3 u_half;
uniform int u_n_uv;         // camera-plane samples per side
uniform int u_first_sample; // uv sample (iu * N_uv + iv) drawn by instance 0 of this batch
uniform int u_columns;      // tiles per atlas row
uniform vec2 u_tile_scale;  // tile size / atlas size (both in texels)

out vec3 v_normal;
out vec2 v_texcoord;
out vec3 v_color;
out float v_zn;
out vec3 v_pos;         // object-space position, for the geometric normal
flat out vec3 v_dir;        // unit object-space direction of travel of this tile's rays

out float gl_ClipDistance[4];

void main() {
    int sample_index = u_first_sample + gl_InstanceID;
    int iu = sample_index / u_n_uv;
    int iv = sample_index - iu * u_n_uv;
    vec2 slope = vec2(uv_value(float(iu), u_n_uv), uv_value(float(iv), u_n_uv));

    vec3 l = slab_local(u_slab, in_position, u_center);
    vec2 st = l.yz - slope * l.x;
    vec2 ndc = st / slab_windows_at(u_slab, u_half, slope);   // [-1, 1]² over its tight window

    gl_ClipDistance[0] = 1.0 + ndc.x;
    gl_ClipDistance[1] = 1.0 - ndc.x;
    gl_ClipDistance[2] = 1.0 + ndc.y;
    gl_ClipDistance[3] = 1.0 - ndc.y;

    vec2 tile = vec2(float(gl_InstanceID % u_columns), float(gl_InstanceID / u_columns));
    vec2 atlas = (tile + 0.5 * ndc + 0.5) * u_tile_scale * 2.0 - 1.0;
    v_zn = slab_zn(l.x, slab_depth_half(u_slab, u_half));
    gl_Position = vec4(atlas, v_zn, 1.0);

    v_pos = in_position;
    v_normal = in_normal;
    v_texcoord = in_texcoord;
    v_color = in_color;
    v_dir = slab_ray_dir(u_slab, slope);
}
