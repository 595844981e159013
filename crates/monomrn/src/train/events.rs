//! What the training loop reports, through the caller's [`TrainEvents`] (the library never prints).
//! The CLI implements it with a progress bar.

use std::path::Path;

use ssc_core::metrics::MetricReport;

use crate::mask_report::MaskReport;

/// One optimizer step.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StepReport {
    /// Epoch (0-based).
    pub epoch: u64,
    /// Steps completed, this one included.
    pub step: u64,
    /// Batch index within the epoch (0-based).
    pub batch_in_epoch: u64,
    /// Batches per epoch.
    pub batches_per_epoch: u64,
    /// Total steps of the run.
    pub total_steps: u64,
    /// Learning rate used for this step.
    pub lr: f64,
    /// Total loss.
    pub loss: f64,
    /// Sequential MSSC loss (absent in a depth-stage run).
    pub loss_mssc: Option<f64>,
    /// Sequential mask loss, when on.
    pub loss_mask: Option<f64>,
    /// Scene-class affinity loss, when on.
    pub loss_scal: Option<f64>,
    /// Frustum proportion loss, when on.
    pub loss_frustum: Option<f64>,
    /// SILog depth loss, when a depth head or stage is trained.
    pub loss_depth: Option<f64>,
    /// Training throughput of this step (samples per second, data wait included).
    pub samples_per_s: f64,
    /// The batch's masks against its ground truth, and the MRN steps' costs.
    pub mask: MaskReport,
}

/// Validation scores of the coarse output `y0` and the final output `yN`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EvalScores {
    /// Scores of `y0`.
    pub coarse: MetricReport,
    /// Scores of `yN`.
    pub r#final: MetricReport,
    /// Samples evaluated.
    pub samples: usize,
    /// Samples per second of the forward passes (data loading included).
    pub fps: f64,
    /// What the masks covered and what the MRN steps cost on them.
    #[serde(default)]
    pub mask: MaskReport,
    /// The predicted depth against the split's depth maps (Eigen et al.'s metrics,
    /// [`ssc_core::depth_metrics`]); absent when the model reads depth from a file or the split has none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<ssc_core::depth_metrics::DepthMetrics>,
}

/// End of an epoch.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EpochReport {
    /// Epoch (0-based).
    pub epoch: u64,
    /// Steps completed.
    pub step: u64,
    /// Mean training loss over the epoch's batches.
    pub train_loss: f64,
    /// Validation scores, when a validation split exists.
    pub val: Option<EvalScores>,
    /// A depth-stage run's validation: its depth metrics.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub depth_val: Option<ssc_core::depth_metrics::DepthMetrics>,
    /// Whether this is the best final mIoU (a depth-stage run: the lowest depth RMS) so far (then `best.ckpt`
    /// was written).
    pub is_best: bool,
}

/// Why training stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum StopReason {
    /// All epochs done.
    Finished,
    /// `--max-minutes` reached; the latest checkpoint continues the run.
    TimeBudget,
}

/// Receives the training loop's progress. Every method has an empty default.
pub trait TrainEvents {
    /// Scenes of the dataset were left out ([`crate::data::BadScenes::Skip`]), before training starts.
    fn on_skipped(&mut self, _scenes: &[crate::data::BadScene]) {}
    /// Training starts (or resumes) at `step` of `total_steps`.
    fn on_start(&mut self, _step: u64, _total_steps: u64, _batches_per_epoch: u64) {}
    /// A step finished.
    fn on_step(&mut self, _report: &StepReport) {}
    /// Validation starts over `_samples` samples.
    fn on_validation_start(&mut self, _samples: usize) {}
    /// One validation batch done (`_done` samples of `_total`).
    fn on_validation_progress(&mut self, _done: usize, _total: usize) {}
    /// An epoch finished (validation included).
    fn on_epoch(&mut self, _report: &EpochReport) {}
    /// A checkpoint was written.
    fn on_checkpoint(&mut self, _path: &Path) {}
    /// Training stopped.
    fn on_stop(&mut self, _reason: StopReason, _step: u64) {}
}

/// Ignores every event.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoEvents;

impl TrainEvents for NoEvents {}
