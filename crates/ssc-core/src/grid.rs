//! Voxel grids: shape, voxel size, origin and the axis conventions of each dataset.
//!
//! A [`VoxelGrid`] describes how a C-order label array (last axis fastest) sits in the world:
//! `dims` are the array's dimensions in **storage order**, `axes` says which world axis each storage axis runs
//! along, `origin_m` is the world position of the *corner* of voxel `[0, 0, 0]`, and every voxel is a cube of
//! `voxel_size_m`. Voxel centres carry the +0.5 offset (MonoScene's vox2pix convention).
//!
//! # Conventions (docs/data-formats.md §1a, §1b)
//! * **NYUv2** ([`AxisOrder::XZY`]): the target arrays `(60, 36, 60)` at 0.08 m (and `(240, 144, 240)` at
//!   0.02 m, `(15, 9, 15)` at 0.32 m) are indexed `[a][b][c]` = **[world X, world Z (height), world Y]**.
//!   The world frame is z-up with the floor near z = 0; `origin_m` comes from the scene's `.bin` file.
//! * **SemanticKITTI** ([`AxisOrder::XYZ`]): `(256, 256, 32)` at 0.2 m, indexed `[x][y][z]` = **[forward, left,
//!   up]** in the velodyne frame, origin `(0, −25.6, −2)` m.
//! * vox2pix ([`crate::camera`]) always enumerates voxels in world `(X, Y, Z)` order; use
//!   [`VoxelGrid::world_dims`] and [`VoxelGrid::storage_from_world`] to move between the two orders.
//!
//! ```
//! use ssc_core::grid::VoxelGrid;
//! let g = VoxelGrid::nyu_target([-1.5, 0.9, -0.05]);
//! assert_eq!(g.dims, [60, 36, 60]);
//! assert_eq!(g.world_dims(), [60, 60, 36]);
//! // storage [a, b, c] = [X, Z, Y]: voxel [1, 2, 3] is 1 step along X, 3 along Y, 2 up.
//! let c = g.voxel_center_m([1, 2, 3]);
//! assert!((c[0] - (-1.5 + 1.5 * 0.08)).abs() < 1e-6);
//! assert!((c[1] - (0.9 + 3.5 * 0.08)).abs() < 1e-6);
//! assert!((c[2] - (-0.05 + 2.5 * 0.08)).abs() < 1e-6);
//! assert_eq!(g.voxel_at(c), Some([1, 2, 3]));
//! ```

/// Which world axis each storage axis of a label array runs along.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AxisOrder {
    /// Storage `[a][b][c]` = world `[x][y][z]` (SemanticKITTI: forward, left, up).
    XYZ,
    /// Storage `[a][b][c]` = world `[x][z][y]` (NYUv2 SSCNet/MonoScene targets: X, height, Y).
    XZY,
}

impl AxisOrder {
    /// For each storage axis, the world axis (0 = X, 1 = Y, 2 = Z) it runs along.
    pub fn world_axis_of_storage(self) -> [usize; 3] {
        match self {
            AxisOrder::XYZ => [0, 1, 2],
            AxisOrder::XZY => [0, 2, 1],
        }
    }
}

/// NYU full-resolution grid dimensions in storage order [X, Z, Y] (SSCNet `.bin`, 0.02 m).
pub const NYU_FULL_DIMS: [usize; 3] = [240, 144, 240];
/// NYU full-resolution voxel size (SSCNet).
pub const NYU_FULL_VOXEL_SIZE_M: f32 = 0.02;
/// NYU SSC output downsampling factor (1:4 → 60×36×60 at 0.08 m, MonoScene `target_1_4`).
pub const NYU_TARGET_DOWNSCALE: usize = 4;
/// NYU relation-matrix downsampling factor (1:16 → 15×9×15, MonoScene `target_1_16`).
pub const NYU_CRP_DOWNSCALE: usize = 16;
/// SemanticKITTI grid dimensions [x, y, z] (semantic-kitti-api).
pub const KITTI_DIMS: [usize; 3] = [256, 256, 32];
/// SemanticKITTI voxel size.
pub const KITTI_VOXEL_SIZE_M: f32 = 0.2;
/// SemanticKITTI grid origin (corner of voxel 0) in the velodyne frame (MonoScene `vox_origin`).
pub const KITTI_ORIGIN_M: [f32; 3] = [0.0, -25.6, -2.0];

/// A regular voxel grid (see the module docs for the conventions).
///
/// Invariants: `dims` are all positive, `voxel_size_m > 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoxelGrid {
    /// Voxels per storage axis (the shape of the C-order label array).
    pub dims: [usize; 3],
    /// Edge length of one (cubic) voxel, in metres.
    pub voxel_size_m: f32,
    /// World position (m) of the corner of voxel `[0, 0, 0]`, in world `[x, y, z]` order.
    pub origin_m: [f32; 3],
    /// Which world axis each storage axis runs along.
    pub axes: AxisOrder,
}

impl VoxelGrid {
    /// A grid whose storage axes are the world axes in order ([`AxisOrder::XYZ`]).
    pub fn new(dims: [usize; 3], voxel_size_m: f32, origin_m: [f32; 3]) -> Self {
        Self {
            dims,
            voxel_size_m,
            origin_m,
            axes: AxisOrder::XYZ,
        }
    }

    /// NYU full-resolution label volume (240, 144, 240) at 0.02 m, [X, Z, Y].
    pub fn nyu_full(origin_m: [f32; 3]) -> Self {
        Self {
            dims: NYU_FULL_DIMS,
            voxel_size_m: NYU_FULL_VOXEL_SIZE_M,
            origin_m,
            axes: AxisOrder::XZY,
        }
    }

    /// NYU SSC target (60, 36, 60) at 0.08 m, [X, Z, Y].
    pub fn nyu_target(origin_m: [f32; 3]) -> Self {
        Self::nyu_full(origin_m).downsampled(NYU_TARGET_DOWNSCALE)
    }

    /// SemanticKITTI full grid (256, 256, 32) at 0.2 m, [x, y, z].
    pub fn semantic_kitti() -> Self {
        Self::new(KITTI_DIMS, KITTI_VOXEL_SIZE_M, KITTI_ORIGIN_M)
    }

    /// The grid coarsened by `factor` per axis (dims divided, rounding down; voxel size multiplied; same origin
    /// and axes). Check divisibility first where it matters ([`crate::downsample`] does).
    pub fn downsampled(&self, factor: usize) -> Self {
        Self {
            dims: self.dims.map(|d| d / factor),
            voxel_size_m: self.voxel_size_m * factor as f32,
            ..*self
        }
    }

    /// Number of voxels.
    pub fn num_voxels(&self) -> usize {
        self.dims.iter().product()
    }

    /// Dimensions in world `(X, Y, Z)` order (vox2pix enumeration order).
    pub fn world_dims(&self) -> [usize; 3] {
        let mut out = [0; 3];
        for (s, w) in self.axes.world_axis_of_storage().into_iter().enumerate() {
            out[w] = self.dims[s];
        }
        out
    }

    /// Metric size of the grid in world `(X, Y, Z)` order: `world_dims * voxel_size_m`.
    pub fn scene_size_m(&self) -> [f32; 3] {
        self.world_dims().map(|d| d as f32 * self.voxel_size_m)
    }

    /// Storage index of the voxel at world index `[i, j, k]` (along X, Y, Z).
    pub fn storage_from_world(&self, world_idx: [usize; 3]) -> [usize; 3] {
        self.axes.world_axis_of_storage().map(|w| world_idx[w])
    }

    /// World index `[i, j, k]` (along X, Y, Z) of storage index `idx`.
    pub fn world_from_storage(&self, idx: [usize; 3]) -> [usize; 3] {
        let mut out = [0; 3];
        for (s, w) in self.axes.world_axis_of_storage().into_iter().enumerate() {
            out[w] = idx[s];
        }
        out
    }

    /// C-order flat index of storage index `idx`: `(a·d1 + b)·d2 + c`. `idx` must be inside the grid.
    pub fn flat_index(&self, idx: [usize; 3]) -> usize {
        flat_index(self.dims, idx)
    }

    /// Inverse of [`Self::flat_index`].
    pub fn unflatten(&self, flat: usize) -> [usize; 3] {
        unflatten(self.dims, flat)
    }

    /// Centre of storage voxel `idx`, world metres: `origin_m + (world_idx + 0.5) · voxel_size_m`.
    pub fn voxel_center_m(&self, idx: [usize; 3]) -> [f32; 3] {
        let w = self.world_from_storage(idx);
        std::array::from_fn(|a| self.origin_m[a] + (w[a] as f32 + 0.5) * self.voxel_size_m)
    }

    /// The storage index of the voxel containing world point `p_m` (floor of `(p − origin) / size`), or `None`
    /// outside the grid.
    pub fn voxel_at(&self, p_m: [f32; 3]) -> Option<[usize; 3]> {
        let world_dims = self.world_dims();
        let mut w = [0usize; 3];
        for a in 0..3 {
            let q = ((p_m[a] - self.origin_m[a]) / self.voxel_size_m).floor();
            if !(q >= 0.0 && q < world_dims[a] as f32) {
                return None;
            }
            w[a] = q as usize;
        }
        Some(self.storage_from_world(w))
    }
}

/// C-order flat index of `idx` in an array of shape `dims` (last axis fastest).
pub fn flat_index(dims: [usize; 3], idx: [usize; 3]) -> usize {
    (idx[0] * dims[1] + idx[1]) * dims[2] + idx[2]
}

/// Inverse of [`flat_index`].
pub fn unflatten(dims: [usize; 3], flat: usize) -> [usize; 3] {
    [
        flat / (dims[1] * dims[2]),
        (flat / dims[2]) % dims[1],
        flat % dims[2],
    ]
}

/// Permutes a per-voxel array from vox2pix (world X, Y, Z) order into `grid`'s storage order.
///
/// # Shapes
/// `values`: `[grid.num_voxels()]` in world order → same length, storage order.
///
/// # Panics
/// If `values.len() != grid.num_voxels()` (a caller bug).
pub fn world_order_to_storage<T: Copy>(grid: &VoxelGrid, values: &[T]) -> Vec<T> {
    assert_eq!(
        values.len(),
        grid.num_voxels(),
        "per-voxel array does not match the grid {:?}",
        grid.dims
    );
    let world_dims = grid.world_dims();
    (0..grid.num_voxels())
        .map(|flat| {
            let world = grid.world_from_storage(grid.unflatten(flat));
            values[flat_index(world_dims, world)]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// NYU [X,Z,Y]: target voxel [a,b,c] is vox2pix entry a·2160 + c·36 + b (docs/data-formats.md §1a); 60·36 = 2160.
    #[test]
    fn nyu_world_order_permutation() {
        let g = VoxelGrid::nyu_target([0.0; 3]);
        let world: Vec<usize> = (0..g.num_voxels()).collect();
        let storage = world_order_to_storage(&g, &world);
        let (a, b, c) = (7, 5, 11);
        assert_eq!(storage[g.flat_index([a, b, c])], a * 2160 + c * 36 + b);
    }

    #[test]
    fn kitti_constants() {
        let g = VoxelGrid::semantic_kitti();
        assert_eq!(g.num_voxels(), 2_097_152);
        assert_eq!(g.world_dims(), [256, 256, 32]);
        let s = g.scene_size_m();
        assert!((s[0] - 51.2).abs() < 1e-4 && (s[2] - 6.4).abs() < 1e-5);
        // Sensor at z = 0 lies in z-index 10 (docs/data-formats.md §1b): (0 − (−2)) / 0.2 = 10.
        assert_eq!(g.voxel_at([0.1, 0.1, 0.01]), Some([0, 128, 10]));
        assert_eq!(g.voxel_at([-0.1, 0.0, 0.0]), None);
        assert_eq!(g.downsampled(8).dims, [32, 32, 4]);
    }

    proptest! {
        #[test]
        fn voxel_at_inverts_center(a in 0usize..60, b in 0usize..36, c in 0usize..60) {
            let g = VoxelGrid::nyu_target([-1.5459, 0.8907, -0.05]);
            prop_assert_eq!(g.voxel_at(g.voxel_center_m([a, b, c])), Some([a, b, c]));
            prop_assert_eq!(g.unflatten(g.flat_index([a, b, c])), [a, b, c]);
        }
    }
}
