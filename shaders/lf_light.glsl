// Light-ray lookups of the light-field renderer (docs/METHOD.md §5 steps 4-6): visibility through
// an object's depth field and the paper's diffuse field along the light ray.

uniform float u_bias_scale;     // multiplier of the slope-scaled shadow bias

// The candidate occluder Q of step 6: the nearest surface any sample (fetches g) sees after
// the light (slab depth a_light); 1e30 when none does.
float first_after(float cand, vec4 g, float a_light) {   // one sample's part
    return g.x > 0.25 && g.y > a_light ? min(cand, g.y) : cand;
}

float first_after(vec4 g[4], float a_light) {
    float cand = 1e30;
    for (int i = 0; i < 4; ++i) cand = first_after(cand, g[i], a_light);
    return cand;
}

#if DEPTH_CORRECTION
// One corner's part of the percentage-closer occluded fraction below.
float occluded_sample(Corner c, vec4 g, float p_a, float bias, float a_light) {
    return c.w * step(COVERAGE_HIT, g.x) * step(g.y, p_a - bias) * step(a_light + bias, g.y);
}

// The occluded fraction of P (slab depth p_a) once the samples are re-aimed at Q (fetches g,
// reaim's result res): percentage-closer over the corners, or one comparison.
float occluded_fraction(Corner c[4], vec4 g[4], vec3 res, float p_a, float bias, float a_light) {
#if SOFT_SHADOWS
    float occluded = 0.0;
    for (int i = 0; i < 4; ++i) occluded += occluded_sample(c[i], g[i], p_a, bias, a_light);
    return occluded;
#else
    return step(COVERAGE_HIT, res.x) * step(res.y, p_a - bias) * step(a_light + bias, res.y);
#endif
}

// The depth-corrected test of step 6 once the samples' fetches at the light ray's (s, t) are
// known (g0, one per corner c): the nearest surface any of them sees after the light is the
// candidate occluder Q; every sample is re-aimed at Q on the light ray. Returns the occluded
// fraction of P (at slab depth p_a); with want_diffuse also the paper's diffuse field.
float occlusion_at(SlabRecord sr, SlabRay r, Corner c[4], vec4 g0[4], int n_uv, int n_st,
                   float p_a, float bias, float texel, bool want_diffuse, out float diffuse) {
    diffuse = 0.0;
    float a_light = r.o.x;
    float cand = first_after(g0, a_light);
    if (cand > 1e29) return 0.0;    // nothing along this line
    // The nearest surface any sample sees lies at P or beyond: lit, no need to re-aim
    // (the paper's diffuse field still needs the re-aimed lookup).
    if (!want_diffuse && cand >= p_a - bias) return 0.0;
    float tol = 3.0 * texel + bias;
    vec2 st[4];
    vec4 g[4];
    vec3 res;
    // One fixed-point step (see reaim) when the samples re-aimed at Q disagree: a second pass
    // (PASSES, lf_fields.glsl).
    for (int pass = 0; pass < PASSES(2); ++pass) {
        res = reaim(sr, r, c, n_uv, n_st, cand, tol, st, g);
        if (res.x >= COVERAGE_HIT || pass == 1) break;
        cand = res.z;
    }
    if (want_diffuse && res.x > 1e-3 && abs(res.y - p_a) < tol) {
        // The diffuse field holds the response of the first surface on the light ray: it is
        // P's only when that surface is P (otherwise P is in its own shadow: no diffuse).
        float dsum = 0.0;
        for (int i = 0; i < 4; ++i) {
            float agree = c[i].w * g[i].x * step(abs(g[i].y - cand), tol);
            if (agree > 0.0) dsum += agree * lf_ambient(sr, c[i].iuv, st[i], r, n_st).a / g[i].x;
        }
        diffuse = dsum / res.x;
    }
    return occluded_fraction(c, g, res, p_a, bias, a_light);
}
#endif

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
    int n_uv = ob.slab_rec45.z, n_st = lf_slab_st(ob, sr);
    vec3 pl = slab_local(k, p_obj, ob.center_scale.xyz);
    float a_light = r.o.x;
    float texel = lf_texel(r, n_st);
    // Slope-scaled bias: bilinear depth over a surface tilted by theta to the ray errs by
    // about texel * tan(theta); other objects' surfaces only need the texel term.
    float bias = u_bias_scale * texel * (self_object ? (1.0 + min(tan_theta, 8.0)) : 1.0);
    Corner c[4];
    lf_corners(r.slope, n_uv, c);
    float occluded = 0.0;
#if DEPTH_CORRECTION
    // Depth-corrected: the nearest surface that any camera-plane sample sees at the light
    // ray's (s, t) is the candidate occluder Q; re-aim every sample at Q on the light ray.
    if (!self_object && lf_union(sr, r.st, r, n_uv, n_st) <= 0.0) return 1.0;
#if SOFT_SHADOWS
    if (self_object && !want_diffuse) {
        // Self shadow: every camera-plane sample re-aimed at P itself; its ray passes through
        // P, so its first surface is P when nothing of the object lies in front of it.
        vec2 st_p[4];
        vec4 g_p[4];
        vec3 res = reaim(sr, r, c, n_uv, n_st, pl.x, 0.0, st_p, g_p);
        return 1.0 - occluded_fraction(c, g_p, res, pl.x, bias, a_light);
    }
#endif
    vec4 g0[4];
    lf_geometry_at_st(sr, r, c, n_st, g0);
    return 1.0 - occlusion_at(sr, r, c, g0, n_uv, n_st, pl.x, bias, texel, want_diffuse, diffuse);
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
    float dm = 2.0 / float(n_uv - 1);
    // Plain interpolation across camera-plane samples errs by about (slope step) x distance
    // from the focal plane: the paper's single comparison needs that in its bias too.
    float b = bias + 0.5 * dm * abs(pl.x) * min(tan_theta, 8.0) * u_bias_scale;
    // The diffuse field is P's only when the first surface on the light ray is P.
    if (want_diffuse && a_hit > pl.x - b - 3.0 * texel) diffuse = dsum / cov;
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
