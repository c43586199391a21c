#version 330 core
// Test harness for shaders/slab.glsl: one ray per pixel, read from two RGBA32F textures
// (origin.xyz + a local depth in .w, direction.xyz), one of the slab functions per MODE.
#include "slab.glsl"

uniform sampler2D u_origins;
uniform sampler2D u_dirs;
uniform vec3 u_center;
uniform vec3 u_half;
uniform int u_n_uv;
uniform int u_n_st;

in vec2 v_uv;
out vec4 out_color;

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec4 ow = texelFetch(u_origins, px, 0);
    vec3 o = ow.xyz;
    vec3 d = texelFetch(u_dirs, px, 0).xyz;
    int slab = slab_of(d);
    vec4 uvst = ray_to_uvst(slab, o, d, u_center, u_half);
    vec2 w = slab_windows(slab, u_half);
#if MODE == 0
    out_color = uvst;
#elif MODE == 1
    out_color = vec4(float(slab), uv_index(uvst.x, u_n_uv), st_texel(uvst.zw, w, u_n_st));
#elif MODE == 2
    vec3 p, dir;
    uvst_to_ray(slab, uvst, u_center, p, dir);
    out_color = vec4(p, 0.0);
#elif MODE == 3
    vec3 p, dir;
    uvst_to_ray(slab, uvst, u_center, p, dir);
    out_color = vec4(dir, slab_depth_half(slab, u_half));
#elif MODE == 4
    out_color = vec4(slab_point(slab, uvst, ow.w, u_center), 0.0);
#elif MODE == 5
    out_color = vec4(w, uv_index(uvst.y, u_n_uv), float(slab_axis(slab)));
#elif MODE == 6
    vec3 dn = normalize(d);
    out_color = vec4(oct_encode(dn), 0.0, 0.0);
#elif MODE == 7
    out_color = vec4(oct_decode(oct_encode(normalize(d))), 0.0);
#elif MODE == 8
    out_color = vec4(slab_frame(slab) * (o - u_center) - slab_local(slab, o, u_center), 0.0);
#elif MODE == 9
    out_color = vec4(box_interval(u_center - u_half, u_center + u_half, o, d), 0.0, 0.0);
#endif
    // Keeps every input active in every mode (the GL drops unused uniforms); never true.
    if (isnan(dot(o + d, u_center + u_half) + ow.w + float(u_n_uv + u_n_st))) {
        out_color = vec4(-1e30);
    }
}
