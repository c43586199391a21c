#version 330 core
// Shows the viewer's linear float render targets on the window (viewer/app.py): the sRGB
// encode of docs/SCENE.md §2 (srgb_encode(clamp(C, 0, 1))), a split slider between two renders,
// and images that are already display-encoded (the FLIP heat map).

#include "common.glsl"

in vec2 v_uv;
out vec4 f_color;

uniform sampler2D u_a;       // left / only image, linear RGB (or encoded, see u_a_encoded)
uniform sampler2D u_b;       // right image of a split
uniform bool u_a_encoded;    // u_a already holds display values (heat map): no encode
uniform bool u_b_encoded;
uniform int u_split_px;      // split column in window pixels; < 0: no split

vec3 display(sampler2D tex, bool encoded, vec2 uv) {
    vec3 c = texture(tex, uv).rgb;
    return encoded ? c : srgb_encode(clamp(c, 0.0, 1.0));
}

void main() {
    vec2 uv = v_uv;  // [0, 1] across the viewport (fullscreen_triangle.vert)
    vec3 c;
    if (u_split_px >= 0 && int(gl_FragCoord.x) >= u_split_px) {
        c = display(u_b, u_b_encoded, uv);
    } else {
        c = display(u_a, u_a_encoded, uv);
    }
    if (u_split_px >= 0 && int(gl_FragCoord.x) == u_split_px) {
        c = vec3(1.0, 0.85, 0.2);  // the slider's line
    }
    f_color = vec4(c, 1.0);
}
