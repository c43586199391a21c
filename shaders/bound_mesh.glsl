// The distinct fields' convex bounds as indexed meshes (render/lf_gbuffer.py BoundMeshes): the
// field row f's distinct vertex v at texels 2 (f u_volume_verts + v) and the next of u_volumes
// (corner, outward face normal; object space), VOLUME_WIDTH texels per row. The first indices
// of each mesh are its triangles (the G-buffer proxy), the rest the degenerate edge quads of
// its shadow volume.
uniform sampler2D u_volumes;
uniform int u_volume_verts;

vec3 bound_texel(int field, int vertex, int which) {
    int t = 2 * (field * u_volume_verts + vertex) + which;
    return texelFetch(u_volumes, ivec2(t % VOLUME_WIDTH, t / VOLUME_WIDTH), 0).xyz;
}

// The k-DOPs' shadow volumes by corner (render/lf_gbuffer.py BoundMeshes.corners): corner k of
// field f's volume at texels 2 (f u_corner_stride + k) and the next of u_volume_corners.
uniform sampler2D u_volume_corners;
uniform int u_corner_stride;

vec3 corner_texel(int field, int corner, int which) {
    int t = 2 * (field * u_corner_stride + corner) + which;
    return texelFetch(u_volume_corners, ivec2(t % VOLUME_WIDTH, t / VOLUME_WIDTH), 0).xyz;
}
