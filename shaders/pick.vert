#version 330 core
// ID pass of the viewer's picking (viewer/picking.py): every object's mesh and every light's
// marker sphere, through a pick matrix that maps a few pixels around the cursor to the whole
// (tiny) target.

uniform mat4 u_model;      // object -> world
uniform mat4 u_view_proj;  // world -> clip, pick matrix included

in vec3 in_position;

void main() {
    gl_Position = u_view_proj * (u_model * vec4(in_position, 1.0));
}
