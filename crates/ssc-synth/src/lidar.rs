//! Simulated LiDAR on the voxel grid: the `.bin` scan, `.occluded` and `.invalid` masks of SemanticKITTI.
//!
//! Rays are traversed voxel by voxel (Amanatides & Woo's DDA) through the label grid. A ray marks every voxel it
//! crosses as observed, up to and including the first occupied one. As in the real data (built from the scans
//! of a whole drive), a voxel is *invalid* when no viewpoint along the road observed it: under the ground,
//! inside solid objects, behind buildings. *Occluded* voxels are those the frame's own sensor did not observe,
//! and the `.bin` holds the voxels hit by one HDL-64E-like scan from it.

use glam::Vec3;
use rayon::prelude::*;

use super::render::PinholeCamera;
use super::voxelize::WorldGrid;

/// HDL-64E vertical field of view (deg, Velodyne datasheet: +2° to -24.8°) and beam count.
pub const HDL64_ELEVATION_DEG: (f32, f32) = (-24.8, 2.0);
/// HDL-64E beams.
pub const HDL64_BEAMS: usize = 64;
/// Horizontal steps per revolution of the simulated scan (0.1728° at 10 Hz, HDL-64E datasheet: ~2083).
pub const HDL64_AZIMUTHS: usize = 2083;
/// Vertical field of the accumulated observation rays (deg): scans from many poses see façades higher than
/// one scan does, so the upper limit is raised above the sensor's +2°.
const OBSERVE_ELEVATION_DEG: (f32, f32) = (-26.0, 10.0);
/// Beams and azimuth steps per observation viewpoint.
const OBSERVE_BEAMS: usize = 64;
const OBSERVE_AZIMUTHS: usize = 720;
/// Sensor positions along the drive (x in m, on the ego path y = 0, z = 0): past and future scans of a sequence.
pub const VIEWPOINTS_X_M: [f32; 6] = [-15.0, 0.0, 12.0, 25.0, 40.0, 60.0];

/// The three SemanticKITTI masks of one frame, `[x][y][z]` C-order like the labels.
#[derive(Clone, Debug)]
pub struct LidarMasks {
    /// Voxels holding a return of the single scan from the frame's sensor (`.bin`).
    pub scan: Vec<bool>,
    /// Voxels the frame's sensor did not observe (`.occluded`).
    pub occluded: Vec<bool>,
    /// Voxels no viewpoint observed (`.invalid`).
    pub invalid: Vec<bool>,
}

/// Walks the ray `o + t d` (`0 <= t <= t_limit`) through the grid; calls `visit(flat, occupied)` for each voxel
/// until (and including) the first occupied one.
fn traverse(
    grid: &WorldGrid,
    occupied: &[bool],
    o: Vec3,
    d: Vec3,
    t_limit: f32,
    mut visit: impl FnMut(usize, bool),
) {
    let s = grid.voxel_size_m;
    let dims = grid.dims.map(|n| n as f32);
    // Clip to the grid box in voxel units; t keeps the caller's parametrisation.
    let q = (o - grid.origin_m) / s;
    let d = d / s;
    let inv = d.recip();
    let t0 = (Vec3::ZERO - q) * inv;
    let t1 = (Vec3::from(dims) - q) * inv;
    let t_enter = t0.min(t1).max_element().max(0.0);
    let t_exit = t0.max(t1).min_element().min(t_limit);
    if t_enter >= t_exit {
        return;
    }
    let p = q + d * (t_enter + 1e-4);
    let mut idx = [0i64; 3];
    let mut step = [0i64; 3];
    let mut t_max = [f32::INFINITY; 3];
    let mut t_delta = [f32::INFINITY; 3];
    for a in 0..3 {
        idx[a] = (p[a].floor() as i64).clamp(0, grid.dims[a] as i64 - 1);
        if d[a] > 0.0 {
            step[a] = 1;
            t_max[a] = t_enter + ((idx[a] + 1) as f32 - p[a]) * inv[a];
            t_delta[a] = inv[a];
        } else if d[a] < 0.0 {
            step[a] = -1;
            t_max[a] = t_enter + (idx[a] as f32 - p[a]) * inv[a];
            t_delta[a] = -inv[a];
        }
    }
    loop {
        let flat = grid.flat(idx[0] as usize, idx[1] as usize, idx[2] as usize);
        let occ = occupied[flat];
        visit(flat, occ);
        if occ {
            return;
        }
        let a = if t_max[0] < t_max[1] && t_max[0] < t_max[2] {
            0
        } else if t_max[1] < t_max[2] {
            1
        } else {
            2
        };
        if t_max[a] > t_limit {
            return;
        }
        idx[a] += step[a];
        if idx[a] < 0 || idx[a] >= grid.dims[a] as i64 {
            return;
        }
        t_max[a] += t_delta[a];
    }
}

/// Unit ray directions of a spinning sensor: `beams` elevations evenly over `elev_deg`, `azimuths` steps.
fn ray_fan(elev_deg: (f32, f32), beams: usize, azimuths: usize) -> Vec<Vec3> {
    let mut dirs = Vec::with_capacity(beams * azimuths);
    for b in 0..beams {
        let e = (elev_deg.0 + (elev_deg.1 - elev_deg.0) * b as f32 / (beams - 1).max(1) as f32)
            .to_radians();
        for a in 0..azimuths {
            let az = std::f32::consts::TAU * a as f32 / azimuths as f32;
            dirs.push(Vec3::new(e.cos() * az.cos(), e.cos() * az.sin(), e.sin()));
        }
    }
    dirs
}

/// Marks the voxels observed from `origin` along `dirs` (parallel over rays; OR-merged, so order-free).
fn observe(
    grid: &WorldGrid,
    occupied: &[bool],
    origin: Vec3,
    dirs: &[Vec3],
    hits_only: bool,
) -> Vec<bool> {
    let words = grid.len().div_ceil(64);
    let merged = dirs
        .par_chunks(dirs.len().div_ceil(8).max(1))
        .map(|chunk| {
            let mut seen = vec![0u64; words];
            for &d in chunk {
                traverse(grid, occupied, origin, d, f32::INFINITY, |flat, occ| {
                    if occ || !hits_only {
                        seen[flat / 64] |= 1 << (flat % 64);
                    }
                });
            }
            seen
        })
        .reduce(
            || vec![0u64; words],
            |mut a, b| {
                a.iter_mut().zip(b).for_each(|(x, y)| *x |= y);
                a
            },
        );
    (0..grid.len())
        .map(|i| merged[i / 64] >> (i % 64) & 1 == 1)
        .collect()
}

/// Computes the scan, occluded and invalid masks for a grid whose occupied voxels are `occupied`.
pub fn lidar_masks(grid: &WorldGrid, occupied: &[bool]) -> LidarMasks {
    let scan_dirs = ray_fan(HDL64_ELEVATION_DEG, HDL64_BEAMS, HDL64_AZIMUTHS);
    let scan = observe(grid, occupied, Vec3::ZERO, &scan_dirs, true);
    let dirs = ray_fan(OBSERVE_ELEVATION_DEG, OBSERVE_BEAMS, OBSERVE_AZIMUTHS);
    let own = observe(grid, occupied, Vec3::ZERO, &dirs, false);
    let mut seen = own.clone();
    for &x in VIEWPOINTS_X_M.iter().filter(|&&x| x != 0.0) {
        let o = Vec3::new(x, 0.0, 0.0);
        // The drive only passes through free space: skip a viewpoint inside an object.
        if grid
            .voxel_of(o)
            .is_some_and(|[i, j, k]| occupied[grid.flat(i, j, k)])
        {
            continue;
        }
        let v = observe(grid, occupied, o, &dirs, false);
        seen.iter_mut().zip(v).for_each(|(s, v)| *s |= v);
    }
    LidarMasks {
        scan,
        occluded: own.iter().map(|&o| !o).collect(),
        invalid: seen.iter().map(|&s| !s).collect(),
    }
}

/// Pixel stride of the camera rays traversed for free space (every pixel marks its surface voxel); the image
/// is far denser than the voxels it sees, so a stride of 2 loses almost nothing and saves 3/4 of the work.
const FREE_SPACE_STRIDE: usize = 2;

/// Marks as observed (clears `invalid`) what the frame's camera sees: the voxel holding each depth pixel's
/// surface point and the free voxels on the way to it. The camera is a dense sensor at the frame's own pose, and
/// stands in for the many scans a real sequence accumulates around the car (a few simulated viewpoints leave
/// far ground voxels unobserved between their beams).
pub fn observe_from_camera(
    grid: &WorldGrid,
    occupied: &[bool],
    camera: &PinholeCamera,
    depth_m: &[f32],
    invalid: &mut [bool],
) {
    let w = camera.width as usize;
    let seen: Vec<usize> = depth_m
        .par_iter()
        .enumerate()
        .filter(|(_, d)| **d > 0.0)
        .fold(Vec::new, |mut out, (i, &d)| {
            let dir = camera.ray_dir((i % w) as f32, (i / w) as f32) * d;
            let (u, v) = (i % w, i / w);
            if u % FREE_SPACE_STRIDE == 0 && v % FREE_SPACE_STRIDE == 0 {
                traverse(grid, occupied, camera.position_m, dir, 1.0, |flat, _| {
                    out.push(flat)
                });
            }
            if let Some([a, b, c]) = grid.voxel_of(camera.position_m + dir) {
                out.push(grid.flat(a, b, c));
            }
            out
        })
        .reduce(Vec::new, |mut a, b| {
            a.extend(b);
            a
        });
    for flat in seen {
        invalid[flat] = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 10×3×3 grid of 0.2 m voxels from (-1, -0.3, -0.3): the origin lies in x index 5 (= (0 + 1)/0.2). With a
    /// wall at x index 8, a ray along +x visits x indices 5, 6, 7, 8 and stops at the wall.
    #[test]
    fn dda_stops_at_first_hit() {
        let grid = WorldGrid {
            origin_m: Vec3::new(-1.0, -0.3, -0.3),
            voxel_size_m: 0.2,
            dims: [10, 3, 3],
        };
        let mut occ = vec![false; grid.len()];
        occ[grid.flat(8, 1, 1)] = true;
        let mut visited = Vec::new();
        traverse(
            &grid,
            &occ,
            Vec3::ZERO,
            Vec3::X,
            f32::INFINITY,
            |flat, hit| visited.push((flat, hit)),
        );
        let xs: Vec<usize> = visited.iter().map(|&(f, _)| f / 9).collect();
        assert_eq!(xs, vec![5, 6, 7, 8]);
        assert!(visited.last().unwrap().1);
    }

    /// A closed box of occupied voxels: its interior is invalid, the outside observed.
    #[test]
    fn interior_of_solid_is_invalid() {
        let grid = WorldGrid {
            origin_m: Vec3::new(-3.0, -3.0, -1.0),
            voxel_size_m: 0.2,
            dims: [30, 30, 10],
        };
        let mut occ = vec![false; grid.len()];
        for i in 20..26 {
            for j in 12..18 {
                for k in 2..8 {
                    occ[grid.flat(i, j, k)] = true;
                }
            }
        }
        let masks = lidar_masks(&grid, &occ);
        assert!(masks.invalid[grid.flat(22, 15, 5)], "interior");
        assert!(!masks.invalid[grid.flat(20, 15, 5)], "front face");
        assert!(!masks.invalid[grid.flat(10, 15, 5)], "free space in front");
        assert!(
            masks.occluded[grid.flat(28, 15, 5)],
            "behind the box from the origin"
        );
    }
}
