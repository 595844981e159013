//! A scene run of a `depth.source = "stage"` config starts from a `train-depth` checkpoint (`depth.stage`):
//! its validation RMS becomes `depth.rms_error_m` and its weights the scene model's frozen depth stage.

use std::path::{Path, PathBuf};

use burn::prelude::*;

use super::TrainError;
use super::checkpoint::{Checkpoint, load_checkpoint, resolve_checkpoint};
use crate::config::MonoMrnConfig;
use crate::model::depth_stage::DepthStage;

fn stage_error(path: &Path, reason: impl Into<String>) -> TrainError {
    TrainError::DepthStage {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// The checkpoint `depth.stage` names (a file, or a run directory's `best.ckpt` / `latest.ckpt`).
fn stage_file(config: &MonoMrnConfig) -> Result<PathBuf, TrainError> {
    let named = config.depth.stage.as_deref().ok_or_else(|| {
        stage_error(
            Path::new("depth.stage"),
            "not set: a scene model with depth.source = \"stage\" trains on a depth stage trained first \
             (monomrn train-depth); name its checkpoint with --set depth.stage=RUN_DIR",
        )
    })?;
    Ok(resolve_checkpoint(named)?)
}

/// `config` with `depth.rms_error_m` set to the validation RMS recorded in the `depth.stage` checkpoint, so
/// that the distance attention's δ is the measured error of the depth the model reads (the paper's 0.364 m is
/// AdaBins' RMS on NYUv2).
///
/// # Errors
/// [`TrainError::DepthStage`] when `depth.stage` is unset or its checkpoint has no validation figures;
/// checkpoint errors naming the file.
pub fn with_stage_rms(config: &MonoMrnConfig) -> Result<MonoMrnConfig, TrainError> {
    let file = stage_file(config)?;
    let header = Checkpoint::read(&file)?.header;
    let depth = header.depth_val.ok_or_else(|| {
        stage_error(
            &file,
            "has no validation depth metrics (train it with monomrn train-depth on a dataset with a \
             validation split and depth maps)",
        )
    })?;
    let mut out = config.clone();
    out.depth.rms_error_m = depth.rmse as f32;
    out.validate()?;
    Ok(out)
}

/// The depth stage of the `depth.stage` checkpoint, on `device`, checked to be the network `config`
/// describes.
///
/// # Errors
/// [`TrainError::DepthStage`] when the checkpoint's depth network differs from `config`'s; checkpoint errors.
pub fn load_stage(config: &MonoMrnConfig, device: &Device) -> Result<DepthStage, TrainError> {
    let file = stage_file(config)?;
    let (model, stage_config, _) = load_checkpoint(&file, &Device::flex())?;
    let (mine, theirs) = (&config.depth, &stage_config.depth);
    if mine.encoder != theirs.encoder
        || mine.max_depth_m != theirs.max_depth_m
        || mine.camera_rays != theirs.camera_rays
        || config.dataset != stage_config.dataset
    {
        return Err(stage_error(
            &file,
            "its [dataset], [depth.encoder], depth.max_depth_m or depth.camera_rays differ from the config's",
        ));
    }
    let stage = model.coarse.depth_stage.ok_or_else(|| {
        stage_error(
            &file,
            "holds no depth stage (depth.source is not \"stage\")",
        )
    })?;
    Ok(stage.fork(device))
}
