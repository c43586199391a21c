#version 330 core
// Per map texel, of the caster nearest the light (the depth test keeps it): its distance to
// the light across the tile's depth range, and its mesh share (which pixels take its shadow
// from its mesh: lf_dither.glsl). Two-sided: back faces cast as front faces do.

in vec3 v_world;
flat in vec3 v_light;
flat in vec2 v_range;
flat in float v_share;
layout(location = 0) out vec4 map_out;

void main() {
    float dist = (length(v_world - v_light) - v_range.x) / (v_range.y - v_range.x);
    map_out = vec4(clamp(dist, 0.0, 1.0), v_share, 0.0, 0.0);
}
