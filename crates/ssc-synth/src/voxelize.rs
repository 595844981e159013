//! Conservative voxelization of primitives into a label grid indexed `[x][y][z]` in the scene's world frame.
//!
//! A voxel takes a primitive's label when its centre lies inside the primitive grown by half a voxel
//! ([`Shape::contains_grown`]), so every surface point falls in a voxel of its primitive or of a primitive painted
//! later; this matches the real data, where a voxel is occupied when any scanned point falls in it.

use glam::Vec3;
use rayon::prelude::*;

use super::geometry::Shape;

/// A regular grid in the world frame: `dims` voxels along world x, y, z from the corner `origin_m`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldGrid {
    /// World coordinates of the corner of voxel (0, 0, 0).
    pub origin_m: Vec3,
    /// Voxel edge in metres.
    pub voxel_size_m: f32,
    /// Voxels along world x, y, z.
    pub dims: [usize; 3],
}

impl WorldGrid {
    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// Whether the grid has no voxels.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Flat index of `[i, j, k]` in the `[x][y][z]` C-order buffer.
    pub fn flat(&self, i: usize, j: usize, k: usize) -> usize {
        (i * self.dims[1] + j) * self.dims[2] + k
    }

    /// Centre of voxel `[i, j, k]`: `origin + (idx + 0.5)·size`.
    pub fn center_m(&self, i: usize, j: usize, k: usize) -> Vec3 {
        self.origin_m + (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * self.voxel_size_m
    }

    /// The voxel holding `p` (floor of `(p - origin)/size`), or `None` outside the grid.
    pub fn voxel_of(&self, p: Vec3) -> Option<[usize; 3]> {
        let q = ((p - self.origin_m) / self.voxel_size_m).floor();
        let idx = [q.x, q.y, q.z];
        let mut out = [0usize; 3];
        for a in 0..3 {
            if !(idx[a] >= 0.0 && (idx[a] as usize) < self.dims[a]) {
                return None;
            }
            out[a] = idx[a] as usize;
        }
        Some(out)
    }
}

/// One painting step: voxels whose centre is inside `shape` grown by `margin_m` take `label`.
#[derive(Clone, Copy, Debug)]
pub struct Paint {
    /// The region.
    pub shape: Shape,
    /// The label written.
    pub label: u16,
    /// Growth in metres (half a voxel for solids, 0 to carve an interior exactly).
    pub margin_m: f32,
}

/// Paints `steps` in order into a grid filled with `fill`; later steps overwrite earlier ones.
/// Returns the `[x][y][z]` C-order labels. Parallel over x slabs, so the result is thread-count independent.
pub fn voxelize(grid: &WorldGrid, fill: u16, steps: &[Paint]) -> Vec<u16> {
    let [nx, ny, nz] = grid.dims;
    let mut labels = vec![fill; grid.len()];
    let ranges: Vec<([usize; 3], [usize; 3])> = steps
        .iter()
        .map(|s| {
            let b = s.shape.aabb();
            let lo = ((b.min - s.margin_m - grid.origin_m) / grid.voxel_size_m - 0.5).ceil();
            let hi = ((b.max + s.margin_m - grid.origin_m) / grid.voxel_size_m - 0.5).floor();
            let clamp_lo = |v: f32| v.max(0.0) as usize;
            let clamp_hi = |v: f32, n: usize| if v < 0.0 { 0 } else { (v as usize + 1).min(n) };
            (
                [clamp_lo(lo.x), clamp_lo(lo.y), clamp_lo(lo.z)],
                [clamp_hi(hi.x, nx), clamp_hi(hi.y, ny), clamp_hi(hi.z, nz)],
            )
        })
        .collect();
    labels
        .par_chunks_mut(ny * nz)
        .enumerate()
        .for_each(|(i, slab)| {
            for (step, (lo, hi)) in steps.iter().zip(&ranges) {
                if i < lo[0] || i >= hi[0] {
                    continue;
                }
                for j in lo[1]..hi[1] {
                    for k in lo[2]..hi[2] {
                        if step
                            .shape
                            .contains_grown(grid.center_m(i, j, k), step.margin_m)
                        {
                            slab[j * nz + k] = step.label;
                        }
                    }
                }
            }
        });
    labels
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A box spanning [0.2, 0.8] m on a 1 m grid of 0.1 m voxels (centres 0.05, 0.15, ...) holds the centres
    /// 0.25..0.75: 6 per axis, 216 voxels. Grown by 0.06 m it spans [0.14, 0.86] and adds 0.15 and 0.85: 8 per
    /// axis, 512 voxels.
    #[test]
    fn box_voxel_counts() {
        let grid = WorldGrid {
            origin_m: Vec3::ZERO,
            voxel_size_m: 0.1,
            dims: [10, 10, 10],
        };
        let shape = Shape::Box {
            center_m: Vec3::splat(0.5),
            half_m: Vec3::splat(0.3),
            yaw_rad: 0.0,
        };
        let count = |m: f32| {
            voxelize(
                &grid,
                0,
                &[Paint {
                    shape,
                    label: 7,
                    margin_m: m,
                }],
            )
            .iter()
            .filter(|&&l| l == 7)
            .count()
        };
        assert_eq!(count(0.0), 216);
        assert_eq!(count(0.06), 512);
    }

    /// `voxel_of` inverts `center_m` and rejects points outside.
    #[test]
    fn voxel_of_center() {
        let grid = WorldGrid {
            origin_m: Vec3::new(-1.0, 2.0, -0.05),
            voxel_size_m: 0.08,
            dims: [60, 60, 36],
        };
        assert_eq!(grid.voxel_of(grid.center_m(3, 59, 35)), Some([3, 59, 35]));
        assert_eq!(grid.voxel_of(Vec3::new(-1.01, 2.5, 0.0)), None);
    }
}
