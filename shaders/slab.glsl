// Slab math (docs/METHOD.md §3): THE definition shared by the bake and the render shaders.
// Include it, do not compile it alone:  #include "slab.glsl"
// NumPy mirror: lightslab.core.slab (same names; tests/core/test_slab.py compares both at 1e-5).
//
// Per object, in object space; box centre c, half extents h (padded mesh bounds).
// Slab k in 0..5 = +x -x +y -y +z -z: axis a = k / 2, sign σ = +1 (even k) or -1 (odd k).
// A direction d belongs to the slab of its dominant axis (ties x < y < z) and that axis' sign.
// Local frame (A, B, E): A = σ (p_a - c_a) grows along travel; (b, e) = (y, z) for a = x,
// (z, x) for a = y, (x, y) for a = z; B = p_b - c_b, E = p_e - c_e.
// Camera plane at infinity: (u, v) = (d_b, d_e) / |d_a| in [-1, 1]² (slopes), sampled with
// endpoints included. Focal plane A = 0: s = B_o - u A_o, t = E_o - v A_o. Each camera-plane
// sample has its tight window s in [-W_b, W_b], W_b = h_b + |u| h_a (and W_e = h_e + |v| h_a),
// sampled at N_st texel centres.
// The ray is p(A) = (A, s + u A, t + v A) in local coordinates.
// Depth field zn = A_hit / h_a (no hit: +1). Normals: octahedral encoding in [-1, 1]².
// ("half" is a reserved word in GLSL, hence "half_ext".)

const int SLAB_COUNT = 6;

// Axis a (0 x, 1 y, 2 z) of slab k.
int slab_axis(int slab) {
    return slab / 2;
}

// σ: +1 for +x +y +z, -1 for -x -y -z.
float slab_sign(int slab) {
    return (slab % 2 == 0) ? 1.0 : -1.0;
}

// Slab of a direction: dominant axis (ties x < y < z, like argmax) and its sign.
int slab_of(vec3 d) {
    vec3 m = abs(d);
    int a = (m.x >= m.y && m.x >= m.z) ? 0 : ((m.y >= m.z) ? 1 : 2);
    return 2 * a + ((d[a] < 0.0) ? 1 : 0);
}

// Local (A, B, E) of an object-space offset q = p - c (or of a direction) in slab k.
vec3 slab_local_offset(int slab, vec3 q) {
    int a = slab_axis(slab);
    vec3 l = (a == 0) ? q.xyz : ((a == 1) ? q.yzx : q.zxy);
    l.x *= slab_sign(slab);
    return l;
}

// Local (A, B, E) of an object-space point.
vec3 slab_local(int slab, vec3 p, vec3 center) {
    return slab_local_offset(slab, p - center);
}

// Local direction (σ d_a, d_b, d_e) of an object-space direction.
vec3 slab_local_dir(int slab, vec3 d) {
    return slab_local_offset(slab, d);
}

// Object-space offset of a local vector: inverse of slab_local_offset.
vec3 slab_object_offset(int slab, vec3 l) {
    int a = slab_axis(slab);
    l.x *= slab_sign(slab);
    return (a == 0) ? l.xyz : ((a == 1) ? l.zxy : l.yzx);
}

// Object-space direction of a local direction.
vec3 slab_object_dir(int slab, vec3 l) {
    return slab_object_offset(slab, l);
}

// The local frame as a matrix F with F * (p - c) = (A, B, E) (a rotation or a reflection;
// transpose(F) maps back). Columns: the local images of the object axes x, y, z.
mat3 slab_frame(int slab) {
    return mat3(slab_local_offset(slab, vec3(1.0, 0.0, 0.0)),
                slab_local_offset(slab, vec3(0.0, 1.0, 0.0)),
                slab_local_offset(slab, vec3(0.0, 0.0, 1.0)));
}

// Half extents (h_a, h_b, h_e) of the box in the slab's frame.
vec3 slab_half(int slab, vec3 half_ext) {
    return abs(slab_local_offset(slab, half_ext));
}

// h_a: half length of the box along the slab axis (zn = A / h_a).
float slab_depth_half(int slab, vec3 half_ext) {
    return slab_half(slab, half_ext).x;
}

// Widest focal-plane half windows (W_b, W_e) = (h_b + h_a, h_e + h_a): any slope |u|, |v| <= 1.
vec2 slab_windows(int slab, vec3 half_ext) {
    vec3 h = slab_half(slab, half_ext);
    return h.yz + h.x;
}

// Tight half windows of slope (u, v): (h_b + |u| h_a, h_e + |v| h_a), the box's shadow on the
// focal plane along that direction. Each camera-plane sample is baked over its own.
vec2 slab_windows_at(int slab, vec3 half_ext, vec2 uv) {
    vec3 h = slab_half(slab, half_ext);
    return h.yz + abs(uv) * h.x;
}

// (u, v, s, t) of the ray (o, d) in slab k (d must travel along the slab: σ d_a > 0).
// half_ext is unused: (s, t) are absolute focal-plane coordinates (see slab_windows).
vec4 ray_to_uvst(int slab, vec3 o, vec3 d, vec3 center, vec3 half_ext) {
    vec3 lo = slab_local(slab, o, center);
    vec3 ld = slab_local_dir(slab, d);
    vec2 uv = ld.yz / ld.x;
    return vec4(uv, lo.yz - uv * lo.x);
}

// Object-space point at local depth A on the ray (u, v, s, t): local (A, s + u A, t + v A).
vec3 slab_point(int slab, vec4 uvst, float depth_a, vec3 center) {
    return center + slab_object_offset(slab, vec3(depth_a, uvst.zw + uvst.xy * depth_a));
}

// Unit object-space direction of slopes (u, v) in slab k.
vec3 slab_ray_dir(int slab, vec2 uv) {
    return slab_object_dir(slab, normalize(vec3(1.0, uv)));
}

// The ray (u, v, s, t): its point on the focal plane and its unit direction, object space.
void uvst_to_ray(int slab, vec4 uvst, vec3 center, out vec3 point, out vec3 dir) {
    point = slab_point(slab, uvst, 0.0, center);
    dir = slab_ray_dir(slab, uvst.xy);
}

// Fractional camera-plane index of slope u: (u + 1) / 2 (N_uv - 1); samples at integers.
float uv_index(float u, int n_uv) {
    return (u + 1.0) * 0.5 * float(n_uv - 1);
}

vec2 uv_index(vec2 uv, int n_uv) {
    return (uv + 1.0) * 0.5 * float(n_uv - 1);
}

// Slope of a camera-plane index (inverse of uv_index).
float uv_value(float index, int n_uv) {
    return index * 2.0 / float(n_uv - 1) - 1.0;
}

// Fractional focal-plane texel coordinate: (s + W) / (2 W) N_st - 0.5; centres at integers.
float st_texel(float s, float w, int n_st) {
    return (s + w) / (2.0 * w) * float(n_st) - 0.5;
}

vec2 st_texel(vec2 st, vec2 w, int n_st) {
    return (st + w) / (2.0 * w) * float(n_st) - 0.5;
}

// Focal-plane coordinate of a texel coordinate (inverse of st_texel).
float st_value(float texel, float w, int n_st) {
    return (texel + 0.5) * 2.0 * w / float(n_st) - w;
}

// Normalised depth zn of a local depth A, and back.
float slab_zn(float depth_a, float h_a) {
    return depth_a / h_a;
}

float slab_depth_a(float zn, float h_a) {
    return zn * h_a;
}

vec2 oct_sign_not_zero(vec2 v) {
    return vec2(v.x >= 0.0 ? 1.0 : -1.0, v.y >= 0.0 ? 1.0 : -1.0);
}

// Octahedral encoding of a unit vector into [-1, 1]².
vec2 oct_encode(vec3 n) {
    n /= (abs(n.x) + abs(n.y) + abs(n.z));
    return (n.z >= 0.0) ? n.xy : (1.0 - abs(n.yx)) * oct_sign_not_zero(n.xy);
}

// Unit vector of octahedral coordinates (inverse of oct_encode).
vec3 oct_decode(vec2 p) {
    vec3 n = vec3(p, 1.0 - abs(p.x) - abs(p.y));
    float f = max(-n.z, 0.0);
    n.xy -= f * oct_sign_not_zero(n.xy);
    return normalize(n);
}

// Parametric [t0, t1] of the points o + t d inside the box [lo, hi] (t0 >= t1: none). A
// component of d under 1e-20 makes the ray parallel to that pair of faces: no bound there
// when o lies between them, no point at all when it does not. Written out rather than left
// to 1 / 0 = inf and min/max of 0 * inf = NaN, which GLSL does not define (fast-math GPUs
// differ). NumPy mirror: lightslab.core.slab.box_interval.
vec2 box_interval(vec3 lo, vec3 hi, vec3 o, vec3 d) {
    bvec3 parallel = lessThan(abs(d), vec3(1e-20));
    vec3 inv = 1.0 / mix(d, vec3(1.0), parallel);
    vec3 a = (lo - o) * inv;
    vec3 b = (hi - o) * inv;
    vec3 tmin = mix(min(a, b), vec3(-1e30), parallel);
    vec3 tmax = mix(max(a, b), vec3(1e30), parallel);
    vec3 outside = vec3(lessThan(o, lo)) + vec3(greaterThan(o, hi));
    if (dot(vec3(parallel), outside) > 0.0) return vec2(1e30, -1e30);
    return vec2(max(max(tmin.x, tmin.y), tmin.z), min(min(tmax.x, tmax.y), tmax.z));
}
