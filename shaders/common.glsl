// Shared helpers for every lightslab shader: include it (it has no version line of its
// own), do not compile it alone.
// The NumPy mirrors are lightslab.image.imageio.srgb_encode / srgb_decode (tested against
// these at 1e-6 in tests/gl/test_gl.py).

// Guard for divisions and normalisations (lengths, d^2, w) that may reach zero.
const float LS_EPS = 1e-6;
const float LS_PI = 3.14159265358979;

// Exact sRGB OETF (IEC 61966-2-1), linear [0,1] -> encoded [0,1]. Not clamped: callers
// clamp (docs/SCENE.md §2 writes srgb_encode(clamp(C, 0, 1))).
float srgb_encode(float c) {
    return c <= 0.0031308 ? 12.92 * c : 1.055 * pow(max(c, 0.0031308), 1.0 / 2.4) - 0.055;
}

vec3 srgb_encode(vec3 c) {
    return vec3(srgb_encode(c.r), srgb_encode(c.g), srgb_encode(c.b));
}

// Inverse of srgb_encode: encoded [0,1] -> linear [0,1].
float srgb_decode(float c) {
    return c <= 0.04045 ? c / 12.92 : pow((max(c, 0.04045) + 0.055) / 1.055, 2.4);
}

vec3 srgb_decode(vec3 c) {
    return vec3(srgb_decode(c.r), srgb_decode(c.g), srgb_decode(c.b));
}
