#version 330 core
// Clears tiles of the lights' shadow maps of the fields (render/lf_field_shadows.py) that a
// frame draws again: a quad per tile (u_tiles: tile index, DRAW_WIDTH texels a row) on the far
// plane, drawn with the depth test off and the depth written, so one draw clears any set of
// tiles.
#include "draw_rows.glsl"

uniform sampler2D u_tiles;
uniform int u_cols;          // tiles per row of the atlas
uniform float u_face;        // texels per tile side
uniform vec2 u_atlas_size;

void main() {
    int i = gl_VertexID / 6;
    int c = gl_VertexID - 6 * i;
    int t = int(draw_row(u_tiles, i).x + 0.5);
    // two triangles: corners (0,0) (1,0) (1,1) and (0,0) (1,1) (0,1)
    vec2 corner = vec2(c == 1 || c == 2 || c == 4 ? 1.0 : 0.0, c == 2 || c == 4 || c == 5 ? 1.0 : 0.0);
    vec2 texel = (vec2(float(t % u_cols), float(t / u_cols)) + corner) * u_face;
    gl_Position = vec4(texel / u_atlas_size * 2.0 - 1.0, 1.0, 1.0);
}
