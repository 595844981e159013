//! A trained model over a whole dataset split, its predictions kept in the layout benchmarks expect.
//!
//! * **SemanticKITTI**: `sequences/XX/predictions/NNNNNN.label`, the submission layout: one uint16 raw label id
//!   per voxel of the 256x256x32 grid (classes mapped back through `learning_map_inv`), 4,194,304 bytes, for
//!   every frame of the split, the hidden test sequences 11-21 included ([`crate::data::Split::Benchmark`]). The frame's
//!   `scene.json` goes to `sequences/XX/scenes/NNNNNN.json`, outside the folder the server reads.
//! * **NYUv2**: `NYUxxxx_0000.npy` (uint8, 60x36x60, MonoScene's target grid) and `NYUxxxx_0000.scene.json`.
//!
//! Every file is written atomically. The folder records what made it, in `predict.json` ([`PredictionSource`]:
//! the checkpoint's digest and the split), and so does every frame's scene file. A rerun (after a kill, or
//! with more frames) skips a frame only when its scene file names the same source and its labels check out
//! (size and header); any other frame is predicted again. A folder of another checkpoint or split is refused
//! whole. A frame that cannot be read is reported by name and the others go on. A run that created the
//! folder and wrote no frame removes it again.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use serde::Serialize;
use ssc_core::grid::KITTI_DIMS;
use ssc_core::labels::LabelSet;

use crate::config::DatasetKind;
use crate::data::{HostBatch, Sample, SscDataset};
use crate::infer::{CameraPlacement, ImageFit, PlacementSource, SceneDescription};
use crate::model::{ForwardOptions, MonoMrn};
use crate::train::{RunLock, TrainError, final_labels};

/// Errors that stop a whole run (a bad frame does not: it is a [`FailedFrame`]).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PredictError {
    /// The output path names something other than a folder.
    #[error("--out {} exists and is not a folder", path.display())]
    NotAFolder {
        /// The output path.
        path: PathBuf,
    },
    /// The output folder could not be created or claimed.
    #[error(transparent)]
    Claim(#[from] TrainError),
    /// The output folder holds the predictions of another checkpoint or split.
    #[error(
        "--out {} holds the predictions of {recorded}, not of {given}; choose another --out",
        out.display()
    )]
    Foreign {
        /// The output folder.
        out: PathBuf,
        /// What its `predict.json` records.
        recorded: Box<PredictionSource>,
        /// What this run predicts with.
        given: Box<PredictionSource>,
    },
    /// The dataset's frames do not fit the model.
    #[error("batch starting at {first_sample}")]
    Batch {
        /// The first frame of the batch.
        first_sample: String,
        /// What does not fit.
        #[source]
        source: crate::model::BatchError,
    },
}

/// The record of a prediction folder: `OUT/predict.json`.
pub const PREDICT_MANIFEST: &str = "predict.json";

/// What made a folder's predictions, recorded in [`PREDICT_MANIFEST`] and in each frame's scene file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct PredictionSource {
    /// The checkpoint file's [`file_digest`].
    pub checkpoint_digest: String,
    /// The split predicted (`test`, `benchmark`, ...).
    pub split: String,
    /// The checkpoint's carving by its own depth was turned off (`--uncarved`).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub uncarved: bool,
}

impl std::fmt::Display for PredictionSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "checkpoint {} on the {} split",
            self.checkpoint_digest, self.split
        )?;
        if self.uncarved {
            write!(f, " (uncarved)")?;
        }
        Ok(())
    }
}

/// A digest of a file's bytes: `crc32-XXXXXXXX-<size>` (CRC-32 of the content and its length), which tells
/// two checkpoints apart without a cryptographic hash.
///
/// # Errors
/// The I/O error of reading the file.
pub fn file_digest(path: &Path) -> std::io::Result<String> {
    let bytes = ssc_core::files::read_capped(path, ssc_core::files::MAX_ARRAY_BYTES)?;
    Ok(format!(
        "crc32-{:08x}-{}",
        crc32fast::hash(&bytes),
        bytes.len()
    ))
}

/// A frame's scene file: its [`SceneDescription`] and what predicted it.
#[derive(Serialize)]
struct FrameScene<'a> {
    #[serde(flatten)]
    scene: &'a SceneDescription,
    source: &'a PredictionSource,
}

/// A frame that could not be predicted, and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FailedFrame {
    /// The frame (`NYU0001_0000`, `08/000000`).
    pub name: String,
    /// The error, one line.
    pub error: String,
}

/// What a run did.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct PredictSummary {
    /// Frames predicted and written by this run.
    pub written: usize,
    /// Frames whose files were already there.
    pub skipped: usize,
    /// Frames that failed.
    pub failed: Vec<FailedFrame>,
}

/// The two files of a frame's prediction under the output folder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PredictionFiles {
    /// The labels (`.label` or `.npy`).
    pub labels: PathBuf,
    /// Its `scene.json`.
    pub scene: PathBuf,
}

impl PredictionFiles {
    /// Where frame `name` of a `kind` dataset goes under `out` (module docs).
    pub fn of(out: &Path, kind: DatasetKind, name: &str) -> Self {
        match (kind, name.split_once('/')) {
            (DatasetKind::Kitti, Some((sequence, frame))) => {
                let seq = out.join("sequences").join(sequence);
                Self {
                    labels: seq.join("predictions").join(format!("{frame}.label")),
                    scene: seq.join("scenes").join(format!("{frame}.json")),
                }
            }
            _ => Self {
                labels: out.join(format!("{name}.npy")),
                scene: out.join(format!("{name}.scene.json")),
            },
        }
    }

    /// Whether the frame is done by `source`: its scene file names `source`, and its labels have the size
    /// (KITTI `.label`) or the header and shape (NYU `.npy`) of `dims`.
    fn done(&self, source: &PredictionSource, kind: DatasetKind, dims: [usize; 3]) -> bool {
        let recorded = ssc_core::files::read_text(&self.scene)
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| serde_json::from_value::<PredictionSource>(v["source"].clone()).ok());
        if recorded.as_ref() != Some(source) {
            return false;
        }
        match kind {
            DatasetKind::Kitti => std::fs::metadata(&self.labels)
                .is_ok_and(|m| m.is_file() && m.len() == 2 * dims.iter().product::<usize>() as u64),
            DatasetKind::Nyu => ssc_core::npy::read_npy(&self.labels)
                .is_ok_and(|a| a.shape == dims && matches!(a.data, ssc_core::npy::NpyData::U8(_))),
        }
    }
}

/// Runs `model` (in validation mode, on a device without autodiff) over every frame of `dataset` that `source`
/// has not predicted into `out` yet, `batch_size` frames at a time; `progress(done, total)` after each batch.
///
/// # Errors
/// [`PredictError::NotAFolder`]; [`PredictError::Claim`] when `out` cannot be created or another process
/// holds it; [`PredictError::Foreign`] for a folder of another checkpoint or split; [`PredictError::Batch`]
/// when the dataset's frames do not fit the model. Unreadable frames and failed writes are
/// [`PredictSummary::failed`].
pub fn predict(
    model: &MonoMrn,
    dataset: &SscDataset,
    source: &PredictionSource,
    out: &Path,
    batch_size: usize,
    device: &Device,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<PredictSummary, PredictError> {
    in_claimed_folder(out, || {
        record_source(out, source)?;
        let config = model.config();
        let kind = config.dataset.kind;
        let labels = kind.label_set();
        let eval_dims = config.grid.eval_dims();
        let mut summary = PredictSummary::default();
        let todo: Vec<usize> = (0..dataset.len())
            .filter(|&i| {
                let done = PredictionFiles::of(out, kind, &dataset.sample_name(i))
                    .done(source, kind, eval_dims);
                summary.skipped += usize::from(done);
                !done
            })
            .collect();
        let total = dataset.len();
        progress(summary.skipped, total);
        for chunk in todo.chunks(batch_size.max(1)) {
            let mut samples: Vec<Sample> = Vec::with_capacity(chunk.len());
            for &i in chunk {
                match dataset.load(i, None) {
                    Ok(s) => samples.push(s),
                    Err(e) => summary.failed.push(FailedFrame {
                        name: dataset.sample_name(i),
                        error: one_line(&e),
                    }),
                }
            }
            if !samples.is_empty() {
                let cameras: Vec<(String, crate::data::SampleCamera)> =
                    samples.iter().map(|s| (s.name.clone(), s.camera)).collect();
                let batch = HostBatch::collate(samples, eval_dims);
                let input = batch.to_scene_batch(device);
                model
                    .check_batch(&input)
                    .map_err(|source| PredictError::Batch {
                        first_sample: batch.names[0].clone(),
                        source,
                    })?;
                let output = model.forward(&input, ForwardOptions::model_grid());
                let predicted = final_labels(&output, &input.geometry, config);
                let per_frame = predicted.len() / cameras.len();
                for ((name, camera), frame_labels) in
                    cameras.iter().zip(predicted.chunks(per_frame))
                {
                    let files = PredictionFiles::of(out, kind, name);
                    match write_frame(&files, kind, camera, frame_labels, &labels, config, source) {
                        Ok(()) => summary.written += 1,
                        Err(e) => summary.failed.push(FailedFrame {
                            name: name.clone(),
                            error: e,
                        }),
                    }
                }
            }
            progress(
                summary.skipped + summary.written + summary.failed.len(),
                total,
            );
        }
        Ok(summary)
    })
}

/// Runs `work` with the folder `out` claimed for it (created if missing; one process at a time). A folder
/// this run made and `work` wrote no frame into holds nothing of value (at most the record): it is removed.
fn in_claimed_folder(
    out: &Path,
    work: impl FnOnce() -> Result<PredictSummary, PredictError>,
) -> Result<PredictSummary, PredictError> {
    if out.exists() && !out.is_dir() {
        return Err(PredictError::NotAFolder {
            path: out.to_path_buf(),
        });
    }
    let created = !out.exists();
    let io = |e| TrainError::Io {
        path: out.to_path_buf(),
        source: e,
    };
    std::fs::create_dir_all(out).map_err(io)?;
    let claim = RunLock::acquire(out);
    let outcome = claim.map_err(PredictError::from).and_then(|claim| {
        let summary = work();
        drop(claim);
        summary
    });
    let wrote = outcome.as_ref().is_ok_and(|s| s.written > 0);
    if created && !wrote {
        let _ = std::fs::remove_dir_all(out);
    }
    outcome
}

/// Checks that the claimed folder `out` holds the predictions of `source` by its record ([`PREDICT_MANIFEST`]),
/// or writes the record when it has none yet.
fn record_source(out: &Path, source: &PredictionSource) -> Result<(), PredictError> {
    let manifest = out.join(PREDICT_MANIFEST);
    let io = |e| TrainError::Io {
        path: manifest.clone(),
        source: e,
    };
    if manifest.exists() {
        let text = ssc_core::files::read_text(&manifest).map_err(io)?;
        let recorded: PredictionSource = serde_json::from_str(&text)
            .map_err(|e| io(std::io::Error::new(std::io::ErrorKind::InvalidData, e)))?;
        if &recorded != source {
            return Err(PredictError::Foreign {
                out: out.to_path_buf(),
                recorded: Box::new(recorded),
                given: Box::new(source.clone()),
            });
        }
    } else {
        let mut json =
            serde_json::to_string_pretty(source).map_err(|e| io(std::io::Error::other(e)))?;
        json.push('\n');
        ssc_core::atomic::write_atomic(&manifest, json.as_bytes()).map_err(io)?;
    }
    Ok(())
}

/// An error and its causes on one line (`a: b: c`), as the command line prints them.
fn one_line(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        text.push_str(": ");
        text.push_str(&c.to_string());
        cause = c.source();
    }
    text
}

/// Writes a frame's labels and `scene.json`, each atomically, the labels last (so that a frame with its
/// labels has its description too).
fn write_frame(
    files: &PredictionFiles,
    kind: DatasetKind,
    camera: &crate::data::SampleCamera,
    predicted: &[u8],
    label_set: &LabelSet,
    config: &crate::config::ModelSettings,
    source: &PredictionSource,
) -> Result<(), String> {
    let placement = CameraPlacement {
        cam_from_world: camera.cam_from_world,
        eval_grid: camera.eval_grid,
        source: PlacementSource::Scene,
    };
    let fit = ImageFit {
        image_size: camera.image_size,
        image_intrinsics: camera.image_intrinsics,
        crop_origin: [0, 0],
        crop_size: camera.image_size,
        model_size: config.dataset.image_size,
        intrinsics: camera.model_intrinsics,
    };
    let scene = SceneDescription::new(&placement, &fit, label_set);
    for dir in [&files.scene, &files.labels].map(|p| p.parent().unwrap_or(Path::new("."))) {
        std::fs::create_dir_all(dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    }
    let mut json = serde_json::to_string_pretty(&FrameScene {
        scene: &scene,
        source,
    })
    .map_err(|e| format!("writing {}: {e}", files.scene.display()))?;
    json.push('\n');
    ssc_core::atomic::write_atomic(&files.scene, json.as_bytes())
        .map_err(|e| format!("writing {}: {e}", files.scene.display()))?;
    match kind {
        DatasetKind::Kitti => {
            if camera.eval_grid.dims != KITTI_DIMS {
                return Err(format!(
                    "the model's grid {:?} is not SemanticKITTI's {KITTI_DIMS:?}",
                    camera.eval_grid.dims
                ));
            }
            ssc_core::kitti::write_prediction_label(&files.labels, predicted)
                .map_err(|e| one_line(&e))
        }
        DatasetKind::Nyu => {
            ssc_core::npy::write_npy(&files.labels, &camera.eval_grid.dims, predicted)
                .map_err(|e| one_line(&e))
        }
    }
}
