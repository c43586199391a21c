// The lights' shadow maps of the fields (render/lf_field_shadows.py): per mapped light a cube
// of six square tiles in one atlas, each texel the distance from the light to the nearest
// surface the fields hold along its ray, and that surface's object. Needs lf_scene.glsl and,
// for the test, lf_fetch.glsl.
//
// FieldMapBlock, per light: (first tile, texels per tile side, near, far); first tile < 0:
// the light has no map (its shadows come from the volumes of pass 2). Then per object, four a
// row, its volume share: the share of pixels (lf_dither.glsl) where its shadows come from
// pass 2's volumes rather than from the maps, for an object whose map texels span several
// pixels on screen (0: the maps alone). u_field_map_cols: tiles per row of the atlas. Tile
// first + f is cube face f (+x, -x, +y, -y, +z, -z).

#define FIELD_MAP_LIGHTS 64

layout(std140) uniform FieldMapBlock {
    vec4 field_map_of[FIELD_MAP_LIGHTS];
    vec4 field_map_volume_of[(MAX_OBJECTS + 3) / 4];
};
uniform int u_field_map_cols;

bool field_map_light(int l) {
    return field_map_of[l].x >= 0.0;
}

float field_map_volume(int j) {
    return field_map_volume_of[j >> 2][j & 3];
}

// Face f's forward axis and its (right, up): right x up = -forward, so the faces' images are
// not mirrored and the casters' front faces stay counter-clockwise in every tile.
void cube_face_axes(int f, out vec3 fwd, out vec3 right, out vec3 up) {
    int a = f >> 1;
    float s = (f & 1) == 0 ? 1.0 : -1.0;
    fwd = vec3(a == 0 ? s : 0.0, a == 1 ? s : 0.0, a == 2 ? s : 0.0);
    up = a == 1 ? vec3(0.0, 0.0, 1.0) : vec3(0.0, 1.0, 0.0);
    right = cross(fwd, up);
}

// The face a direction from the light falls on (the major axis).
int cube_face_of(vec3 d) {
    vec3 a = abs(d);
    return a.x >= a.y && a.x >= a.z ? (d.x >= 0.0 ? 0 : 1) : (a.y >= a.z ? (d.y >= 0.0 ? 2 : 3) : (d.z >= 0.0 ? 4 : 5));
}

// Clip coordinates of d (a point minus the light) in face f's 90-degree frustum with the
// light's (near, far): GL's perspective depth of the distance along the face's axis.
vec4 cube_face_clip(vec3 d, int f, float near, float far) {
    vec3 fwd, right, up;
    cube_face_axes(f, fwd, right, up);
    float w = dot(d, fwd);
    float z = (far + near) / (far - near) * w - 2.0 * far * near / (far - near);
    return vec4(dot(d, right), dot(d, up), z, w);
}

// Texel rect (x, y, side, side) of tile t of the atlas.
vec4 field_map_rect(int t, float side) {
    return vec4(float(t % u_field_map_cols) * side, float(t / u_field_map_cols) * side, side, side);
}

#ifndef FIELD_MAP_BLOCK_ONLY   // (the map's own vertex shader reads the block alone)
uniform sampler2D u_field_map;   // per texel: the nearest surface's distance to the light, its object

// The map holds the other objects alone (a texel of P's own object casts nothing), so P's own
// surface cannot shadow itself through it: a bias of a fraction of a texel covers the 16-bit
// distances' rounding, and P needs no offset along its normal.
const float FIELD_MAP_DEPTH_BIAS = 0.25;   // map texels of distance P gives up

// Visibility of P (world, of object obj) from light l through the other objects' fields, as
// the light's map holds them: percentage-closer over the four nearest map texels; a texel of
// obj itself casts nothing here (its own shadow is its field's, looked up in the lighting
// pass), nor does one whose object casts from its volume at this pixel's dither threshold thr.
float field_map_visibility(int l, vec3 p, int obj, float thr) {
    vec4 m = field_map_of[l];
    vec3 light = lights[l].position_type.xyz;
    vec3 d = p - light;
    float len_d = length(d);
    float texel = 2.0 * len_d / m.y;   // a map texel's width at P (at a face's centre)
    int f = cube_face_of(d);
    vec4 clip = cube_face_clip(d, f, m.z, m.w);
    if (clip.w <= 0.0) return 1.0;
    vec2 ndc = clamp(clip.xy / clip.w, -1.0, 1.0);
    vec4 rect = field_map_rect(int(m.x) + f, m.y);
    vec2 xy = rect.xy + (ndc * 0.5 + 0.5) * rect.zw - 0.5;
    ivec2 i0 = ivec2(floor(xy));
    vec2 fr = xy - vec2(i0);
    ivec2 lo = ivec2(rect.xy), hi = ivec2(rect.xy + rect.zw) - 1;
    float ref = len_d - FIELD_MAP_DEPTH_BIAS * texel;
    // four independent fetches
    vec2 m00 = LF_FETCH_SCREEN(u_field_map, clamp(i0, lo, hi), 0).xy;
    vec2 m10 = LF_FETCH_SCREEN(u_field_map, clamp(i0 + ivec2(1, 0), lo, hi), 0).xy;
    vec2 m01 = LF_FETCH_SCREEN(u_field_map, clamp(i0 + ivec2(0, 1), lo, hi), 0).xy;
    vec2 m11 = LF_FETCH_SCREEN(u_field_map, clamp(i0 + ivec2(1, 1), lo, hi), 0).xy;
    vec4 dist = vec4(m00.x, m10.x, m01.x, m11.x);
    ivec4 id = max(ivec4(vec4(m00.y, m10.y, m01.y, m11.y) + 0.5), ivec4(0));   // (cleared: -1, far)
    vec4 volume = vec4(field_map_volume(id.x), field_map_volume(id.y), field_map_volume(id.z), field_map_volume(id.w));
    vec4 hit = step(dist, vec4(ref)) * vec4(notEqual(id, ivec4(obj))) * step(volume, vec4(thr));
    vec4 w = vec4((1.0 - fr.x) * (1.0 - fr.y), fr.x * (1.0 - fr.y), (1.0 - fr.x) * fr.y, fr.x * fr.y);
    return 1.0 - dot(hit, w);
}
#endif
