// The instance textures of the instanced passes (render/lf_common.py DRAW_WIDTH): one RGBA32F
// texel per instance, DRAW_WIDTH texels a row.
const int DRAW_WIDTH = 4096;

vec4 draw_row(sampler2D rows, int i) {
    return texelFetch(rows, ivec2(i % DRAW_WIDTH, i / DRAW_WIDTH), 0);
}
