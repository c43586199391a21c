// Eye-ray lookup of the light-field renderer (docs/METHOD.md §5 steps 2-3). EYE_DEPTH_ONLY 1:
// the surface point alone, no albedo or normal fetched.
#ifndef EYE_DEPTH_ONLY
#define EYE_DEPTH_ONLY 0
#endif

struct Surface {
    vec3 p_obj;      // object space
    vec3 albedo;     // linear
    vec3 n_obj;      // unit, object space, toward the viewer
    int k;           // slab of the eye ray
};

// Eye ray -> surface (steps 2-3). False when the fields hold no surface along this ray.
bool eye_lookup(ObjectRecord ob, vec3 o_obj, vec3 d_obj, out Surface s) {
    int k = slab_of(d_obj);
    SlabRay r = lf_slab_ray(ob, k, o_obj, d_obj);
    // A slab that was not baked shows nothing (documented fallback: the object is missing
    // from those directions, never garbage).
    if (r.rec < 0 || !lf_inside_window(r.st, r.window)) return false;
    SlabRecord sr = slab_records[r.rec];
    int n_uv = ob.slab_rec45.z, n_st = lf_slab_st(ob, sr);
    Corner c[4];
    lf_corners(r.slope, n_uv, c);
    vec2 st[4];
    vec4 g[4];
    float depth;
#if DEPTH_CORRECTION
    // First guess from the camera-plane samples at the query's own (s, t): their
    // coverage-weighted depth. It is refined by re-aiming every sample at the query ray's
    // point at that depth (one fixed-point step) and accepted when the re-aimed samples agree
    // (coverage >= 1/2): a grazing surface far from the focal plane is found although no
    // sample sees it at (s, t), and a point in mid-air (a silhouette) is rejected.
    float near_a = 1e30, far_a = -1e30, cov0 = 0.0, mean0 = 0.0, min_c = 1.0;
    vec4 inv;   // each sample's inverse depth
    for (int i = 0; i < 4; ++i) {
        vec4 g0 = lf_geometry(sr, c[i].iuv, r.st, r, n_st);
        cov0 += c[i].w * g0.x;
        mean0 += c[i].w * g0.x * g0.y;
        inv[i] = 1.0 / (abs(g0.y) > 1e-20 ? g0.y : 1e-20);   // (read only for a plane off the focal plane)
        min_c = min(min_c, g0.x);
        if (g0.x > 0.25) {
            near_a = min(near_a, g0.y);
            far_a = max(far_a, g0.y);
        }
    }
    if (cov0 < 0.05) return false;
    float texel = lf_texel(r, n_st);
    float tol = 4.0 * texel;
    // The first guess: where the four samples see one plane, their depths interpolated as
    // inverses. Along the rays through one focal-plane point, a plane's depth is
    // K / (a + b u + c v): its inverse is linear in the slope (u, v), so the bilinear weights
    // give it exactly, and the four inverses satisfy inv0 + inv3 = inv1 + inv2 (the corners
    // of a grid cell), while the mean of the depths is off by about the slopes' spread times
    // the depth: on planes (the demo floor, seen along slabs whose focal plane crosses it) the
    // inverse guess spares most pixels the fixed-point step. Elsewhere (curved surfaces,
    // where the mean agrees better with the sampled field's fixed point, hence the tight
    // planarity test; silhouettes, several surfaces, samples on both sides of the focal
    // plane) the coverage-weighted mean.
    float spread = max(max(inv.x, inv.y), max(inv.z, inv.w)) - min(min(inv.x, inv.y), min(inv.z, inv.w));
    bool plane = min_c > COVERAGE_HIT && (near_a > texel || far_a < -texel)
              && abs(inv.x + inv.w - inv.y - inv.z) <= spread * (1.0 / 1024.0);
    // Self-occluding objects (the knot): the samples may see different layers; the nearest
    // one is the last guess, a third pass (PASSES, lf_fields.glsl).
    float guess = plane ? 1.0 / dot(vec4(c[0].w, c[1].w, c[2].w, c[3].w), inv) : mean0 / cov0;
    vec3 res;
    for (int pass = 0; pass < PASSES(3); ++pass) {
        res = reaim(sr, r, c, n_uv, n_st, guess, tol, st, g);
        if (pass == 2 || (pass == 1 && !(res.x < COVERAGE_HIT && near_a < 1e29))) break;
        // Converged: the re-aimed samples' depth agrees with the guess to an eighth of a
        // texel, so a second step would move their focal-plane points by a sliver of one
        // (slopes differ by < 1). A SIMD group whose fragments all converge skips the pass.
        if (pass == 0 && res.x >= COVERAGE_HIT && abs(res.z - guess) < 0.125 * texel) break;
        guess = pass == 0 ? res.z : near_a;
    }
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
#if EYE_DEPTH_ONLY
    // (the lights' shadow maps, lf_field_map.frag, need the point alone)
    s.albedo = vec3(0.0);
    s.n_obj = vec3(0.0);
#else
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
    s.n_obj = normalize(slab_object_dir(k, normal));
#endif
    s.p_obj = slab_object_offset(k, lf_point(r, depth)) + ob.center_scale.xyz;
    s.k = k;
    return true;
}
