#version 330 core
// Raster baseline, camera passes (ambient + one additive pass per light). Both passes compile
// this file unchanged and gl_Position is invariant, so the light passes' depth test (LEQUAL
// against the ambient pass's depth) sees bit-identical depths.

uniform mat4 u_model;      // object -> world (rotation, uniform scale, translation)
uniform mat4 u_view_proj;  // world -> clip of the camera

in vec3 in_position;
in vec3 in_normal;
in vec2 in_uv;
in vec3 in_color;

out vec3 v_world;
out vec3 v_normal;
out vec2 v_uv;
out vec3 v_color;

invariant gl_Position;

void main() {
    vec4 world = u_model * vec4(in_position, 1.0);
    v_world = world.xyz;
    // Uniform scale: the rotation part is its own inverse transpose up to a factor (normalised
    // per fragment).
    v_normal = mat3(u_model) * in_normal;
    v_uv = in_uv;
    v_color = in_color;
    gl_Position = u_view_proj * world;
}
