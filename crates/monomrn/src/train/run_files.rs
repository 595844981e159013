//! The files of a run directory: their names, and the `config.toml` and `run.json` a fresh run starts with.

use std::path::Path;

use serde_json::json;

use super::trainer::TrainOptions;
use super::{TrainError, io_error};
use crate::config::MonoMrnConfig;

/// The latest state of a run (continued by `--resume`).
pub const LATEST_CHECKPOINT: &str = "latest.ckpt";
/// The state with the best validation mIoU of the final output.
pub const BEST_CHECKPOINT: &str = "best.ckpt";
/// One JSON object per line: `{"type": "step" | "epoch", ...}`.
pub const METRICS_LOG: &str = "metrics.jsonl";
/// Loss and metric curves.
pub const PLOT_FILE: &str = "plot.png";
/// The resolved config.
pub const RUN_CONFIG: &str = "config.toml";
/// Seed, git revision, versions.
pub const RUN_INFO: &str = "run.json";
/// Every file a run writes into its directory, the lock aside.
pub const RUN_FILES: [&str; 6] = [
    RUN_CONFIG,
    RUN_INFO,
    METRICS_LOG,
    PLOT_FILE,
    BEST_CHECKPOINT,
    LATEST_CHECKPOINT,
];
/// The Burn version this crate is pinned to (`burn = "=0.22.1"` in the workspace `Cargo.toml`).
pub const BURN_VERSION: &str = "0.22.1";

/// Facts about the run that only the caller knows.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunInfo {
    /// `git rev-parse HEAD` of the source tree, when known.
    pub git_revision: Option<String>,
}

/// `config.toml` and `run.json` of a fresh run (`skipped`: the scenes its datasets left out).
pub(super) fn write_run_files(
    run_dir: &Path,
    config: &MonoMrnConfig,
    config_toml: &str,
    options: &TrainOptions,
    skipped: &[crate::data::BadScene],
) -> Result<(), TrainError> {
    let config_path = run_dir.join(RUN_CONFIG);
    std::fs::write(&config_path, config_toml).map_err(io_error(&config_path))?;
    let info = json!({
        "seed": config.train.seed,
        "git_revision": options.run_info.git_revision,
        "burn_version": BURN_VERSION,
        "monomrn_version": env!("CARGO_PKG_VERSION"),
        // `display`: a path that is not UTF-8 has no JSON string (json! would panic on it).
        "data_root": options.data_root.display().to_string(),
        "dataset_digest": crate::data::dataset_digest(&options.data_root)
            .map_err(io_error(&options.data_root))?,
        "config": RUN_CONFIG,
        // The scenes left out by `--skip-bad`: what the run's figures were not computed on.
        "skipped_scenes": skipped,
    });
    let info_path = run_dir.join(RUN_INFO);
    let text = serde_json::to_string_pretty(&info).unwrap_or_default();
    std::fs::write(&info_path, text + "\n").map_err(io_error(&info_path))
}

/// Refuses to resume the run in `run_dir` on another dataset than `run.json` records (a run without the
/// record, from an earlier version, is resumed).
pub(super) fn check_dataset(run_dir: &Path, data_root: &Path) -> Result<(), TrainError> {
    let info_path = run_dir.join(RUN_INFO);
    let recorded = ssc_core::files::read_text(&info_path)
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["dataset_digest"].as_str().map(str::to_string));
    let Some(recorded) = recorded else {
        return Ok(());
    };
    let found = crate::data::dataset_digest(data_root).map_err(io_error(data_root))?;
    if found != recorded {
        return Err(TrainError::DatasetChanged {
            run_dir: run_dir.to_path_buf(),
            data: data_root.to_path_buf(),
            recorded,
            found,
        });
    }
    Ok(())
}
