// Fetch counters of the light-field passes (bench/fetch_limit.py FetchCounter), included by
// lf_fetch.glsl when BENCH_COUNT_FETCHES is set: a program for counting, never for images.
// Needs GLSL 4.30 (a shader storage buffer): FetchCounter compiles at #version 430 core.
//
// Every fetch macro adds 1 to the counter of its pixel, pass and kind, then fetches:
//   bench_counts[((y * BENCH_WIDTH + x) * BENCH_PASSES + LF_PASS_INDEX) * BENCH_KINDS + kind]
// kinds in the order of FETCH_KINDS: 0 geometry, 1 ambient, 2 screen, 3 invocations,
// 4 vq_index, 5 vq_union. Defines from FetchCounter: BENCH_WIDTH, BENCH_HEIGHT, BENCH_PASSES,
// BENCH_KINDS, BENCH_BINDING (the buffer's binding point); from the pass's main file:
// LF_PASS_INDEX, LF_EARLY_FRAGMENT_TESTS (see lf_fetch.glsl).

#if !defined(LF_PASS_INDEX) || !defined(LF_EARLY_FRAGMENT_TESTS)
#error bench_count.glsl: the pass main file defines LF_PASS_INDEX and LF_EARLY_FRAGMENT_TESTS before it includes lf_fetch.glsl
#endif

#if LF_EARLY_FRAGMENT_TESTS
// The depth and stencil tests (the receiver behind the volume's face; a surface at the pixel,
// of the draw's lighting class) cull before the shader runs, as they do for the plain shader:
// a storage write would otherwise make them run after it, and culled fragments would count.
layout(early_fragment_tests) in;
#endif

layout(std430, binding = BENCH_BINDING) buffer BenchCounts { uint bench_counts[]; };

void bench_count(int kind) {
    ivec2 p = ivec2(gl_FragCoord.xy);
    if (p.x < 0 || p.y < 0 || p.x >= BENCH_WIDTH || p.y >= BENCH_HEIGHT) return;
    atomicAdd(bench_counts[((p.y * BENCH_WIDTH + p.x) * BENCH_PASSES + LF_PASS_INDEX) * BENCH_KINDS + kind], 1u);
}

vec4 bench_fetch_geometry(sampler2DArray s, vec3 c, float lod) { bench_count(0); return textureLod(s, c, lod); }
vec4 bench_fetch_ambient(sampler2DArray s, vec3 c, float lod) { bench_count(1); return textureLod(s, c, lod); }
vec4 bench_fetch_screen(sampler2D s, ivec2 p, int lod) { bench_count(2); return texelFetch(s, p, lod); }
uvec4 bench_fetch_vq_index(usampler2DArray s, ivec3 p, int lod) { bench_count(4); return texelFetch(s, p, lod); }
vec4 bench_fetch_vq_union(sampler2DArray s, vec3 c, float lod) { bench_count(5); return textureLod(s, c, lod); }

#define LF_FETCH_GEOMETRY(s, c, lod) bench_fetch_geometry(s, c, lod)
#define LF_FETCH_AMBIENT(s, c, lod) bench_fetch_ambient(s, c, lod)
#define LF_FETCH_SCREEN(s, p, lod) bench_fetch_screen(s, p, lod)
#define LF_FETCH_VQ_INDEX(s, p, lod) bench_fetch_vq_index(s, p, lod)
#define LF_FETCH_VQ_UNION(s, c, lod) bench_fetch_vq_union(s, c, lod)
#define LF_COUNT_INVOCATION() bench_count(3)
