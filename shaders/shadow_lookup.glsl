// Visibility V of docs/SCENE.md section 2 from a light's shadow atlas (raster baseline).
// Include it, do not compile it alone; needs the uniforms below (set by render/raster.py).
//
// Layout: face f (0..5 = +x, -x, +y, -y, +z, -z for a cube; 0 only for a spot frustum) is the
// S x S tile at texel offset ((f % 3) * S, (f / 3) * S) of a 3S x 2S depth texture. Face f has
// an orthonormal basis (right, up, fwd) given by the CPU, the same one its view matrix was
// built from, so the CPU table is the single source of truth; only the major-axis face choice
// below assumes the +x, -x, +y, -y, +z, -z order.
#ifndef LIGHTSLAB_SHADOW_LOOKUP_GLSL
#define LIGHTSLAB_SHADOW_LOOKUP_GLSL

uniform sampler2D u_shadow_atlas;  // DEPTH_COMPONENT24, compare mode off, texelFetch only
uniform int u_shadow_faces;        // 6: cube around a point (or wide spot); 1: spot frustum
uniform int u_shadow_size;         // S, texels per tile side
uniform int u_face_mask;           // bit f set: face f was drawn this frame (else nothing to hit)
uniform vec3 u_face_right[6];
uniform vec3 u_face_up[6];
uniform vec3 u_face_fwd[6];
uniform float u_face_scale;        // 1 / tan(half field of view): 1 for cube faces
uniform float u_shadow_near;
uniform float u_shadow_far;

int shadow_face(vec3 d) {
    if (u_shadow_faces == 1) {
        return 0;
    }
    vec3 a = abs(d);
    if (a.x >= a.y && a.x >= a.z) {
        return d.x >= 0.0 ? 0 : 1;
    }
    if (a.y >= a.z) {
        return d.y >= 0.0 ? 2 : 3;
    }
    return d.z >= 0.0 ? 4 : 5;
}

// Distance along the face axis of the stored (window-space) depth of a perspective face.
float shadow_depth_to_z(float depth) {
    float n = u_shadow_near;
    float f = u_shadow_far;
    float ndc = depth * 2.0 - 1.0;
    return 2.0 * n * f / ((f + n) - ndc * (f - n));
}

// One tap: is the receiver lit, looking the atlas up in direction `probe` (the receiver's own
// direction, or a PCF neighbour)? `receiver` is the receiver's position relative to the light,
// `ng` its geometric normal (toward the light's side). The stored depth belongs to the texel
// centre, so the receiver is compared where its tangent plane crosses the ray through that
// centre (receiver-plane depth), not at its own depth: on flat receivers this removes the
// slope-dependent acne that a constant bias would have to cover. `plane_limit` bounds how far
// that plane depth may move from the receiver's depth (grazing planes), bias_z is subtracted.
float shadow_tap(vec3 probe, vec3 receiver, vec3 ng, float bias_z, float plane_limit) {
    int f = shadow_face(probe);
    if ((u_face_mask & (1 << f)) == 0) {
        return 1.0;  // no caster in this face's frustum (its tile was not even cleared)
    }
    vec3 right = u_face_right[f];
    vec3 up = u_face_up[f];
    vec3 fwd = u_face_fwd[f];
    float zp = dot(probe, fwd);
    float z = dot(receiver, fwd);
    if (zp <= 0.0 || z <= u_shadow_near) {
        return 1.0;  // behind a spot frustum, or nearer to the light than anything drawn
    }
    vec2 uc = vec2(dot(probe, right), dot(probe, up)) * (u_face_scale / zp);
    if (u_shadow_faces == 1 && (abs(uc.x) > 1.0 || abs(uc.y) > 1.0)) {
        return 1.0;  // outside the spot frustum: the spot factor is 0 there anyway
    }
    int s = u_shadow_size;
    ivec2 local = clamp(ivec2(floor((uc * 0.5 + 0.5) * float(s))), ivec2(0), ivec2(s - 1));
    float stored = texelFetch(u_shadow_atlas, local + ivec2(f % 3, f / 3) * s, 0).r;
    if (stored >= 1.0) {
        return 1.0;  // nothing drawn in this texel
    }
    // Direction (with unit component along fwd) through the texel centre.
    vec2 centre = (vec2(local) + 0.5) / float(s) * 2.0 - 1.0;
    vec3 dir_c = fwd + (centre.x * right + centre.y * up) / u_face_scale;
    float denom = dot(ng, dir_c);
    float z_plane = z;
    // The texel-centre ray meets the tangent plane at depth dot(ng, d) / dot(ng, dir_c) (the ray
    // crosses it from the light's side when denom < 0).
    if (denom < -1e-6) {
        z_plane = clamp(dot(ng, receiver) / denom, z - plane_limit, z + plane_limit);
    }
    return (z_plane - bias_z) <= shadow_depth_to_z(stored) ? 1.0 : 0.0;
}

// V in [0, 1] at world point p (already moved by the normal offset) with geometric normal ng
// (unit, toward the light's side) for a light at light_pos. texel_z: world size of one shadow
// texel at the receiver's depth; bias_z: total depth bias; plane_limit: see shadow_tap.
// PCF_RADIUS (define, default 0): (2r+1)^2 taps spaced one texel apart in the receiver's face
// plane; each tap chooses its own face, so kernels straddling a cube edge stay correct.
#ifndef PCF_RADIUS
#define PCF_RADIUS 0
#endif
float shadow_visibility(vec3 p, vec3 ng, vec3 light_pos, float texel_z, float bias_z,
                        float plane_limit) {
    vec3 d = p - light_pos;
#if PCF_RADIUS == 0
    return shadow_tap(d, d, ng, bias_z, plane_limit);
#else
    int f = shadow_face(d);
    vec3 right = u_face_right[f] * texel_z;
    vec3 up = u_face_up[f] * texel_z;
    float sum = 0.0;
    for (int j = -PCF_RADIUS; j <= PCF_RADIUS; ++j) {
        for (int i = -PCF_RADIUS; i <= PCF_RADIUS; ++i) {
            float reach = 1.0 + float(max(abs(i), abs(j)));
            sum += shadow_tap(d + float(i) * right + float(j) * up, d, ng, bias_z,
                              plane_limit * reach);
        }
    }
    float taps = float((2 * PCF_RADIUS + 1) * (2 * PCF_RADIUS + 1));
    return sum / taps;
#endif
}

#endif
