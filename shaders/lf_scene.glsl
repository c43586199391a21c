// Scene records of the light-field renderer: objects, their slabs in the field atlas, and
// lights, in std140 uniform blocks (64 objects, 16 lights; all dynamic state, no re-bake).

struct ObjectRecord {
    mat4 world_to_obj;
    mat4 obj_to_world;
    vec4 center_scale;   // padded box centre (object space), world scale of the object
    vec4 half_extent;    // padded box half extents (object space), w unused
    ivec4 slab_rec03;    // index into slab records for slabs 0..3, -1 = not baked
    ivec4 slab_rec45;    // slabs 4, 5, then N_uv, N_st
};

struct SlabRecord {
    ivec4 place;         // atlas layer, texel x0, texel y0, unused
    ivec4 union_place;   // union tile layer, texel x0, texel y0, unused
};

struct LightRecord {
    vec4 position_type;   // world position, 0 = point, 1 = spot
    vec4 radiance_range;  // color * intensity, range (0 = unlimited)
    vec4 spot_dir_outer;  // unit spot direction, cos(outer cone)
    vec4 spot_inner;      // cos(inner cone), unused...
};

layout(std140) uniform ObjectBlock { ObjectRecord objects[MAX_OBJECTS]; };
layout(std140) uniform SlabBlock { SlabRecord slab_records[MAX_OBJECTS * 6]; };
layout(std140) uniform LightBlock { LightRecord lights[MAX_LIGHTS]; };

uniform int u_num_objects;

int slab_record(ObjectRecord o, int k) {
    return k < 4 ? o.slab_rec03[k] : o.slab_rec45[k - 4];
}
