//! Shared set-up of the tests that train: a few tiny synthetic NYU scenes, short-run configs, run options and
//! the metrics log's lines.
#![allow(dead_code)] // each test binary uses a different subset

use std::path::Path;

use burn::prelude::*;

use monomrn::config::MonoMrnConfig;
use monomrn::train::{METRICS_LOG, RunInfo, TrainOptions};

/// Synthetic scenes rendered at 1/8 of NYU's 640x480 (80x60); indices 4 and 9 go to `NYUtest`.
pub const SCENES: u64 = 10;
const IMAGE_SCALE: f32 = 0.125;

/// Writes the [`SCENES`] scenes under `root` (the writer `monomrn synth` uses).
pub fn write_dataset(root: &Path) {
    for i in 0..SCENES {
        let sample = ssc_synth::dataset::nyu_sample(7, i, IMAGE_SCALE);
        ssc_synth::dataset::write_nyu(root, i, &sample).unwrap();
    }
}

/// `config` for a short run of `epochs` epochs (batches of 2, learning rate 5e-3), validated.
pub fn short_run(mut config: MonoMrnConfig, epochs: usize) -> MonoMrnConfig {
    config.train.epochs = epochs;
    config.train.batch_size = 2;
    config.train.lr = 5e-3;
    config.validate().unwrap();
    config
}

/// A fresh run of the dataset at `root` into `run_dir` on the CPU, checkpointed at epoch ends only.
pub fn options(root: &Path, run_dir: &Path) -> TrainOptions {
    TrainOptions {
        data_root: root.to_path_buf(),
        run_dir: run_dir.to_path_buf(),
        resume: false,
        max_minutes: None,
        checkpoint_every_steps: 0,
        max_train_samples: None,
        max_val_samples: None,
        stop_after_steps: None,
        device: Device::flex(),
        recompute: false,
        run_info: RunInfo::default(),
        bad_scenes: monomrn::data::BadScenes::Refuse,
    }
}

/// The lines of `kind` (`"step"`, `"epoch"`) of a run's `metrics.jsonl`, in order.
pub fn log_lines(run_dir: &Path, kind: &str) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run_dir.join(METRICS_LOG))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v["type"] == kind)
        .collect()
}
