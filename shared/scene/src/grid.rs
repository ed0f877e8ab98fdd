//! The SemanticKITTI SSC voxel grid: 256 x 256 x 32 voxels of 0.2 m in the LiDAR frame
//! (x forward, y left, z up), extent [0, 51.2] x [-25.6, 25.6] x [-2, 4.4] m, stored in C order
//! (linear index `i * 8192 + j * 32 + k`, numpy `reshape(256, 256, 32)`, no transpose).

use crate::labels::{self, IGNORE};

/// Voxels along x (forward).
pub const NX: usize = 256;
/// Voxels along y (left).
pub const NY: usize = 256;
/// Voxels along z (up).
pub const NZ: usize = 32;
/// Voxels in the full-resolution grid.
pub const VOXELS: usize = NX * NY * NZ;
/// Edge of a full-resolution voxel in metres.
pub const VOXEL_SIZE: f64 = 0.2;
/// Lower corner of the grid in the LiDAR frame, metres.
pub const ORIGIN: [f64; 3] = [0.0, -25.6, -2.0];
/// Upper corner of the grid in the LiDAR frame, metres.
pub const EXTENT_MAX: [f64; 3] = [51.2, 25.6, 4.4];

/// The shape of a voxel grid and its voxel size (full resolution or downsampled).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct GridDims {
    /// Voxels along x.
    pub nx: usize,
    /// Voxels along y.
    pub ny: usize,
    /// Voxels along z.
    pub nz: usize,
}

impl GridDims {
    /// The full-resolution SemanticKITTI grid (256, 256, 32).
    pub const FULL: GridDims = GridDims {
        nx: NX,
        ny: NY,
        nz: NZ,
    };

    /// Number of voxels.
    pub const fn len(&self) -> usize {
        self.nx * self.ny * self.nz
    }

    /// Whether the grid has no voxel.
    pub const fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// C-order linear index of voxel (i, j, k).
    pub const fn index(&self, i: usize, j: usize, k: usize) -> usize {
        (i * self.ny + j) * self.nz + k
    }

    /// Inverse of [`GridDims::index`].
    pub const fn coords(&self, index: usize) -> (usize, usize, usize) {
        let k = index % self.nz;
        let j = (index / self.nz) % self.ny;
        let i = index / (self.nz * self.ny);
        (i, j, k)
    }

    /// The grid divided by `factor` along each axis, `None` unless `factor` divides every axis.
    pub fn downsampled(&self, factor: usize) -> Option<GridDims> {
        if factor == 0
            || !self.nx.is_multiple_of(factor)
            || !self.ny.is_multiple_of(factor)
            || !self.nz.is_multiple_of(factor)
        {
            return None;
        }
        Some(GridDims {
            nx: self.nx / factor,
            ny: self.ny / factor,
            nz: self.nz / factor,
        })
    }

    /// Voxel edge in metres of a grid covering the SemanticKITTI extent with these dims along x.
    pub fn voxel_size(&self) -> f64 {
        VOXEL_SIZE * (NX as f64 / self.nx as f64)
    }

    /// Centre of voxel (i, j, k) in the LiDAR frame, metres: `origin + (index + 0.5) * size`
    /// (for the full grid `(0.2 i + 0.1, -25.6 + 0.2 j + 0.1, -2 + 0.2 k + 0.1)`).
    pub fn voxel_centre(&self, i: usize, j: usize, k: usize) -> [f64; 3] {
        let s = self.voxel_size();
        [
            ORIGIN[0] + (i as f64 + 0.5) * s,
            ORIGIN[1] + (j as f64 + 0.5) * s,
            ORIGIN[2] + (k as f64 + 0.5) * s,
        ]
    }
}

impl std::fmt::Display for GridDims {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "({}, {}, {})", self.nx, self.ny, self.nz)
    }
}

/// Centre of full-resolution voxel (i, j, k) in metres, LiDAR frame.
pub fn voxel_centre(i: usize, j: usize, k: usize) -> [f64; 3] {
    GridDims::FULL.voxel_centre(i, j, k)
}

/// Linear C-order index of full-resolution voxel (i, j, k): `i * 8192 + j * 32 + k`.
pub const fn linear_index(i: usize, j: usize, k: usize) -> usize {
    GridDims::FULL.index(i, j, k)
}

/// A grid of SSC class indices (0..20) with [`IGNORE`] (255) for ignored voxels, C order.
///
/// The values are not checked on every write; [`LabelGrid::first_invalid`] finds a value outside
/// the class range, and every encoder checks before writing.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LabelGrid {
    dims: GridDims,
    data: Vec<u8>,
}

impl LabelGrid {
    /// A grid with every voxel set to `value`.
    pub fn filled(dims: GridDims, value: u8) -> Self {
        LabelGrid {
            dims,
            data: vec![value; dims.len()],
        }
    }

    /// An all-empty full-resolution grid.
    pub fn empty_full() -> Self {
        Self::filled(GridDims::FULL, labels::EMPTY)
    }

    /// Wraps C-order class values; `None` when the length is not `dims.len()`.
    pub fn from_vec(dims: GridDims, data: Vec<u8>) -> Option<Self> {
        (data.len() == dims.len()).then_some(LabelGrid { dims, data })
    }

    /// The grid's shape.
    pub fn dims(&self) -> GridDims {
        self.dims
    }

    /// The class values in C order.
    pub fn as_slice(&self) -> &[u8] {
        &self.data
    }

    /// The class values in C order, writable.
    pub fn as_mut_slice(&mut self) -> &mut [u8] {
        &mut self.data
    }

    /// Consumes the grid, returning its values.
    pub fn into_vec(self) -> Vec<u8> {
        self.data
    }

    /// Value of voxel (i, j, k); `None` outside the grid.
    pub fn get(&self, i: usize, j: usize, k: usize) -> Option<u8> {
        if i < self.dims.nx && j < self.dims.ny && k < self.dims.nz {
            Some(self.data[self.dims.index(i, j, k)])
        } else {
            None
        }
    }

    /// Sets voxel (i, j, k); returns false (and changes nothing) outside the grid.
    pub fn set(&mut self, i: usize, j: usize, k: usize, value: u8) -> bool {
        if i < self.dims.nx && j < self.dims.ny && k < self.dims.nz {
            let idx = self.dims.index(i, j, k);
            self.data[idx] = value;
            true
        } else {
            false
        }
    }

    /// First voxel (index, value) whose value is neither a class index nor [`IGNORE`].
    pub fn first_invalid(&self) -> Option<(usize, u8)> {
        self.data
            .iter()
            .position(|&v| !labels::is_class_value(v))
            .map(|idx| (idx, self.data[idx]))
    }

    /// Sets every voxel where `mask` is true to [`IGNORE`]; `None` when the dims differ.
    pub fn apply_ignore_mask(&mut self, mask: &VoxelMask) -> Option<()> {
        if mask.dims() != self.dims {
            return None;
        }
        for (v, &m) in self.data.iter_mut().zip(mask.as_slice()) {
            if m {
                *v = IGNORE;
            }
        }
        Some(())
    }

    /// Voxel count per class value (index 255 counts [`IGNORE`]).
    pub fn histogram(&self) -> [u64; 256] {
        let mut h = [0u64; 256];
        for &v in &self.data {
            h[v as usize] += 1;
        }
        h
    }
}

/// A boolean per voxel (`.bin` occupancy, `.invalid`, `.occluded`, FOV masks), C order.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct VoxelMask {
    dims: GridDims,
    data: Vec<bool>,
}

impl VoxelMask {
    /// A mask with every voxel set to `value`.
    pub fn filled(dims: GridDims, value: bool) -> Self {
        VoxelMask {
            dims,
            data: vec![value; dims.len()],
        }
    }

    /// Wraps C-order flags; `None` when the length is not `dims.len()`.
    pub fn from_vec(dims: GridDims, data: Vec<bool>) -> Option<Self> {
        (data.len() == dims.len()).then_some(VoxelMask { dims, data })
    }

    /// The mask's shape.
    pub fn dims(&self) -> GridDims {
        self.dims
    }

    /// The flags in C order.
    pub fn as_slice(&self) -> &[bool] {
        &self.data
    }

    /// The flags in C order, writable.
    pub fn as_mut_slice(&mut self) -> &mut [bool] {
        &mut self.data
    }

    /// Number of set voxels.
    pub fn count(&self) -> usize {
        self.data.iter().filter(|&&b| b).count()
    }
}
