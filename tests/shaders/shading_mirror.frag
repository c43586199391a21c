#version 330 core
// Test harness for shaders/shading.glsl: pixel (x, y) evaluates the section 2 light terms for
// the angle alpha = (x + 0.5) / W * u_max_angle between the spot axis and -omega, and for the
// distance d = (y + 0.5) / H * u_max_dist (tests/render/test_raster.py mirrors it with NumPy).
#include "shading.glsl"

uniform float u_max_angle;   // radians
uniform float u_max_dist;
uniform float u_cos_inner;
uniform float u_cos_outer;
uniform float u_range;

in vec2 v_uv;
out vec4 out_color;

void main() {
    float alpha = v_uv.x * u_max_angle;
    float d = v_uv.y * u_max_dist;
    vec3 axis = vec3(0.0, -1.0, 0.0);
    // -omega makes angle alpha with the axis, in the xy plane.
    vec3 omega = -vec3(sin(alpha), -cos(alpha), 0.0);
    PunctualLight light;
    light.position = omega * d;  // the light seen from the origin along omega at distance d
    light.radiance = vec3(1.0);
    light.is_spot = true;
    light.direction = axis;
    light.cos_inner = u_cos_inner;
    light.cos_outer = u_cos_outer;
    light.range = u_range;
    vec3 w;
    float dist;
    float geo = light_geometry(light, vec3(0.0), vec3(0.0, 1.0, 0.0), w, dist);
    out_color = vec4(spot_factor(axis, omega, u_cos_inner, u_cos_outer), range_window(d, u_range),
                     geo, dist);
}
