//! Shared test fixtures: seeded random active sets and feature matrices.

use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::active_set::{ActiveSet, IndexKind};

/// A random set where each cell is active with probability `occupancy`, in raster order.
pub(crate) fn random_set(
    seed: u64,
    batch_size: usize,
    grid: [usize; 3],
    occupancy: f64,
    kind: IndexKind,
) -> Arc<ActiveSet> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let cells = batch_size * grid.iter().product::<usize>();
    let mask: Vec<bool> = (0..cells).map(|_| rng.random_bool(occupancy)).collect();
    let set = ActiveSet::from_mask(&mask, batch_size, grid).unwrap();
    Arc::new(ActiveSet::with_index(batch_size, grid, set.coords().to_vec(), kind).unwrap())
}

/// `n` values uniform in `[-1, 1)`.
pub(crate) fn random_values(seed: u64, n: usize) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

/// Largest absolute difference.
pub(crate) fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "lengths differ");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// `f()` run on a rayon pool of `threads` threads (the kernels' determinism tests).
pub(crate) fn on_threads<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a rayon pool")
        .install(f)
}
