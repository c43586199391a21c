#version 330 core
// Light-field renderer, pass 3 (lighting, one full-screen triangle): for the surface point P
// each pixel kept in pass 1, sum the ambient term and every light (docs/SCENE.md §2), with self
// shadows looked up here and the shadows of other objects from pass 2 (docs/METHOD.md §5
// steps 4-7).
//
// Defines: MAX_OBJECTS, MAX_FIELDS, MAX_SLABS, MAX_LIGHTS (uniform block rows), NUM_LIGHTS
// (loop bound), HAS_SPOT, SHADOWS (0 none, 1 self, 2 self + other objects), DEPTH_CORRECTION,
// NORMAL_FIELD (diffuse from the normal field at P, else the paper's diffuse field along the
// light ray), SOFT_SHADOWS (per-corner comparison),
// FIELD_MAPS (the lights' shadow maps of the fields: render/lf_field_shadows.py),
// MESH_SHADOWS (the objects that cast from their meshes shadow every pixel, their own where
// the dither draws their meshes, through the lights' shadow maps: render/lf_mesh_shadows.py),
// DEBUG_MODE (0 shaded, 1 albedo, 2 direct light, 3 one light's shadow mask, 4 distance,
// 5 slab, 6 normal, 8 the pixels drawn as mesh tinted green).
#define LF_PASS_INDEX 2             // lf_fetch.glsl
#define LF_EARLY_FRAGMENT_TESTS 1   // the stencil test culls the background first
#include "lf_fetch.glsl"
#include "lf_scene.glsl"
#include "lf_fields.glsl"
#include "lf_light.glsl"
#include "shading.glsl"
#include "lf_dither.glsl"

#ifndef MESH_SHADOWS
#define MESH_SHADOWS 0
#endif
#if MESH_SHADOWS
#include "mesh_shadow.glsl"
#endif
#ifndef FIELD_MAPS
#define FIELD_MAPS 0
#endif
#if FIELD_MAPS && SHADOWS == 2
#include "field_shadow.glsl"
#endif

#ifndef SELF_SHADOW_LOOKUP
#define SELF_SHADOW_LOOKUP 1
#endif
// SELF_SHADOW_LOOKUP 0: the draw of the pixels whose object cannot shadow itself (a convex
// primitive seen from outside, a plane: render/lightfield.py _no_self_shadow), culled to them
// by their stencil value (the G-buffer pass writes it per object). Exact there, and llvmpipe would run the lookup
// for every fragment of the draw whether a fragment needs it or not.

in vec2 v_uv;

uniform sampler2D u_gposition;
uniform sampler2D u_gnormal;
uniform sampler2D u_galbedo;
uniform vec3 u_cam_pos;
uniform vec3 u_ambient_light;   // ambient color * intensity
uniform int u_debug_light;      // light whose shadow mask DEBUG_MODE 3 shows
uniform float u_depth_range;    // DEBUG_MODE 4: world distance mapped to white
#if SHADOWS == 2
// Visibility of each light through the other objects, light l in channel l % 4 of u_vis[l / 4]
// (render/lf_occlusion.py: up to 16 targets).
uniform sampler2D u_vis0;
uniform sampler2D u_vis1;
uniform sampler2D u_vis2;
uniform sampler2D u_vis3;
uniform sampler2D u_vis4;
uniform sampler2D u_vis5;
uniform sampler2D u_vis6;
uniform sampler2D u_vis7;
uniform sampler2D u_vis8;
uniform sampler2D u_vis9;
uniform sampler2D u_vis10;
uniform sampler2D u_vis11;
uniform sampler2D u_vis12;
uniform sampler2D u_vis13;
uniform sampler2D u_vis14;
uniform sampler2D u_vis15;

// Each visibility target is read once per pixel, before the light loop: independent fetches,
// not a fetch per light picked by a chain of conditions on the light's index.
void read_visibility(ivec2 px, out vec4 vis[16]) {
    vis[0] = LF_FETCH_SCREEN(u_vis0, px, 0);
    vis[1] = NUM_LIGHTS > 4 ? LF_FETCH_SCREEN(u_vis1, px, 0) : vec4(1.0);
    vis[2] = NUM_LIGHTS > 8 ? LF_FETCH_SCREEN(u_vis2, px, 0) : vec4(1.0);
    vis[3] = NUM_LIGHTS > 12 ? LF_FETCH_SCREEN(u_vis3, px, 0) : vec4(1.0);
    vis[4] = NUM_LIGHTS > 16 ? LF_FETCH_SCREEN(u_vis4, px, 0) : vec4(1.0);
    vis[5] = NUM_LIGHTS > 20 ? LF_FETCH_SCREEN(u_vis5, px, 0) : vec4(1.0);
    vis[6] = NUM_LIGHTS > 24 ? LF_FETCH_SCREEN(u_vis6, px, 0) : vec4(1.0);
    vis[7] = NUM_LIGHTS > 28 ? LF_FETCH_SCREEN(u_vis7, px, 0) : vec4(1.0);
    vis[8] = NUM_LIGHTS > 32 ? LF_FETCH_SCREEN(u_vis8, px, 0) : vec4(1.0);
    vis[9] = NUM_LIGHTS > 36 ? LF_FETCH_SCREEN(u_vis9, px, 0) : vec4(1.0);
    vis[10] = NUM_LIGHTS > 40 ? LF_FETCH_SCREEN(u_vis10, px, 0) : vec4(1.0);
    vis[11] = NUM_LIGHTS > 44 ? LF_FETCH_SCREEN(u_vis11, px, 0) : vec4(1.0);
    vis[12] = NUM_LIGHTS > 48 ? LF_FETCH_SCREEN(u_vis12, px, 0) : vec4(1.0);
    vis[13] = NUM_LIGHTS > 52 ? LF_FETCH_SCREEN(u_vis13, px, 0) : vec4(1.0);
    vis[14] = NUM_LIGHTS > 56 ? LF_FETCH_SCREEN(u_vis14, px, 0) : vec4(1.0);
    vis[15] = NUM_LIGHTS > 60 ? LF_FETCH_SCREEN(u_vis15, px, 0) : vec4(1.0);
}
#endif

layout(location = 0) out vec4 frag_color;

vec3 slab_colour(int k) {
    vec3 c[6] = vec3[6](vec3(1, 0.2, 0.2), vec3(0.5, 0, 0), vec3(0.2, 1, 0.2), vec3(0, 0.5, 0),
                        vec3(0.3, 0.3, 1), vec3(0, 0, 0.5));
    return c[k];
}

void main() {
    LF_COUNT_INVOCATION();
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec4 gp = LF_FETCH_SCREEN(u_gposition, px, 0);   // a surface: the background is culled (stencil)
    int obj = int(gp.w + 0.5);
    vec4 gn = LF_FETCH_SCREEN(u_gnormal, px, 0);
    ObjectRecord ob = object_record(obj);
    vec3 p_w = gp.xyz;
    vec3 n_w = normalize(gn.xyz);
    vec3 albedo = LF_FETCH_SCREEN(u_galbedo, px, 0).rgb;
    vec3 p_obj = (ob.world_to_obj * vec4(p_w, 1.0)).xyz;
    vec3 ambient = albedo * u_ambient_light;
    vec3 direct = vec3(0.0);
    float mask = 1.0;
#if SHADOWS == 2
    vec4 vis_other[16];
    read_visibility(px, vis_other);
#endif
#if MESH_SHADOWS || (FIELD_MAPS && SHADOWS == 2)
    float dither_thr = lf_dither_threshold(gl_FragCoord.xy);   // (once per pixel, not per light)
#endif
#if MESH_SHADOWS
    bool mesh_self = dither_thr < object_mesh_cast(obj);   // shadows itself from its mesh's map
#endif
    for (int l = 0; l < NUM_LIGHTS; ++l) {
        LightRecord lt = lights[l];
        vec3 to_l = lt.position_type.xyz - p_w;
        float dist2 = dot(to_l, to_l);
        float dist = sqrt(dist2);
        vec3 w = to_l / max(dist, 1e-30);
        float factor = range_window(dist, lt.radiance_range.w);
#if HAS_SPOT
        if (lt.position_type.w > 0.5)
            factor *= spot_factor(lt.spot_dir_outer.xyz, w, lt.spot_inner.x, lt.spot_dir_outer.w);
#endif
        float ndotl = dot(n_w, w);
        bool want_diffuse = NORMAL_FIELD == 0;
        if (factor <= 0.0 || (NORMAL_FIELD == 1 && ndotl <= 0.0)) {
            if (l == u_debug_light) mask = ndotl > 0.0 ? 1.0 : 0.0;
            continue;
        }
        float cos_t = clamp(ndotl, 0.02, 1.0);
        float tan_theta = sqrt(1.0 - cos_t * cos_t) / cos_t;
        float vis = 1.0;
        float paper_d = 0.0;
        vec3 l_obj = (ob.world_to_obj * vec4(lt.position_type.xyz, 1.0)).xyz;
#if (SHADOWS >= 1 && SELF_SHADOW_LOOKUP) || NORMAL_FIELD == 0
#if MESH_SHADOWS && SELF_SHADOW_LOOKUP && NORMAL_FIELD
        if (!(mesh_self && mesh_light(l)))   // else its own shadow is its mesh's, in the map below
#endif
        vis = light_lookup(ob, l_obj, p_obj, true, tan_theta, want_diffuse, paper_d);
#if SHADOWS == 0 || !SELF_SHADOW_LOOKUP
        vis = 1.0;
#endif
#if MESH_SHADOWS && SELF_SHADOW_LOOKUP && !NORMAL_FIELD
        if (mesh_self && mesh_light(l)) vis = 1.0;   // (D: the field's; the shadow: the map below)
#endif
#endif
#if MESH_SHADOWS && SHADOWS == 2
        // The objects that cast from their meshes, this one among them where its mesh draws
        // it: P against the light's map (each map texel counts where its caster's mesh is
        // drawn at this pixel's dither threshold), once per pixel and light.
        if (mesh_light(l)) vis = min(vis, mesh_visibility(l, p_w, n_w, dither_thr));
#elif MESH_SHADOWS && SELF_SHADOW_LOOKUP && SHADOWS == 1
        if (mesh_self && mesh_light(l)) vis = min(vis, mesh_visibility(l, p_w, n_w, dither_thr));
#endif
#if SHADOWS == 2
        vis = min(vis, vis_other[l / 4][l % 4]);   // from the occlusion passes (lf_occlude.frag)
#if FIELD_MAPS
        // the other objects through the light's map of the fields, where it has one (pass 2
        // drew no volumes for it: render/lf_field_shadows.py)
        if (field_map_light(l)) vis = min(vis, field_map_visibility(l, p_w, obj, dither_thr));
#endif
#endif
#if NORMAL_FIELD
        float lambert = max(ndotl, 0.0);
#else
        float lambert = paper_d;
#endif
        if (l == u_debug_light) mask = ndotl > 0.0 ? vis : 0.0;
        direct += vis * factor * lambert / dist2 * lt.radiance_range.rgb;
    }
    vec3 color = ambient + albedo * direct;
#if DEBUG_MODE == 1
    color = albedo;
#elif DEBUG_MODE == 2
    color = direct;
#elif DEBUG_MODE == 3
    color = vec3(mask);
#elif DEBUG_MODE == 4
    color = vec3(length(p_w - u_cam_pos) / u_depth_range);
#elif DEBUG_MODE == 5
    color = slab_colour(int(gn.w + 0.5) & 7);
#elif DEBUG_MODE == 6
    color = n_w * 0.5 + 0.5;
#elif DEBUG_MODE == 8
    // Pixels drawn as mesh (render/lf_meshes.py: slab index + 8) tinted green.
    if (int(gn.w + 0.5) >= 8) color = mix(color, vec3(0.1, 0.9, 0.2), 0.5);
#endif
    frag_color = vec4(color, 1.0);
}
