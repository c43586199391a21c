#version 330 core
// The lights' shadow maps of the fields (render/lf_field_shadows.py): the G-buffer's eye-ray
// lookup (docs/METHOD.md §5 steps 2-3) with the eye at the light, so each map texel holds the
// nearest surface the fields hold along its ray from the light (the depth test keeps it):
// its distance to the light, and its object. The boxes' front faces as seen from the light
// are drawn, so the depth written (GL's perspective depth of that surface in the face's
// frustum) is never less than the rasterised one; the shader declares it where the driver
// can (CONSERVATIVE_DEPTH), so a GPU's early depth test skips boxes behind a surface drawn.
//
// Defines: MAX_OBJECTS, MAX_FIELDS, MAX_SLABS, MAX_LIGHTS (uniform block rows),
// DEPTH_CORRECTION, CONSERVATIVE_DEPTH.
#ifndef CONSERVATIVE_DEPTH
#define CONSERVATIVE_DEPTH 0
#endif
#if CONSERVATIVE_DEPTH
#extension GL_ARB_conservative_depth : require
layout(depth_greater) out float gl_FragDepth;
#endif
#define LF_PASS_INDEX 1             // lf_fetch.glsl (shadow work, as pass 2's)
#define LF_EARLY_FRAGMENT_TESTS 0   // it writes gl_FragDepth
#define EYE_DEPTH_ONLY 1            // lf_eye.glsl: the point alone
#include "lf_fetch.glsl"
#include "lf_scene.glsl"
#include "lf_fields.glsl"
#include "lf_eye.glsl"
#define FIELD_MAP_BLOCK_ONLY 1
#include "field_shadow.glsl"

in vec3 v_world;
flat in int v_obj;
flat in int v_light;
flat in int v_face;
layout(location = 0) out vec2 map_out;

void main() {
    LF_COUNT_INVOCATION();
    ObjectRecord ob = object_record(v_obj);
    vec3 light = lights[v_light].position_type.xyz;
    vec3 dir_w = normalize(v_world - light);
    vec3 o_obj = (ob.world_to_obj * vec4(light, 1.0)).xyz;
    vec3 d_obj = normalize(mat3(ob.world_to_obj) * dir_w);
    Surface s;
    if (!eye_lookup(ob, o_obj, d_obj, s)) discard;
    vec3 d = (ob.obj_to_world * vec4(s.p_obj, 1.0)).xyz - light;
    vec4 m = field_map_of[v_light];
    vec4 clip = cube_face_clip(d, v_face, m.z, m.w);
    if (clip.w <= 0.0) discard;
    float depth = clamp(clip.z / clip.w * 0.5 + 0.5, 0.0, 1.0 - 1.0 / 8388608.0);
    gl_FragDepth = max(depth, gl_FragCoord.z);
    map_out = vec2(length(d), float(v_obj));
}
