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

/// `config.toml` and `run.json` of a fresh run.
pub(super) fn write_run_files(
    run_dir: &Path,
    config: &MonoMrnConfig,
    config_toml: &str,
    options: &TrainOptions,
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
        "config": RUN_CONFIG,
    });
    let info_path = run_dir.join(RUN_INFO);
    let text = serde_json::to_string_pretty(&info).unwrap_or_default();
    std::fs::write(&info_path, text + "\n").map_err(io_error(&info_path))
}
