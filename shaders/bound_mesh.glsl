// The objects' convex bounds as indexed meshes (render/lightfield.py `_volume_texture`):
// object j's distinct vertex v (gl_VertexID, an index of the draw's index buffer) at texels
// 2 (j u_volume_verts + v) and the next of u_volumes (corner, outward face normal; object
// space), VOLUME_WIDTH texels per row. The first indices of each object are its triangles (the
// G-buffer proxy), the rest the degenerate edge quads of its shadow volume.
uniform sampler2D u_volumes;
uniform int u_volume_verts;

vec3 bound_texel(int obj, int vertex, int which) {
    int t = 2 * (obj * u_volume_verts + vertex) + which;
    return texelFetch(u_volumes, ivec2(t % VOLUME_WIDTH, t / VOLUME_WIDTH), 0).xyz;
}
