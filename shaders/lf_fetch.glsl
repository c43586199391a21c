// Every texture fetch of the light-field fragment shaders goes through one of these macros,
// one per kind of fetch (tests/gl/test_shaders.py fails on a fetch that does not):
//   LF_FETCH_GEOMETRY(s, c, lod)  textureLod of the geometry array: the atlas (its union tiles
//                                 too) or, with VQ fields, the geometry codebook
//   LF_FETCH_AMBIENT(s, c, lod)   textureLod of the ambient array: atlas or ambient codebook
//   LF_FETCH_SCREEN(s, p, lod)    texelFetch of a target: G-buffer, visibility, mesh shadow map
//   LF_FETCH_VQ_INDEX(s, p, lod)  texelFetch of the VQ block words
//   LF_FETCH_VQ_UNION(s, c, lod)  textureLod of the VQ union tiles
//   LF_COUNT_INVOCATION()         the first statement of each light-field fragment main
// By default each is exactly the plain call (LF_COUNT_INVOCATION nothing). With
// BENCH_COUNT_FETCHES set (bench/fetch_limit.py FetchCounter, in programs compiled at
// #version 430 core), bench_count.glsl defines them to add each fetch to a counter of its
// pixel, pass and kind first. A pass's main file defines LF_PASS_INDEX (0 G-buffer,
// 1 occlusion, 2 lighting) and LF_EARLY_FRAGMENT_TESTS (whether its depth and stencil tests
// may run before the shader: not where it writes gl_FragDepth) before it includes this file.

#ifndef BENCH_COUNT_FETCHES
#define BENCH_COUNT_FETCHES 0
#endif

#if BENCH_COUNT_FETCHES
#include "bench_count.glsl"
#else
#define LF_FETCH_GEOMETRY(s, c, lod) textureLod(s, c, lod)
#define LF_FETCH_AMBIENT(s, c, lod) textureLod(s, c, lod)
#define LF_FETCH_SCREEN(s, p, lod) texelFetch(s, p, lod)
#define LF_FETCH_VQ_INDEX(s, p, lod) texelFetch(s, p, lod)
#define LF_FETCH_VQ_UNION(s, c, lod) textureLod(s, c, lod)
#define LF_COUNT_INVOCATION()
#endif
