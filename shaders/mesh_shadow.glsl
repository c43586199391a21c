// Shadows of the objects drawn as their meshes (render/lf_mesh_shadows.py): the tiles of their
// shadow maps and the test of a surface point against a light's tile. Needs lf_scene.glsl
// and, for the test, lf_fetch.glsl.
//
// The tiles, one std140 block (MeshShadowPlan.block): per tile its world -> clip matrix, its
// rect in the atlas (x, y, width, height in texels) and (near, far, a map texel's width per
// unit of distance, light index); per light its first tile and number of tiles (0: none,
// 1: a fitted frustum, 6: a cube), then those of its finest casters' own frustum (0 tiles:
// none), which hold other casters than the first group's.

#define MESH_SHADOW_TILES 112
#define MESH_SHADOW_LIGHTS 64

layout(std140) uniform MeshShadowBlock {
    mat4 tile_vp[MESH_SHADOW_TILES];
    vec4 tile_rect[MESH_SHADOW_TILES];
    vec4 tile_range[MESH_SHADOW_TILES];
    ivec4 light_tiles[MESH_SHADOW_LIGHTS];
};

#ifndef MESH_SHADOW_BLOCK_ONLY   // (the map's own vertex shader reads the block alone)
uniform sampler2D u_mesh_map;   // per texel: the nearest caster's distance in its tile's range, its mesh share

const float MESH_NORMAL_OFFSET = 1.5;  // map texels P moves along its normal at grazing light (no acne)
const float MESH_DEPTH_BIAS = 1.0;     // and map texels of distance it gives up

// Visibility of P (world; nf its unit normal, moved along it toward the light) through the
// casters of tile group (t, n) of the light at `light`, percentage-closer over the four
// nearest map texels; a texel counts where the dither threshold thr (lf_dither.glsl) draws
// its caster's mesh. 1 where the group has no tile or P lies outside it.
float mesh_group_visibility(int t, int n, vec3 light, vec3 p, vec3 nf, float thr) {
    if (n == 0) return 1.0;
    vec3 d = p - light;
    if (n == 6) {   // cube faces in CUBE_FACES order: +x, -x, +y, -y, +z, -z
        vec3 a = abs(d);
        t += a.x >= a.y && a.x >= a.z ? (d.x >= 0.0 ? 0 : 1) : (a.y >= a.z ? (d.y >= 0.0 ? 2 : 3) : (d.z >= 0.0 ? 4 : 5));
    }
    vec4 range = tile_range[t];
    float texel = range.z * length(d);   // a map texel's width at P
    // Off the surface toward the light's side, the more the more the surface slants from the
    // light (slope-scaled: a surface facing the light needs only the depth bias).
    float cos_l = abs(dot(nf, d)) / max(length(d), 1e-30);
    vec3 q = p + (dot(nf, d) > 0.0 ? -nf : nf) * (MESH_NORMAL_OFFSET * texel * sqrt(max(1.0 - cos_l * cos_l, 0.0)));
    vec4 clip = tile_vp[t] * vec4(q, 1.0);
    if (clip.w <= 0.0) return 1.0;
    vec2 ndc = clip.xy / clip.w;
    if (any(greaterThan(abs(ndc), vec2(1.0)))) return 1.0;   // outside the tile: no caster there
    vec4 rect = tile_rect[t];
    vec2 xy = rect.xy + (ndc * 0.5 + 0.5) * rect.zw - 0.5;
    ivec2 i0 = ivec2(floor(xy));
    vec2 fr = xy - vec2(i0);
    ivec2 lo = ivec2(rect.xy), hi = ivec2(rect.xy + rect.zw) - 1;
    float ref = (length(q - light) - MESH_DEPTH_BIAS * texel - range.x) / (range.y - range.x);
    // four independent fetches; a texel counts where its caster's mesh is drawn here
    vec2 m00 = LF_FETCH_SCREEN(u_mesh_map, clamp(i0, lo, hi), 0).xy;
    vec2 m10 = LF_FETCH_SCREEN(u_mesh_map, clamp(i0 + ivec2(1, 0), lo, hi), 0).xy;
    vec2 m01 = LF_FETCH_SCREEN(u_mesh_map, clamp(i0 + ivec2(0, 1), lo, hi), 0).xy;
    vec2 m11 = LF_FETCH_SCREEN(u_mesh_map, clamp(i0 + ivec2(1, 1), lo, hi), 0).xy;
    vec4 dist = vec4(m00.x, m10.x, m01.x, m11.x);
    vec4 share = vec4(m00.y, m10.y, m01.y, m11.y);
    vec4 hit = step(dist, vec4(ref)) * vec4(greaterThan(share, vec4(thr)));
    vec4 w = vec4((1.0 - fr.x) * (1.0 - fr.y), fr.x * (1.0 - fr.y), (1.0 - fr.x) * fr.y, fr.x * fr.y);
    return 1.0 - dot(hit, w);
}

// Visibility of P from light l through the mesh casters' maps: the darker of its two tile
// groups' (each caster is in one). 1 when the light has no tile.
float mesh_visibility(int l, vec3 p, vec3 nf, float thr) {
    if (l >= NUM_LIGHTS) return 1.0;
    ivec4 lt = light_tiles[l];
    if (lt.y == 0) return 1.0;
    vec3 light = lights[l].position_type.xyz;
    float vis = mesh_group_visibility(lt.x, lt.y, light, p, nf, thr);
    return lt.w == 0 ? vis : min(vis, mesh_group_visibility(lt.z, lt.w, light, p, nf, thr));
}
#endif
