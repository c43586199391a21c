// Scene records of the light-field renderer in std140 uniform blocks (render/lf_tables.py), each
// sized from the device's GL_MAX_UNIFORM_BLOCK_SIZE (MAX_OBJECTS, MAX_FIELDS, MAX_SLABS,
// MAX_LIGHTS): per object instance its matrices, tint and field; per distinct field (objects of
// one mesh share it) its box and slabs; the lights. All dynamic state, no re-bake.

struct ObjectRecord {
    mat4 world_to_obj;
    mat4 obj_to_world;
    vec4 center_scale;   // padded box centre (object space), w unused
    vec4 half_extent;    // padded box half extents (object space), w unused
    ivec4 slab_rec03;    // index into slab records for slabs 0..3, -1 = not baked
    ivec4 slab_rec45;    // slabs 4, 5, then N_uv, N_st (of slabs without their own)
};

struct SlabRecord {
    ivec4 place;         // atlas layer, texel x0, texel y0, N_st (lf_slab_st)
    ivec4 union_place;   // union tile layer, texel x0, texel y0, unused
};

struct LightRecord {
    vec4 position_type;   // world position, 0 = point, 1 = spot
    vec4 radiance_range;  // color * intensity, range (0 = unlimited)
    vec4 spot_dir_outer;  // unit spot direction, cos(outer cone)
    vec4 spot_inner;      // cos(inner cone), unused...
};

layout(std140) uniform InverseBlock { mat4 world_to_obj_of[MAX_OBJECTS]; };
layout(std140) uniform ModelBlock { mat4 obj_to_world_of[MAX_OBJECTS]; };
layout(std140) uniform InstanceBlock { vec4 instance_of[MAX_OBJECTS]; };   // tint, field index
layout(std140) uniform FieldBlock {
    vec4 field_center[MAX_FIELDS];
    vec4 field_half[MAX_FIELDS];
    ivec4 field_rec03[MAX_FIELDS];
    ivec4 field_rec45[MAX_FIELDS];
};
layout(std140) uniform SlabBlock { SlabRecord slab_records[MAX_SLABS]; };
layout(std140) uniform LightBlock { LightRecord lights[MAX_LIGHTS]; };
// Per object, the share of its pixels drawn as its mesh (render/lf_meshes.py), four a row.
layout(std140) uniform MeshBlock { vec4 mesh_share_of[(MAX_OBJECTS + 3) / 4]; };

uniform int u_num_objects;

// The row of FieldBlock (and of the bound meshes, bound_mesh.glsl) of object j.
int object_field(int j) {
    return int(instance_of[j].w);
}

vec3 object_tint(int j) {
    return instance_of[j].rgb;
}

// MeshBlock holds each object's share of pixels drawn as its mesh (render/lf_meshes.py),
// negated for an object that still casts its shadows from its field (render/lf_mesh_shadows.py).
float object_mesh_share(int j) {
    return abs(mesh_share_of[j >> 2][j & 3]);
}

// The share of pixels where object j casts its shadows from its mesh's shadow maps.
float object_mesh_cast(int j) {
    return max(mesh_share_of[j >> 2][j & 3], 0.0);
}

// The lights with a tile in the mesh casters' shadow maps (bit l of lights 0-31, 32-63).
uniform uvec2 u_mesh_lights;

bool mesh_light(int l) {
    uint bits = l < 32 ? u_mesh_lights.x : u_mesh_lights.y;
    return ((bits >> uint(l & 31)) & 1u) != 0u;
}

// Object j's record: its matrices and its field's box and slabs (what is not read is not
// loaded: the compiler drops unused members).
ObjectRecord object_record(int j) {
    int f = object_field(j);
    ObjectRecord o;
    o.world_to_obj = world_to_obj_of[j];
    o.obj_to_world = obj_to_world_of[j];
    o.center_scale = field_center[f];
    o.half_extent = field_half[f];
    o.slab_rec03 = field_rec03[f];
    o.slab_rec45 = field_rec45[f];
    return o;
}

int slab_record(ObjectRecord o, int k) {
    return k < 4 ? o.slab_rec03[k] : o.slab_rec45[k - 4];
}
