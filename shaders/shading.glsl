// docs/SCENE.md section 2 light terms, shared by the raster baseline and the light-field renderer:
//     C(p) = a * ambient
//          + sum over lights of V * S * R * a * light.color * light.intensity * max(0, n.w) / d^2
// (w: unit vector from p to the light, d: distance to it; V is the renderer's business).
// Self-contained (no includes, no uniforms): include it, do not compile it alone.
// The NumPy mirror is lightslab.render.truth.spot_factor / range_window.
#ifndef LIGHTSLAB_SHADING_GLSL
#define LIGHTSLAB_SHADING_GLSL

// S: glTF KHR_lights_punctual spot falloff, S = t^2 with
// t = clamp((cos alpha - cos outer) / (cos inner - cos outer), 0, 1). spot_direction: unit
// direction the spot points to; omega: unit vector surface -> light (so alpha is the angle
// between spot_direction and -omega). cos_inner >= cos_outer; equal cones give a hard edge
// (the same 1e-12 guard as the exact renderer).
float spot_factor(vec3 spot_direction, vec3 omega, float cos_inner, float cos_outer) {
    float cos_alpha = dot(spot_direction, -omega);
    float t = clamp((cos_alpha - cos_outer) / max(cos_inner - cos_outer, 1e-12), 0.0, 1.0);
    return t * t;
}

// R: range window, 1 when range is 0 (unlimited), else clamp(1 - (d / range)^4, 0, 1)^2.
float range_window(float d, float range) {
    if (range <= 0.0) {
        return 1.0;
    }
    float q = d / range;
    q *= q;
    float w = clamp(1.0 - q * q, 0.0, 1.0);
    return w * w;
}

// A punctual light as every renderer uploads it. radiance = color * intensity.
struct PunctualLight {
    vec3 position;
    vec3 radiance;
    bool is_spot;
    vec3 direction;   // spot only, unit
    float cos_inner;  // spot only, cos(inner_cone_deg)
    float cos_outer;  // spot only, cos(outer_cone_deg)
    float range;      // 0 = unlimited
};

// S * R * max(0, n.w) / d^2 (everything of section 2 but V, albedo and radiance) at world
// point p with unit shading normal n (already turned toward the viewer). Also returns omega (w)
// and d. A point at the light itself (d = 0) receives nothing, as in the exact renderer.
float light_geometry(PunctualLight light, vec3 p, vec3 n, out vec3 omega, out float d) {
    vec3 to_light = light.position - p;
    d = length(to_light);
    if (d <= 0.0) {
        omega = n;
        return 0.0;
    }
    omega = to_light / d;
    float s = light.is_spot ? spot_factor(light.direction, omega, light.cos_inner, light.cos_outer)
                            : 1.0;
    return s * range_window(d, light.range) * max(0.0, dot(n, omega)) / (d * d);
}

#endif
