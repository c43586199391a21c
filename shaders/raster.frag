#version 330 core
// Raster baseline shading (docs/SCENE.md section 2), one pass per term:
//   AMBIENT_PASS 1: a * ambient.color * ambient.intensity, alpha 1 (writes depth);
//   AMBIENT_PASS 0: one light, V * S * R * a * radiance * max(0, dot(n, w)) / d^2, alpha 0,
//                   blended ONE + ONE onto the ambient pass (depth LEQUAL, no depth write).
// Two-sided exactly as the exact renderer (render/truth.py): the geometric normal (from
// screen-space derivatives of the world position) is turned toward the eye, and the
// interpolated shading normal is flipped to the same side.
#include "shading.glsl"
#ifndef AMBIENT_PASS
#define AMBIENT_PASS 1
#endif
#ifndef SHADOWS
#define SHADOWS 1
#endif
#if !AMBIENT_PASS && SHADOWS
#include "shadow_lookup.glsl"
#endif

uniform sampler2D u_albedo_texture;  // linear RGB; a 1x1 white texture for untextured parts
uniform vec3 u_camera_position;
uniform vec3 u_ambient;              // ambient.color * ambient.intensity
uniform PunctualLight u_light;
// Shadow bias, in shadow texels at the receiver (scale-free): x constant, y slope (times
// tan of the angle between the geometric normal and the light), z normal offset.
uniform vec3 u_shadow_bias;
uniform float u_shadow_z_quantum;    // depth quantisation / z^2 (24-bit depth at near/far)

in vec3 v_world;
in vec3 v_normal;
in vec2 v_uv;
in vec3 v_color;

out vec4 frag_color;

void main() {
    vec3 albedo = v_color * texture(u_albedo_texture, v_uv).rgb;
#if AMBIENT_PASS
    frag_color = vec4(albedo * u_ambient, 1.0);
#else
    vec3 p = v_world;
    vec3 to_eye = u_camera_position - p;
    vec3 ng = cross(dFdx(p), dFdy(p));
    float ng_len = length(ng);
    vec3 n = normalize(v_normal);
    if (ng_len > 0.0) {
        ng /= ng_len;
    } else {
        ng = n;  // degenerate derivatives: fall back to the shading normal
    }
    if (dot(ng, to_eye) < 0.0) {
        ng = -ng;
    }
    if (dot(n, ng) < 0.0) {
        n = -n;
    }
    vec3 omega;
    float d;
    float geo = light_geometry(u_light, p, n, omega, d);
    if (geo <= 0.0) {
        discard;  // adds nothing: skip the blend
    }
    float vis = 1.0;
#if SHADOWS
    // Geometric normal toward the light's side, as the exact renderer offsets its shadow rays.
    vec3 ng_l = dot(ng, omega) >= 0.0 ? ng : -ng;
    float cos_t = clamp(dot(ng_l, omega), 0.0, 1.0);
    float sin_t = sqrt(max(0.0, 1.0 - cos_t * cos_t));
    float tan_t = min(sin_t / max(cos_t, 1e-4), 10.0);
    vec3 rel = p - u_light.position;
    float z_face = dot(rel, u_face_fwd[shadow_face(rel)]);
    float texel_z = 2.0 * max(z_face, 0.0) / (float(u_shadow_size) * u_face_scale);
    vec3 p_s = p + ng_l * (u_shadow_bias.z * texel_z * sin_t);
    float bias_z = texel_z * (u_shadow_bias.x + u_shadow_bias.y * tan_t)
                 + u_shadow_z_quantum * z_face * z_face;
    vis = shadow_visibility(p_s, ng_l, u_light.position, texel_z, bias_z, 2.0 * texel_z * tan_t);
#endif
    frag_color = vec4(vis * geo * albedo * u_light.radiance, 0.0);
#endif
}
