//! Pictures of voxel grids: bird's-eye and isometric PNG views, PLY export (placeholder; owned by the synth/render helper).
