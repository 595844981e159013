//! One module per subcommand: each has an `Args` (its flags, with `--help` text) and a `run`.

pub mod ablate;
pub mod bench;
pub mod bench_model;
pub mod bench_sparse;
pub mod convert;
pub mod corrupt;
pub mod demo;
pub mod eval;
pub mod infer;
pub mod robustness;
pub mod score;
pub mod stats;
pub mod synth;
pub mod train;

/// The device every subcommand computes on: Burn's Flex CPU backend (its threads and SIMD on). The one place
/// where a backend is chosen.
pub fn device() -> burn::prelude::Device {
    burn::prelude::Device::flex()
}
