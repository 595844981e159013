//! Evaluation with MonoScene's protocol (docs/data-formats.md §1d, `ssc_core::metrics`): every voxel with a label
//! other than 255 counts, counts accumulate over the split; the coarse `y0` and the final `yN` are scored side
//! by side, with the masks' statistics ([`crate::mask_report`]).

use std::sync::Arc;
use std::time::Instant;

use burn::prelude::*;
use ssc_core::depth_metrics::{DepthEval, DepthMetrics, DepthRegion};
use ssc_core::metrics::SscMetrics;

use super::TrainError;
use super::events::{EvalScores, TrainEvents};
use crate::config::{DatasetKind, ModelSettings};
use crate::data::{HostBatch, Prefetcher, SscDataset};
use crate::loss::GridOccupancy;
use crate::mask_report::MaskTally;
use crate::model::resample::LineUpsampler;
use crate::model::{ForwardOptions, MonoMrn};

/// Per-voxel arg-max over the class axis of the logits upsampled trilinearly by `upsample` (1: as given), as
/// labels; the upsampled logits are read line by line ([`LineUpsampler`]) and never stored, so the model-grid
/// logits of a SemanticKITTI model (128x128x16) cost no 256x256x32 tensor per class.
///
/// # Shapes
/// `logits`: `[batch, C, X, Y, Z]` -> `batch * fX * fY * fZ` labels (C order), `f = upsample`.
pub fn argmax_labels(logits: Tensor<5>, upsample: usize) -> Vec<u8> {
    let dims = logits.dims();
    let values: Vec<f32> = logits
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("converted to f32");
    LineUpsampler::new(dims, upsample).argmax(&values)
}

/// Where the MRN's initial mask comes from during an evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum InitialMask {
    /// The model's own m0 (Eq. 7, or the updater without mask initialisation).
    #[default]
    Predicted,
    /// The ground-truth occupancy of the model grid: the MRN's upper bound for given weights.
    Oracle,
}

/// Runs `model` (in validation mode, on a device without autodiff) over `dataset`, `batch_size` samples at a
/// time, the next batch loading while the current one runs.
///
/// # Errors
/// [`TrainError::Data`] for an unreadable sample, [`TrainError::Metrics`] for predictions that do not fit the
/// labels.
pub fn evaluate(
    model: &MonoMrn,
    dataset: Arc<SscDataset>,
    batch_size: usize,
    device: &Device,
    events: &mut dyn TrainEvents,
) -> Result<EvalScores, TrainError> {
    evaluate_with(
        model,
        dataset,
        batch_size,
        device,
        events,
        InitialMask::Predicted,
    )
}

/// [`evaluate`] with the initial mask taken from `initial_mask`.
///
/// # Errors
/// As [`evaluate`].
pub fn evaluate_with(
    model: &MonoMrn,
    dataset: Arc<SscDataset>,
    batch_size: usize,
    device: &Device,
    events: &mut dyn TrainEvents,
    initial_mask: InitialMask,
) -> Result<EvalScores, TrainError> {
    let config = model.config().clone();
    let classes = config.dataset.num_classes;
    let n = dataset.len();
    let mut coarse = SscMetrics::new(classes);
    let mut final_ = SscMetrics::new(classes);
    let mut masks = MaskTally::new();
    let mut depth = DepthEval::new(depth_region(&config));
    events.on_validation_start(n);
    let start = Instant::now();
    let mut done = 0;
    for batch in in_order(dataset, batch_size, config.grid.eval_dims()) {
        let batch = batch?;
        let input = batch.to_scene_batch(device);
        let truth =
            GridOccupancy::from_labels(&batch.labels, batch.label_dims, config.grid.eval_upsample)?;
        let given = (initial_mask == InitialMask::Oracle).then(|| truth.occupied_mask(device));
        let out = model.forward(
            &input,
            ForwardOptions::model_grid().with_initial_mask(given),
        );
        let f = config.grid.eval_upsample;
        let y0 = argmax_labels(out.logits[0].clone(), f);
        let y_n = argmax_labels(out.final_logits().clone(), f);
        coarse.add_batch(&y0, &batch.labels)?;
        final_.add_batch(&y_n, &batch.labels)?;
        masks.add_batch(&out.masks, &out.gru_steps, Some(&truth));
        if out.depth_source.predicted() {
            add_depth(&mut depth, out.depth_m, &batch);
        }
        done += batch.len();
        events.on_validation_progress(done, n);
    }
    let seconds = start.elapsed().as_secs_f64();
    let names = class_names(&config.dataset);
    Ok(EvalScores {
        coarse: coarse.report(&names),
        r#final: final_.report(&names),
        samples: done,
        fps: done as f64 / seconds.max(1e-9),
        mask: masks.report(),
        depth: depth.metrics(),
    })
}

/// Every sample of `dataset` in order and unaugmented, `batch_size` at a time, the next batch loading while
/// the current one runs: how a split is scored.
fn in_order(dataset: Arc<SscDataset>, batch_size: usize, eval_dims: [usize; 3]) -> Prefetcher {
    let order: Vec<usize> = (0..dataset.len()).collect();
    let batches = order
        .chunks(batch_size.max(1))
        .map(<[usize]>::to_vec)
        .collect();
    Prefetcher::new(dataset, batches, None, eval_dims)
}

/// The pixels a dataset's depth is scored on: NYU inside Eigen's crop up to 10 m, KITTI everywhere up to 80 m
/// (AdaBins' conventions), both capped by `depth.max_depth_m`.
pub fn depth_region(config: &ModelSettings) -> DepthRegion {
    let (cap, eigen_crop) = match config.dataset.kind {
        DatasetKind::Nyu => (10.0, true),
        DatasetKind::Kitti => (80.0, false),
    };
    DepthRegion {
        max_depth_m: config.depth.max_depth_m.min(cap),
        eigen_crop,
    }
}

/// Scores a batch's predicted depth `[b, H, W]` against its depth maps, when it has them.
fn add_depth(eval: &mut DepthEval, predicted: Tensor<3>, batch: &HostBatch) {
    let Some(gt) = &batch.depth_m else { return };
    let [w, h] = batch.image_size;
    let pred: Vec<f32> = predicted
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("converted to f32");
    for (p, g) in pred.chunks_exact(w * h).zip(gt.chunks_exact(w * h)) {
        eval.add(p, g, w, h)
            .expect("a batch's maps have the image's size");
    }
}

/// Scores the depth stage alone (no scene network runs) over `dataset`: what `train-depth` validates with.
/// `None` without a stage or without depth maps.
///
/// # Errors
/// [`TrainError::Data`] for an unreadable sample.
pub fn evaluate_depth(
    model: &MonoMrn,
    dataset: Arc<SscDataset>,
    batch_size: usize,
    device: &Device,
    events: &mut dyn TrainEvents,
) -> Result<Option<DepthMetrics>, TrainError> {
    let config = model.config().clone();
    let n = dataset.len();
    let mut depth = DepthEval::new(depth_region(&config));
    events.on_validation_start(n);
    let mut done = 0;
    for batch in in_order(dataset, batch_size, config.grid.eval_dims()) {
        let batch = batch?;
        let input = batch.to_scene_batch(device);
        let Some(pred) = model.predict_depth(&input) else {
            return Ok(None);
        };
        add_depth(&mut depth, pred, &batch);
        done += batch.len();
        events.on_validation_progress(done, n);
    }
    Ok(depth.metrics())
}

/// Class names of a dataset config (docs/data-formats.md §1g).
pub fn class_names(dataset: &crate::config::DatasetSection) -> Vec<String> {
    let names: &[&str] = match dataset.kind {
        crate::config::DatasetKind::Nyu => &ssc_core::labels::NYU_CLASS_NAMES,
        crate::config::DatasetKind::Kitti => &ssc_core::labels::KITTI_CLASS_NAMES,
    };
    (0..dataset.num_classes)
        .map(|i| {
            names
                .get(i)
                .map_or_else(|| format!("class{i}"), |s| s.to_string())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two voxels, three classes: logits (0, 5, 1) and (2, 0, 1) give labels 1 and 0.
    #[test]
    fn argmax_over_classes() {
        let device = Device::flex();
        let logits = Tensor::<5>::from_data(
            TensorData::new(vec![0.0f32, 2.0, 5.0, 0.0, 1.0, 1.0], [1, 3, 1, 1, 2]),
            &device,
        );
        assert_eq!(argmax_labels(logits, 1), vec![1, 0]);
    }
}
