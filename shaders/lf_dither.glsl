// Which pixels of an object switching between its field and its mesh (render/lf_meshes.py) the
// mesh draws: those whose 4x4 ordered-dither threshold lies below the mesh's share. The field
// draws exactly the others, so the two together cover the object once, and the share moves
// smoothly with the texel footprint instead of the whole object switching in one frame.
float lf_dither_threshold(vec2 frag) {
    ivec2 q = ivec2(frag) & 3;
    int m[16] = int[16](0, 8, 2, 10, 12, 4, 14, 6, 3, 11, 1, 9, 15, 7, 13, 5);
    return (float(m[q.y * 4 + q.x]) + 0.5) / 16.0;
}

bool lf_dither_mesh(vec2 frag, float mesh_share) {
    return lf_dither_threshold(frag) < mesh_share;
}
