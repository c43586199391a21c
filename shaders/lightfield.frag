#version 330 core
// The light-field renderer (ALGORITHM.md §5): every pixel of an object's proxy box looks its
// eye ray up in the object's fields, finds the surface point P, writes P's depth (the
// z-buffer composites objects), then lights P from each light with self shadows and shadows
// from every other object whose box the segment P -> light crosses.
//
// Feature switches (defines, set by viewer/lightfield.py):
//   MAX_OBJECTS, MAX_LIGHTS   sizes of the uniform blocks
//   NUM_LIGHTS                lights in this scene (loop bound)
//   HAS_SPOT                  any spot light present
//   SHADOWS                   0 none, 1 self shadows only, 2 self + other objects
//   DEPTH_CORRECTION          re-aim camera-plane samples at P (Lumigraph) instead of plain quadrilinear
//   NORMAL_FIELD              diffuse from the normal field at P, else the paper's diffuse field
//                             looked up along the light ray
//   SOFT_SHADOWS              depth compared per interpolation corner (percentage-closer),
//                             else one comparison of the interpolated depth (the paper)
//   DEBUG_MODE                0 shaded, 1 ambient, 2 diffuse, 3 shadow mask, 4 depth, 5 slab, 6 normal
#include "lf_scene.glsl"
#include "lf_fields.glsl"
#include "shading.glsl"

flat in int v_obj;
in vec3 v_world;

uniform vec3 u_cam_pos;
uniform mat4 u_view_proj;
uniform vec3 u_ambient_light;   // ambient color * intensity
uniform float u_bias_scale;     // multiplier of the slope-scaled shadow bias
uniform int u_debug_light;      // light whose shadow mask DEBUG_MODE 3 shows
uniform float u_depth_range;    // DEBUG_MODE 4: world distance mapped to white

layout(location = 0) out vec4 frag_color;

const float COVERAGE_HIT = 0.5;

struct Surface {
    vec3 p_obj;      // object space
    vec3 albedo;     // linear
    vec3 n_obj;      // unit, object space, toward the viewer
    int k;           // slab of the eye ray
};

// Depth-corrected lookup (the Lumigraph's): every camera-plane sample re-aimed at the point
// of ray r at depth a, instead of reusing r's (s, t). Returns (coverage of the samples that see
// that point, their mean depth); st/g receive each corner's focal-plane point and fetch.
vec2 reaim(SlabRecord sr, SlabRay r, Corner c[4], int n_uv, int n_st, float a, float tol,
           out vec2 st[4], out vec4 g[4]) {
    vec3 q = lf_point(r, a);
    float cov = 0.0, depth = 0.0;
    for (int i = 0; i < 4; ++i) {
        st[i] = q.yz - lf_camera_slope(c[i].iuv, n_uv) * q.x;
        g[i] = lf_geometry(sr, c[i].iuv, st[i], r, n_st);
        float w = c[i].w * g[i].x * step(abs(g[i].y - a), tol);
        cov += w;
        depth += w * g[i].y;
    }
    return vec2(cov, cov > 0.0 ? depth / cov : a);
}

// Eye ray -> surface (steps 2-3). False when the fields hold no surface along this ray.
bool eye_lookup(ObjectRecord ob, vec3 o_obj, vec3 d_obj, out Surface s) {
    int k = slab_of(d_obj);
    SlabRay r = lf_slab_ray(ob, k, o_obj, d_obj);
    // A slab that was not baked shows nothing (documented fallback: the object is missing
    // from those directions, never garbage).
    if (r.rec < 0 || !lf_inside_window(r.st, r.window)) return false;
    SlabRecord sr = slab_records[r.rec];
    int n_uv = ob.slab_rec45.z, n_st = ob.slab_rec45.w;
    Corner c[4];
    lf_corners(r.slope, n_uv, c);
    vec2 st[4];
    vec4 g[4];
    float depth;
#if DEPTH_CORRECTION
    // Candidate depths from the camera-plane samples at the query's own (s, t): the nearest
    // and the farthest surface any of them sees. A candidate is accepted when the samples
    // re-aimed at the query ray's point at that depth agree (coverage >= 1/2), so a thin
    // face far from the focal plane is found even when no single sample sees it at (s, t),
    // and a point in mid-air (a silhouette) is rejected.
    float near_a = 1e30, far_a = -1e30;
    for (int i = 0; i < 4; ++i) {
        vec4 g0 = lf_geometry(sr, c[i].iuv, r.st, r, n_st);
        if (g0.x > 0.25) {
            near_a = min(near_a, g0.y);
            far_a = max(far_a, g0.y);
        }
    }
    if (near_a > 1e29) return false;
    float texel = 2.0 * max(r.window.x, r.window.y) / float(n_st);
    float tol = 4.0 * texel;
    vec2 res = reaim(sr, r, c, n_uv, n_st, near_a, tol, st, g);
    if (res.x < COVERAGE_HIT && far_a > near_a + tol)
        res = reaim(sr, r, c, n_uv, n_st, far_a, tol, st, g);
    if (res.x < COVERAGE_HIT) return false;
    depth = res.y;
    for (int i = 0; i < 4; ++i) c[i].w *= step(abs(g[i].y - depth), tol);
#else
    // The paper: plain quadrilinear lookup, coverage and the hit-weighted depth.
    float cov = 0.0;
    depth = 0.0;
    for (int i = 0; i < 4; ++i) {
        st[i] = r.st;
        g[i] = lf_geometry(sr, c[i].iuv, r.st, r, n_st);
        cov += c[i].w * g[i].x;
        depth += c[i].w * g[i].x * g[i].y;
    }
    if (cov < COVERAGE_HIT) return false;
    depth /= cov;
#endif
    if (depth < r.o.x) return false;   // the first surface of the line lies behind the camera
    vec3 albedo = vec3(0.0);
    vec3 normal = vec3(0.0);
    float wsum = 0.0;
    for (int i = 0; i < 4; ++i) {
        float w = c[i].w * g[i].x;
        if (w <= 0.0) continue;
        vec4 a = lf_ambient(sr, c[i].iuv, st[i], r, n_st);
        albedo += w * a.rgb;
        normal += w * lf_normal_decode(g[i].zw);
        wsum += w;
    }
    s.albedo = lf_srgb_decode(albedo / wsum);
    s.p_obj = slab_object_offset(k, lf_point(r, depth)) + ob.center_scale.xyz;
    s.n_obj = normalize(slab_object_dir(k, normal));
    s.k = k;
    return true;
}

// Visibility of P from a light through object j's depth field (steps 5-6). Both points in
// j's object space. With want_diffuse, also the paper's diffuse field D at P along the
// light ray (only meaningful for the receiving object itself).
float light_lookup(ObjectRecord ob, vec3 l_obj, vec3 p_obj, bool self_object, float tan_theta,
                   bool want_diffuse, out float diffuse) {
    diffuse = 0.0;
    vec3 dir = p_obj - l_obj;
    float len = length(dir);
    if (len <= 0.0) return 1.0;
    dir /= len;
    int k = slab_of(dir);
    SlabRay r = lf_slab_ray(ob, k, l_obj, dir);
    if (r.rec < 0) return 1.0;      // not baked: casts no shadow (documented)
    SlabRecord sr = slab_records[r.rec];
    int n_uv = ob.slab_rec45.z, n_st = ob.slab_rec45.w;
    vec3 pl = slab_local(k, p_obj, ob.center_scale.xyz);
    float a_light = r.o.x;
    float texel = 2.0 * max(r.window.x, r.window.y) / float(n_st);
    // Slope-scaled bias: bilinear depth over a surface tilted by theta to the ray errs by
    // about texel * tan(theta); other objects' surfaces only need the texel term.
    float bias = u_bias_scale * texel * (self_object ? (1.0 + min(tan_theta, 8.0)) : 1.0);
    Corner c[4];
    lf_corners(r.slope, n_uv, c);
    float occluded = 0.0;
#if DEPTH_CORRECTION
    // Depth-corrected: the nearest surface that any camera-plane sample sees at the light
    // ray's (s, t) is the candidate occluder Q; re-aim every sample at Q on the light ray.
    float cand = 1e30;
    for (int i = 0; i < 4; ++i) {
        vec4 g0 = lf_geometry(sr, c[i].iuv, r.st, r, n_st);
        if (g0.x > 0.25 && g0.y > a_light) cand = min(cand, g0.y);
    }
    if (cand > 1e29) return 1.0;    // nothing along this line
    float tol = 3.0 * texel + bias;
    vec2 st[4];
    vec4 g[4];
    vec2 res = reaim(sr, r, c, n_uv, n_st, cand, tol, st, g);
    float a_hit = res.y;
    if (want_diffuse && res.x > 1e-3) {
        float dsum = 0.0;
        for (int i = 0; i < 4; ++i) {
            float agree = c[i].w * g[i].x * step(abs(g[i].y - cand), tol);
            if (agree > 0.0) dsum += agree * lf_ambient(sr, c[i].iuv, st[i], r, n_st).a / g[i].x;
        }
        diffuse = dsum / res.x;
    }
#if SOFT_SHADOWS
    for (int i = 0; i < 4; ++i)        // percentage-closer over the re-aimed corners
        occluded += c[i].w * step(COVERAGE_HIT, g[i].x) * step(g[i].y, pl.x - bias) * step(a_light + bias, g[i].y);
#else
    occluded = step(COVERAGE_HIT, res.x) * step(a_hit, pl.x - bias) * step(a_light + bias, a_hit);
#endif
#else
    // The paper's lookup: depth of the first surface along the light ray, interpolated.
    float cov = 0.0, a_hit = 0.0, dsum = 0.0;
    for (int i = 0; i < 4; ++i) {
        vec4 g = lf_geometry(sr, c[i].iuv, r.st, r, n_st);
        cov += c[i].w * g.x;
        a_hit += c[i].w * g.x * g.y;
        if (want_diffuse) dsum += c[i].w * lf_ambient(sr, c[i].iuv, r.st, r, n_st).a;
    }
    if (cov < 0.05) return 1.0;     // nothing along this line
    a_hit /= cov;
    if (want_diffuse) diffuse = dsum / cov;
    float dm = 2.0 / float(n_uv - 1);
    // Plain interpolation across camera-plane samples errs by about (slope step) x distance
    // from the focal plane: the paper's single comparison needs that in its bias too.
    float b = bias + 0.5 * dm * abs(pl.x) * min(tan_theta, 8.0) * u_bias_scale;
#if SOFT_SHADOWS
    for (int i = 0; i < 4; ++i) {
        vec4 g = lf_geometry(sr, c[i].iuv, r.st, r, n_st);
        occluded += c[i].w * step(COVERAGE_HIT, g.x) * step(g.y, pl.x - b) * step(a_light + b, g.y);
    }
#else
    occluded = step(COVERAGE_HIT, cov) * step(a_hit, pl.x - b) * step(a_light + b, a_hit);
#endif
#endif
    return 1.0 - occluded;
}

vec3 slab_colour(int k) {
    vec3 c[6] = vec3[6](vec3(1, 0.2, 0.2), vec3(0.5, 0, 0), vec3(0.2, 1, 0.2), vec3(0, 0.5, 0),
                        vec3(0.3, 0.3, 1), vec3(0, 0, 0.5));
    return c[k];
}

void main() {
    ObjectRecord ob = objects[v_obj];
    vec3 dir_w = normalize(v_world - u_cam_pos);
    vec3 o_obj = (ob.world_to_obj * vec4(u_cam_pos, 1.0)).xyz;
    vec3 d_obj = normalize(mat3(ob.world_to_obj) * dir_w);
    Surface s;
    if (!eye_lookup(ob, o_obj, d_obj, s)) discard;

    vec3 p_w = (ob.obj_to_world * vec4(s.p_obj, 1.0)).xyz;
    vec4 clip = u_view_proj * vec4(p_w, 1.0);
    if (clip.w <= 0.0) discard;
    gl_FragDepth = clamp(clip.z / clip.w * 0.5 + 0.5, 0.0, 1.0);

    vec3 n_w = normalize(mat3(ob.obj_to_world) * s.n_obj);
    if (dot(n_w, dir_w) > 0.0) n_w = -n_w;   // two-sided: toward the viewer

    vec3 ambient = s.albedo * u_ambient_light;
    vec3 direct = vec3(0.0);
    float mask = 1.0;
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
#if SHADOWS >= 1 || NORMAL_FIELD == 0
        vis = light_lookup(ob, l_obj, s.p_obj, true, tan_theta, want_diffuse, paper_d);
#if SHADOWS == 0
        vis = 1.0;
#endif
#endif
#if SHADOWS == 2
        for (int j = 0; j < u_num_objects && vis > 0.0; ++j) {
            if (j == v_obj) continue;
            uint bits = j < 32 ? lt.occluders.x : lt.occluders.y;
            if ((bits & (1u << uint(j % 32))) == 0u) continue;
            ObjectRecord oj = objects[j];
            vec3 lj = (oj.world_to_obj * vec4(lt.position_type.xyz, 1.0)).xyz;
            vec3 pj = (oj.world_to_obj * vec4(p_w, 1.0)).xyz;
            vec2 iv = lf_box_interval(oj, lj, pj - lj);
            if (iv.x >= iv.y || iv.y <= 0.0 || iv.x >= 1.0) continue;  // segment misses the box
            float unused;
            vis = min(vis, light_lookup(oj, lj, pj, false, 0.0, false, unused));
        }
#endif
#if NORMAL_FIELD
        float lambert = max(ndotl, 0.0);
#else
        float lambert = paper_d;
#endif
        if (l == u_debug_light) mask = vis * step(0.0, ndotl);
        direct += vis * factor * lambert / dist2 * lt.radiance_range.rgb;
    }
    vec3 color = ambient + s.albedo * direct;
#if DEBUG_MODE == 1
    color = s.albedo;
#elif DEBUG_MODE == 2
    color = direct;
#elif DEBUG_MODE == 3
    color = vec3(mask);
#elif DEBUG_MODE == 4
    color = vec3(length(p_w - u_cam_pos) / u_depth_range);
#elif DEBUG_MODE == 5
    color = slab_colour(s.k);
#elif DEBUG_MODE == 6
    color = n_w * 0.5 + 0.5;
#endif
    frag_color = vec4(color, 1.0);
}
