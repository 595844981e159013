//! Timings of one benchmark scene: rulebook, forward and forward+backward of the submanifold
//! and regular convolutions (the fast Flex path, through the Burn modules), and Burn Flex's dense
//! `conv3d` on the zero-filled grid, plus the largest deviation between sparse and dense outputs.
//!
//! Runs on the current rayon pool: install a local `ThreadPool` around [`measure`] to choose the
//! thread count (the Flex backend's own parallel loops use the same pool).

use std::sync::Arc;
use std::time::Instant;

use burn::tensor::module::conv3d;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Distribution, Tensor};

use super::cases::Case;
use crate::conv3d::{SparseConv3d, SubmConv3d};
use crate::error::SparseError;
use crate::ops::ConvPath;
use crate::rulebook::{Rulebook, RulebookKind};
use crate::sparse_tensor::SparseTensor;

/// Standard deviation of the random weights, as in the spconv reference script (`* 0.05`).
const WEIGHT_STD: f64 = 0.05;
/// Kernel size of every benchmark (the MS-GRU's 3x3x3).
pub const KERNEL_SIZE: usize = 3;

/// What to measure.
#[derive(Debug, Clone)]
pub struct MeasureOptions {
    /// The device to compute on (Flex: the fast kernels; a GPU backend: the composed path).
    pub device: Device,
    /// Input and output channels (`cin = cout`).
    pub channels: usize,
    /// Timed repetitions of each sparse measurement (the minimum is reported), after one warm-up.
    pub reps: usize,
    /// Timed repetitions of the dense measurements (slow on the outdoor grid).
    pub dense_reps: usize,
    /// Whether to time the dense forward+backward (the slowest step of the suite).
    pub dense_backward: bool,
    /// Seed of the scene and the tensors.
    pub seed: u64,
}

/// Times of one convolution kind, in milliseconds.
#[derive(Debug, Clone, Copy)]
pub struct ConvTiming {
    /// Building the rulebook from the active set (uncached).
    pub rulebook_ms: f64,
    /// Forward pass with a ready rulebook.
    pub forward_ms: f64,
    /// Forward and backward pass (input, weight gradients) with a ready rulebook.
    pub backward_ms: f64,
    /// Sparse multiply-accumulates: pairs x cin x cout.
    pub macs: u64,
    /// Rows of the output (`|A|` or `|D(A)|`).
    pub output_sites: usize,
}

/// Times of Burn Flex's dense `conv3d` on the full grid, in milliseconds.
#[derive(Debug, Clone, Copy)]
pub struct DenseTiming {
    /// Forward.
    pub forward_ms: f64,
    /// Forward and backward, if measured.
    pub backward_ms: Option<f64>,
    /// Grid cells x 27 x cin x cout.
    pub macs: u64,
}

/// Everything measured on one scene.
#[derive(Debug, Clone, Copy)]
pub struct CaseReport {
    /// The scene.
    pub case: Case,
    /// Channels (`cin = cout`).
    pub channels: usize,
    /// Rayon threads of the pool the measurement ran in.
    pub threads: usize,
    /// Submanifold convolution on `A`.
    pub subm: ConvTiming,
    /// Regular convolution from `A` onto `D(A)`.
    pub regular: ConvTiming,
    /// Dense convolution of the same grid.
    pub dense: DenseTiming,
    /// Largest `|sparse - dense|` over both sparse outputs (dense sampled at the output sites).
    pub max_abs_err_vs_dense: f32,
}

/// Minimum wall time of `reps` runs after one warm-up, in ms. Each run waits for `device` to finish its
/// queued work (a GPU backend returns before the kernels ran).
fn time_ms<T>(device: &Device, reps: usize, mut f: impl FnMut() -> T) -> f64 {
    drop(f());
    wait(device);
    (0..reps.max(1))
        .map(|_| {
            let t0 = Instant::now();
            let out = f();
            wait(device);
            let dt = t0.elapsed().as_secs_f64() * 1e3;
            drop(out);
            dt
        })
        .fold(f64::INFINITY, f64::min)
}

/// Blocks until `device` has run everything queued on it, so that a timing covers the kernels and not only
/// their launch (shared by every benchmark that times a GPU backend).
///
/// # Panics
/// If the device reports an execution failure (a lost GPU); a benchmark has nothing to go on with.
pub fn wait(device: &Device) {
    if let Err(e) = device.sync() {
        panic!("the device failed while benchmarking: {e:?}");
    }
}

/// Measures `case`; see the module docs.
///
/// # Errors
/// Rulebook construction errors (none expected on the built-in scenes).
pub fn measure(case: Case, opts: &MeasureOptions) -> Result<CaseReport, SparseError> {
    let c = opts.channels;
    let set = Arc::new(case.build(opts.seed)?);
    let device = &opts.device;
    device.seed(opts.seed);
    let weight = Tensor::<5>::random(
        [c, c, KERNEL_SIZE, KERNEL_SIZE, KERNEL_SIZE],
        Distribution::Normal(0.0, WEIGHT_STD),
        device,
    );
    let features = Tensor::<2>::random([set.len(), c], Distribution::Normal(0.0, 1.0), device);
    let x = SparseTensor::new(set.clone(), features.clone())?;
    let x_ad = SparseTensor::new(set.clone(), features.clone().autodiff().require_grad())?;

    let subm = SubmConv3d::from_tensors(weight.clone(), None);
    let subm_ad = SubmConv3d::from_tensors(weight.clone().autodiff().require_grad(), None);
    let regular = SparseConv3d::from_tensors(weight.clone(), None);
    let regular_ad = SparseConv3d::from_tensors(weight.clone().autodiff().require_grad(), None);

    let mut timings = Vec::new();
    let mut outputs = Vec::new();
    for kind in [RulebookKind::Submanifold, RulebookKind::Regular] {
        let rulebook_ms = time_ms(device, opts.reps, || {
            Rulebook::build(&set, kind, KERNEL_SIZE)
        });
        let rb = Rulebook::build(&set, kind, KERNEL_SIZE)?;
        let forward = |x: &SparseTensor, ad: bool| match (kind, ad) {
            (RulebookKind::Submanifold, false) => subm.forward_with(x, &rb, ConvPath::Auto),
            (RulebookKind::Submanifold, true) => subm_ad.forward_with(x, &rb, ConvPath::Auto),
            (RulebookKind::Regular, false) => regular.forward_with(x, &rb, ConvPath::Auto),
            (RulebookKind::Regular, true) => regular_ad.forward_with(x, &rb, ConvPath::Auto),
        };
        let forward_ms = time_ms(device, opts.reps, || forward(&x, false));
        let backward_ms = time_ms(device, opts.reps, || {
            forward(&x_ad, true).into_features().sum().backward()
        });
        timings.push(ConvTiming {
            rulebook_ms,
            forward_ms,
            backward_ms,
            macs: rb.mac_count(c, c).sparse,
            output_sites: rb.output_len(),
        });
        outputs.push(forward(&x, false));
    }

    let options = || ConvOptions::new([1; 3], [KERNEL_SIZE / 2; 3], [1; 3], 1);
    let dense_x = x.to_dense();
    let dense_forward_ms = time_ms(device, opts.dense_reps, || {
        conv3d(dense_x.clone(), weight.clone(), None, options())
    });
    let dense_backward_ms = opts.dense_backward.then(|| {
        let xg = dense_x.clone().autodiff().require_grad();
        let wg = weight.clone().autodiff().require_grad();
        time_ms(device, opts.dense_reps, || {
            conv3d(xg.clone(), wg.clone(), None, options())
                .sum()
                .backward()
        })
    });
    let dense_y = conv3d(dense_x, weight, None, options());
    let mut max_err = 0f32;
    for out in &outputs {
        let want = SparseTensor::from_dense(dense_y.clone(), out.active().clone())?.into_features();
        let err = (out.features().clone() - want).abs().max().into_scalar();
        max_err = max_err.max(err);
    }
    let cells: u64 = set.grid().iter().map(|&g| g as u64).product();
    Ok(CaseReport {
        case,
        channels: c,
        threads: rayon::current_num_threads(),
        subm: timings[0],
        regular: timings[1],
        dense: DenseTiming {
            forward_ms: dense_forward_ms,
            backward_ms: dense_backward_ms,
            macs: cells * KERNEL_SIZE.pow(3) as u64 * (c * c) as u64,
        },
        max_abs_err_vs_dense: max_err,
    })
}
