#version 330 core
// Supersample resolve of the bake (bake/baker.py docstring): ss x ss samples of the atlas
// written by bake.frag -> one focal-plane texel. Tiles are (N_st * ss)^2 samples, so the
// blocks never straddle two tiles.
//   coverage        = fraction of the samples that hit
//   albedo, D, n    = means over the hits only (a miss has no colour)
//   depth zn        = mean over the front cluster: the hits within u_cluster_zn of the
//                     nearest one (never a point in mid-air between two surfaces)
// A texel without hits gets zn = +1 (the exit: never occludes), D = 0, oct normal (0, 0).
// NumPy mirror: lightslab.bake.baker.resolve_supersamples.
#include "slab.glsl"

uniform sampler2D u_albedo;    // (r, g, b, hit flag)
uniform sampler2D u_geometry;  // (zn, D, oct x, oct y)
uniform int u_ss;
uniform float u_cluster_zn;

layout(location = 0) out vec4 out_albedo;    // (r, g, b, coverage)
layout(location = 1) out vec4 out_geometry;  // (zn, D, oct x, oct y)

void main() {
    ivec2 base = ivec2(gl_FragCoord.xy) * u_ss;
    int hits = 0;
    vec3 albedo = vec3(0.0);
    vec3 normal = vec3(0.0);
    float diffuse = 0.0;
    float zmin = 2.0;
    for (int j = 0; j < u_ss; ++j) {
        for (int i = 0; i < u_ss; ++i) {
            ivec2 p = base + ivec2(i, j);
            vec4 a = texelFetch(u_albedo, p, 0);
            if (a.w > 0.5) {
                vec4 g = texelFetch(u_geometry, p, 0);
                hits += 1;
                albedo += a.rgb;
                diffuse += g.y;
                normal += oct_decode(g.zw);
                zmin = min(zmin, g.x);
            }
        }
    }
    if (hits == 0) {
        out_albedo = vec4(0.0);
        out_geometry = vec4(1.0, 0.0, 0.0, 0.0);
        return;
    }
    float zsum = 0.0;
    int front = 0;
    vec3 front_normal = vec3(0.0);
    for (int j = 0; j < u_ss; ++j) {
        for (int i = 0; i < u_ss; ++i) {
            ivec2 p = base + ivec2(i, j);
            if (texelFetch(u_albedo, p, 0).w > 0.5) {
                vec4 g = texelFetch(u_geometry, p, 0);
                if (g.x <= zmin + u_cluster_zn) {
                    zsum += g.x;
                    front += 1;
                    front_normal += oct_decode(g.zw);
                }
            }
        }
    }
    float n_hits = float(hits);
    // Opposite normals in one texel (a thin sheet edge-on) cancel: keep the front cluster's.
    if (length(normal) <= 1e-3 * n_hits) {
        normal = front_normal;
    }
    float len = length(normal);
    normal = len > 0.0 ? normal / len : vec3(0.0, 0.0, 1.0);
    out_albedo = vec4(albedo / n_hits, n_hits / float(u_ss * u_ss));
    out_geometry = vec4(zsum / float(front), diffuse / n_hits, oct_encode(normal));
}
