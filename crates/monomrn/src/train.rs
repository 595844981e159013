//! Training loop, checkpoints, evaluation (MonoMRN arXiv:2507.17661 Sec. 3.4 and Sec. 4.1).
//!
//! [`train`] runs the hand-written loop of a [`Trainer`] ([`Trainer::start`] or [`Trainer::resume`], then
//! [`Trainer::run_epoch`] until done, then [`Trainer::finish`]; MonoMRN's sequential outputs make Burn's
//! `Learner` awkward, docs/design.md §2): SGD with momentum (dampening 0, PyTorch's) or AdamW, polynomial LR decay per step, validation after
//! every epoch with the coarse and final outputs scored side by side, `metrics.jsonl`, a PNG plot, and atomic
//! checkpoints (`latest.ckpt` every few steps and at every epoch end, `best.ckpt` on the best final mIoU).
//! `--resume` continues exactly: same LR schedule position, optimizer state, sample order and augmentation
//! streams, device RNG, step counter. Reports go through [`TrainEvents`]; the library never prints.

mod budget;
mod checkpoint;
mod depth_stage;
mod evaluate;
mod events;
mod lock;
mod metrics_log;
mod plot;
mod run_files;
mod schedule;
mod trainer;

pub use budget::TimeBudget;
pub use checkpoint::{
    CHECKPOINT_MAGIC, CHECKPOINT_VERSION, Checkpoint, CheckpointError, CheckpointHeader,
    load_checkpoint, load_checkpoint_bytes, load_model, resolve_checkpoint,
};
pub use evaluate::{
    InitialMask, OutputLabels, argmax_labels, class_names, depth_region, evaluate, evaluate_depth,
    evaluate_with, final_labels, output_labels,
};
pub use events::{EpochReport, EvalScores, NoEvents, StepReport, StopReason, TrainEvents};
pub use lock::{LOCK_FILE, RunLock};
pub use plot::write_plot;
pub use run_files::{
    BEST_CHECKPOINT, BURN_VERSION, LATEST_CHECKPOINT, METRICS_LOG, PLOT_FILE, RUN_CONFIG,
    RUN_FILES, RUN_INFO, RunInfo,
};
pub use schedule::PolyLr;
pub use trainer::{
    EpochEnd, Objective, TrainOptions, TrainSummary, Trainer, parameter_values,
    resolve_depth_stage, train, train_for,
};

use std::path::{Path, PathBuf};

/// Errors of training and evaluation.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    /// A dataset file could not be read.
    #[error(transparent)]
    Data(#[from] crate::data::DataError),
    /// A checkpoint could not be read or written.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The config (from a file or a checkpoint) is invalid.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// Loss targets could not be built.
    #[error(transparent)]
    Loss(#[from] crate::loss::LossError),
    /// The ImageNet weights named by `encoder.pretrained` could not be loaded.
    #[error(transparent)]
    Weights(#[from] crate::model::weights::WeightsError),
    /// Predictions and labels disagree in size.
    #[error(transparent)]
    Metrics(#[from] ssc_core::metrics::MetricsError),
    /// A run-directory file could not be written.
    #[error("writing {path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The run directory already holds a run and `--resume` was not given.
    #[error(
        "{path} already holds a run (latest.ckpt); pass --resume to continue it or choose another --out"
    )]
    RunExists {
        /// The checkpoint found.
        path: PathBuf,
    },
    /// Another process trains into the run directory.
    #[error(
        "{dir} is in use by process {pid} (another monomrn train, ablate or predict); wait for it to finish or choose another --out"
    )]
    Locked {
        /// The run directory.
        dir: PathBuf,
        /// The process holding it.
        pid: u32,
    },
    /// `--resume` on another dataset than the run was started on.
    #[error(
        "the dataset {data} differs from the one the run in {run_dir} was started on (its files, sizes or times changed: {recorded} then, {found} now); resume with the run's dataset or choose another --out"
    )]
    DatasetChanged {
        /// The run directory.
        run_dir: PathBuf,
        /// The dataset root given.
        data: PathBuf,
        /// The digest `run.json` records.
        recorded: String,
        /// The digest of the dataset given.
        found: String,
    },
    /// `--resume` without a checkpoint.
    #[error("nothing to resume: {path} does not exist")]
    NothingToResume {
        /// The checkpoint expected.
        path: PathBuf,
    },
    /// The config given on resume differs from the run's.
    #[error(
        "the config differs from the one the run in {run_dir} was started with ({field}); resume with the run's config.toml"
    )]
    ConfigChanged {
        /// The run directory.
        run_dir: PathBuf,
        /// What differs.
        field: &'static str,
    },
    /// The loss became NaN or infinite.
    #[error("the training loss is {value} at step {step}; lower train.lr or check the data")]
    NonFiniteLoss {
        /// Step (1-based).
        step: u64,
        /// The loss value.
        value: f64,
    },
    /// The model rejected a batch.
    #[error("batch of {first_sample}")]
    Batch {
        /// First sample of the batch.
        first_sample: String,
        /// What was wrong.
        #[source]
        source: crate::model::BatchError,
    },
    /// The depth stage a scene run starts from (`depth.stage`) is missing or does not fit the config.
    #[error("depth stage {path}: {reason}")]
    DepthStage {
        /// The checkpoint (or data folder) concerned.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Drawing the plot failed.
    #[error("writing plot {path}")]
    Plot {
        /// The PNG.
        path: PathBuf,
        /// The encoder's error.
        #[source]
        source: image::ImageError,
    },
}

/// The map of an I/O error on `path` into [`TrainError::Io`] (the run directory's files, the lock).
fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    }
}
