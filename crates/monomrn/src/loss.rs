//! Losses: weighted CE, MonoScene's scene-class affinity (sem_scal, geo_scal), the frustum proportion loss,
//! and MonoMRN's sequence losses over the recurrent steps (MonoMRN arXiv:2507.17661, Sec. 3.4).
//!
//! Every formula follows docs/data-formats.md §1c (MonoScene `ssc_loss.py`, `MonoScene.step`, commit f52bbb18) and is
//! checked against the reference vectors `fixtures/reference/loss_*.json` and `kitti_frustum_loss.json`.
//!
//! Labels are prepared once per batch on the host ([`SscTarget`]): the checked labels and the per-class voxel
//! counts. The CE and the scene-class affinity losses are functions of three per-class sums of each prediction
//! ([`ClassSums`]), which a fused op computes on the evaluation grid from the model-grid logits. The counts
//! are constants of the loss (they carry no gradient), so the guards of the reference code ("only classes
//! present in the batch") are decided on the host.

mod affinity;
mod ce;
mod class_sums;
mod depth;
mod frustum;
mod sequence;
mod target;
#[cfg(test)]
mod testutil;

pub use affinity::{geo_scal_from_sums, geo_scal_loss, sem_scal_from_sums, sem_scal_loss};
pub use ce::{ce_from_sums, ce_ssc_loss};
pub use class_sums::ClassSums;
pub use depth::{SILOG_ALPHA, SILOG_LAMBDA, depth_loss, predicted_depth_loss};
pub use frustum::{FrustumSample, FrustumTarget, frustum_proportion_loss};
pub use sequence::{
    MaskTarget, SequenceLossConfig, SequenceLosses, mask_wbce_loss, monomrn_loss, sequence_ce_loss,
    sequence_mask_loss, step_weights,
};
pub use target::{GridOccupancy, IGNORE_LABEL, SscTarget};

/// Errors of preparing loss targets from label grids.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LossError {
    /// The label buffer does not hold `batch * X * Y * Z` values.
    #[error("label buffer has {actual} voxels, expected {expected} for dims {dims:?}")]
    LabelCount {
        /// Expected voxel count.
        expected: usize,
        /// Voxels given.
        actual: usize,
        /// `[batch, X, Y, Z]`.
        dims: [usize; 4],
    },
    /// A label is neither a class id `< num_classes` nor the ignore label 255.
    #[error(
        "label {label} at voxel {voxel} is not a class id below {num_classes} nor the ignore label 255"
    )]
    LabelOutOfRange {
        /// The bad label.
        label: u8,
        /// Flat index of the voxel in the batch.
        voxel: usize,
        /// Number of classes.
        num_classes: usize,
    },
    /// The class-weight vector has the wrong length.
    #[error("{actual} class weights given for {expected} classes")]
    WeightCount {
        /// Number of classes.
        expected: usize,
        /// Weights given.
        actual: usize,
    },
    /// A per-voxel geometry array (projected pixels, depths) does not match the grid.
    #[error("{what} has {actual} entries, expected {expected}")]
    GeometryLength {
        /// Which array.
        what: &'static str,
        /// Entries expected.
        expected: usize,
        /// Entries found.
        actual: usize,
    },
}

/// `BCE(x, 1) = -max(ln x, -100)`: torch's `binary_cross_entropy` against a target of 1, which clamps the log
/// at -100 (docs/data-formats.md §1c, "BCE1").
///
/// # Shapes
/// any shape, element-wise.
pub(crate) fn bce_against_one<const D: usize>(
    x: burn::prelude::Tensor<D>,
) -> burn::prelude::Tensor<D> {
    // Clamping x first keeps the backward pass finite at x = 0 (torch clamps its BCE gradient the same way);
    // below f32::MIN_POSITIVE the value is -ln(MIN_POSITIVE) = 87.3 instead of torch's 100.
    x.clamp_min(f32::MIN_POSITIVE)
        .log()
        .clamp_min(TORCH_BCE_LOG_CLAMP)
        .neg()
}

/// torch's `binary_cross_entropy` clamps `log` at -100 (`aten/src/ATen/native/Loss.cpp`).
pub(crate) const TORCH_BCE_LOG_CLAMP: f32 = -100.0;
