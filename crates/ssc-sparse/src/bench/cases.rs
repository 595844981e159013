//! The benchmark scenes of `monomrn bench sparse` and the criterion bench, built from a seed.
//!
//! They are built as the scenes of the spconv reference timings that the crate README compares against, so
//! the figures compare like with like: NYU-sized 60x36x60 grids (axis 1 is height) and
//! SemanticKITTI-sized 256x256x32 grids (axis 2 is height), random or surface-like occupancy.

use rand::seq::index::sample;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::active_set::ActiveSet;
use crate::error::SparseError;

/// NYUv2 SSC grid `[X, Z(height), Y]` at 0.08 m (docs/data-formats.md §1a).
pub const INDOOR_GRID: [usize; 3] = [60, 36, 60];
/// SemanticKITTI SSC grid `[x, y, z(up)]` at 0.2 m (docs/data-formats.md §1b).
pub const OUTDOOR_GRID: [usize; 3] = [256, 256, 32];

/// One benchmark scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Case {
    /// 20,000 voxels drawn uniformly from the indoor grid.
    IndoorRandom20k,
    /// Floor (two layers), ceiling, four walls, a partition wall and a table top: the first
    /// 20,000 in raster order.
    IndoorSurface20k,
    /// 100,000 voxels drawn uniformly from the outdoor grid.
    OutdoorRandom100k,
    /// Ground plane plus random 64 x 24 walls until 100,000 voxels, then a random subset.
    OutdoorSurface100k,
}

impl Case {
    /// All cases, in report order.
    pub const ALL: [Case; 4] = [
        Case::IndoorRandom20k,
        Case::IndoorSurface20k,
        Case::OutdoorRandom100k,
        Case::OutdoorSurface100k,
    ];

    /// The name used on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Case::IndoorRandom20k => "indoor-random-20k",
            Case::IndoorSurface20k => "indoor-surface-20k",
            Case::OutdoorRandom100k => "outdoor-random-100k",
            Case::OutdoorSurface100k => "outdoor-surface-100k",
        }
    }

    /// Parses [`Case::name`].
    pub fn from_name(name: &str) -> Option<Case> {
        Case::ALL.into_iter().find(|c| c.name() == name)
    }

    /// The grid `[X, Y, Z]`.
    pub fn grid(self) -> [usize; 3] {
        match self {
            Case::IndoorRandom20k | Case::IndoorSurface20k => INDOOR_GRID,
            Case::OutdoorRandom100k | Case::OutdoorSurface100k => OUTDOOR_GRID,
        }
    }

    /// Number of active voxels.
    pub fn active(self) -> usize {
        match self {
            Case::IndoorRandom20k | Case::IndoorSurface20k => 20_000,
            Case::OutdoorRandom100k | Case::OutdoorSurface100k => 100_000,
        }
    }

    /// The scene as a batch-1 active set, deterministic in `seed`.
    ///
    /// # Errors
    /// None in practice (the generators stay inside the grid); the type is the set's constructor's.
    pub fn build(self, seed: u64) -> Result<ActiveSet, SparseError> {
        let grid = self.grid();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mask = match self {
            Case::IndoorRandom20k | Case::OutdoorRandom100k => {
                random_mask(grid, self.active(), &mut rng)
            }
            Case::IndoorSurface20k => indoor_surface(self.active()),
            Case::OutdoorSurface100k => outdoor_surface(self.active(), &mut rng),
        };
        ActiveSet::from_mask(&mask, 1, grid)
    }
}

fn random_mask(grid: [usize; 3], n: usize, rng: &mut ChaCha8Rng) -> Vec<bool> {
    let cells = grid.iter().product();
    let mut mask = vec![false; cells];
    for i in sample(rng, cells, n.min(cells)) {
        mask[i] = true;
    }
    mask
}

fn indoor_surface(n: usize) -> Vec<bool> {
    let [gx, gy, gz] = INDOOR_GRID;
    let mut mask = vec![false; gx * gy * gz];
    let mut taken = 0;
    for x in 0..gx {
        for y in 0..gy {
            for z in 0..gz {
                let plane = y <= 1
                    || y == gy - 1
                    || x == 0
                    || x == gx - 1
                    || x == gx / 2
                    || z == 0
                    || z == gz - 1;
                let table = y == 12 && (8..26).contains(&x) && (8..40).contains(&z);
                if (plane || table) && taken < n {
                    mask[(x * gy + y) * gz + z] = true;
                    taken += 1;
                }
            }
        }
    }
    mask
}

fn outdoor_surface(n: usize, rng: &mut ChaCha8Rng) -> Vec<bool> {
    const WALL_LEN: usize = 64;
    const WALL_HEIGHT: usize = 24;
    let [gx, gy, gz] = OUTDOOR_GRID;
    let idx = |x: usize, y: usize, z: usize| (x * gy + y) * gz + z;
    let mut mask = vec![false; gx * gy * gz];
    for x in 0..gx {
        for y in 0..gy {
            mask[idx(x, y, 0)] = true;
        }
    }
    let mut count = gx * gy;
    while count < n {
        let along_y = rng.random_bool(0.5);
        let (fixed, start) = if along_y {
            (rng.random_range(0..gx), rng.random_range(0..gy - WALL_LEN))
        } else {
            (rng.random_range(0..gy), rng.random_range(0..gx - WALL_LEN))
        };
        for s in start..start + WALL_LEN {
            for z in 1..=WALL_HEIGHT {
                let cell = if along_y {
                    idx(fixed, s, z)
                } else {
                    idx(s, fixed, z)
                };
                if !mask[cell] {
                    mask[cell] = true;
                    count += 1;
                }
            }
        }
    }
    // Keep a random subset of exactly n (as the reference script does).
    let on: Vec<usize> = (0..mask.len()).filter(|&i| mask[i]).collect();
    let mut keep = vec![false; mask.len()];
    for j in sample(rng, on.len(), n) {
        keep[on[j]] = true;
    }
    keep
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cases_have_the_advertised_sizes() {
        for case in Case::ALL {
            let set = case.build(0).unwrap();
            assert_eq!(set.len(), case.active(), "{}", case.name());
            assert_eq!(Case::from_name(case.name()), Some(case));
        }
        assert_eq!(
            Case::IndoorRandom20k.build(3).unwrap().coords(),
            Case::IndoorRandom20k.build(3).unwrap().coords()
        );
    }
}
