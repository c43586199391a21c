#version 330 core
// Light-field renderer, pass 1 (G-buffer): every pixel of an object's proxy (its k-DOP) looks
// its eye ray up in the object's fields (docs/METHOD.md §5 steps 1-3), finds the surface point
// P and writes P's depth, so the z-buffer composites objects (it replaces the paper's
// per-frame object sort). Only the nearest surface per pixel reaches the lighting pass, so
// shadows and lights are paid once per pixel, not once per overlapping proxy.
//
// Defines: MAX_OBJECTS, MAX_FIELDS, MAX_SLABS, MAX_LIGHTS (uniform block rows), DEPTH_CORRECTION (re-aim
// camera-plane samples at P, the Lumigraph's correction, instead of plain quadrilinear),
// FRONT_FACES and CONSERVATIVE_DEPTH (below).
//
// The proxies' front faces are drawn (render/lf_gbuffer.py GBufferPass.draw): P lies behind
// the front face its pixel's ray enters the proxy by, so the depth written is never less than
// the rasterised one, which the shader declares (GL_ARB_conservative_depth, where the driver
// has it: CONSERVATIVE_DEPTH). A GPU may then run its early depth test on the rasterised depth
// and skip the lookup of a proxy that lies behind a surface already drawn; without the
// declaration, writing gl_FragDepth turns that test off. Objects whose proxy may hold the
// camera or meet the near plane also have their back faces drawn (FRONT_FACES 0), which cover
// every pixel of a proxy seen from inside.
#ifndef FRONT_FACES
#define FRONT_FACES 1
#endif
#ifndef CONSERVATIVE_DEPTH
#define CONSERVATIVE_DEPTH 0
#endif
#if CONSERVATIVE_DEPTH && FRONT_FACES
#extension GL_ARB_conservative_depth : require
layout(depth_greater) out float gl_FragDepth;
#endif
#define LF_PASS_INDEX 0             // lf_fetch.glsl
#define LF_EARLY_FRAGMENT_TESTS 0   // it writes gl_FragDepth: the depth test runs after it
#include "lf_fetch.glsl"
#include "lf_scene.glsl"
#include "lf_fields.glsl"
#include "lf_eye.glsl"
#include "lf_dither.glsl"

flat in int v_obj;
in vec3 v_world;

uniform vec3 u_cam_pos;
uniform mat4 u_view_proj;

layout(location = 0) out vec4 g_position;   // world P, object index
layout(location = 1) out vec4 g_normal;     // world normal toward the viewer, slab index
layout(location = 2) out vec4 g_albedo;     // linear albedo, times the object's tint

void main() {
    LF_COUNT_INVOCATION();
    // the pixels its mesh draws while the object dissolves into it (render/lf_meshes.py)
    if (lf_dither_mesh(gl_FragCoord.xy, object_mesh_share(v_obj))) discard;
    ObjectRecord ob = object_record(v_obj);
    vec3 dir_w = normalize(v_world - u_cam_pos);
    vec3 o_obj = (ob.world_to_obj * vec4(u_cam_pos, 1.0)).xyz;
    vec3 d_obj = normalize(mat3(ob.world_to_obj) * dir_w);
    Surface s;
    if (!eye_lookup(ob, o_obj, d_obj, s)) discard;
    vec3 p_w = (ob.obj_to_world * vec4(s.p_obj, 1.0)).xyz;
    vec4 clip = u_view_proj * vec4(p_w, 1.0);
    if (clip.w <= 0.0) discard;
    // A surface in front of the near plane (a box the near plane cuts) stays just behind it,
    // one beyond the far plane just before it: depth 1 (the clear) is the background's.
    float depth = clamp(clip.z / clip.w * 0.5 + 0.5, 1e-6, 1.0 - 1.0 / 8388608.0);
#if FRONT_FACES
    // (a P a rounding error in front of its proxy's face keeps the face's depth: the promise
    // of depth_greater holds, with the declaration or without it)
    depth = max(depth, gl_FragCoord.z);
#endif
    gl_FragDepth = depth;
    vec3 n_w = normalize(mat3(ob.obj_to_world) * s.n_obj);
    // Two-sided: the bake turned the normal to the side its (nearly parallel) rays saw, by the
    // geometric normal as render/truth.py does; flipping it again by the eye ray would undo that.
    g_position = vec4(p_w, float(v_obj));
    g_normal = vec4(n_w, float(s.k));
    g_albedo = vec4(s.albedo * object_tint(v_obj), 1.0);
}
