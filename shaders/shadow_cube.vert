#version 330 core
// Shadow pass of the raster baseline: one face of a light's cube (or its spot frustum) per draw,
// into its tile of the shadow atlas (viewport set by the caller). Depth only: the hardware
// depth test keeps the surface nearest to the light, with early-z, and the lookup in
// shadow_lookup.glsl turns the stored depth back into distance along the face axis.

uniform mat4 u_model;           // object -> world
uniform mat4 u_face_view_proj;  // world -> clip of this face (90 degree frustum for cube faces)

in vec3 in_position;

void main() {
    gl_Position = u_face_view_proj * (u_model * vec4(in_position, 1.0));
}
