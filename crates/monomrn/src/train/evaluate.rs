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
use crate::model::geometry::empty_where;
use crate::model::resample::LineUpsampler;
use crate::model::{ForwardOptions, MonoMrn, MonoMrnOutput, SceneGeometry};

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

/// The labels of a forward pass on the evaluation grid, as every command reads them: the arg-max of `y0` and
/// of the final `yN` ([`argmax_labels`]), then, with `depth.carve_margin_m`, the voxels the pass's depth sees
/// through set to empty (label 0) in both.
#[derive(Debug, Clone, PartialEq)]
pub struct OutputLabels {
    /// `y0`'s labels, `batch * eval voxels` (C order).
    pub coarse: Vec<u8>,
    /// `yN`'s labels, likewise.
    pub r#final: Vec<u8>,
    /// Voxels of `yN` the carving emptied (0 without `depth.carve_margin_m`): how much the network's scene and its
    /// depth disagreed.
    pub carved: usize,
}

/// Reads [`OutputLabels`] off `out`, the pass over images seen through `geometry` (one per image).
///
/// # Panics
/// If `geometry` does not have one entry per image of `out`.
pub fn output_labels(
    out: &MonoMrnOutput,
    geometry: &[SceneGeometry],
    settings: &ModelSettings,
) -> OutputLabels {
    let f = settings.grid.eval_upsample;
    let mut labels = OutputLabels {
        coarse: argmax_labels(out.logits[0].clone(), f),
        r#final: argmax_labels(out.final_logits().clone(), f),
        carved: 0,
    };
    if let Some(through) = seen_through(out, geometry, settings) {
        empty_where(&mut labels.coarse, &through);
        labels.carved = empty_where(&mut labels.r#final, &through);
    }
    labels
}

/// The final labels of [`output_labels`] alone, for the readers that keep nothing else (`predict`, the
/// benchmarks): the coarse output is not read off.
///
/// # Panics
/// As [`output_labels`].
pub fn final_labels(
    out: &MonoMrnOutput,
    geometry: &[SceneGeometry],
    settings: &ModelSettings,
) -> Vec<u8> {
    let mut labels = argmax_labels(out.final_logits().clone(), settings.grid.eval_upsample);
    if let Some(through) = seen_through(out, geometry, settings) {
        empty_where(&mut labels, &through);
    }
    labels
}

/// With `depth.carve_margin_m`: which voxels of the batch's evaluation grids (image after image, like the
/// labels) the pass's depth sees through.
fn seen_through(
    out: &MonoMrnOutput,
    geometry: &[SceneGeometry],
    settings: &ModelSettings,
) -> Option<Vec<bool>> {
    let margin_m = settings.depth.carve_margin_m?;
    assert_eq!(
        out.depth_m.dims()[0],
        geometry.len(),
        "one geometry per image"
    );
    let depth: Vec<f32> = out
        .depth_m
        .clone()
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("converted to f32");
    let per_image = depth.len() / geometry.len();
    let mut through = Vec::new();
    for (g, d) in geometry.iter().zip(depth.chunks_exact(per_image)) {
        through.extend(
            g.seen_through(d, settings.grid.eval_upsample, margin_m)
                .expect("the pass's depth has its image's size"),
        );
    }
    Some(through)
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
        let labels = output_labels(&out, &input.geometry, &config);
        coarse.add_batch(&labels.coarse, &batch.labels)?;
        final_.add_batch(&labels.r#final, &batch.labels)?;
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

    /// With `depth.carve_margin_m`, exactly the voxels the pass's depth sees through change, all to empty, in
    /// y0 and yN alike, and `carved` counts yN's; without it the labels are the arg-max.
    #[test]
    fn carving_empties_what_the_depth_sees_through() {
        use burn::tensor::Distribution;
        let device = Device::flex();
        device.seed(7);
        let mut config = crate::config::MonoMrnConfig::synth_tiny();
        let model = MonoMrn::init(&config, &device);
        let [w, h] = config.dataset.image_size;
        let geometry = crate::model::geometry::standard_geometry(&config).unwrap();
        let batch = crate::model::SceneBatch {
            image: Tensor::<4>::random([1, 3, h, w], Distribution::Normal(0.0, 1.0), &device),
            depth_m: Some(Tensor::<3>::full([1, h, w], 3.0, &device)),
            geometry: vec![geometry.clone()],
        };
        let out = model.forward(&batch, ForwardOptions::model_grid());
        let settings = ModelSettings::from(&config);
        let plain = output_labels(&out, &batch.geometry, &settings);
        assert_eq!(plain.carved, 0);
        assert_eq!(plain.r#final, argmax_labels(out.final_logits().clone(), 2));
        config.depth.carve_margin_m = Some(0.16);
        let carved = output_labels(&out, &batch.geometry, &ModelSettings::from(&config));
        let through = geometry.seen_through(&vec![3.0; w * h], 2, 0.16).unwrap();
        assert!(through.iter().filter(|&&t| t).count() > 1000);
        for (before, after) in [
            (&plain.coarse, &carved.coarse),
            (&plain.r#final, &carved.r#final),
        ] {
            for ((b, a), t) in before.iter().zip(after).zip(&through) {
                assert_eq!(*a, if *t { 0 } else { *b });
            }
        }
        let changed = plain
            .r#final
            .iter()
            .zip(&carved.r#final)
            .filter(|(b, a)| b != a)
            .count();
        assert!(
            changed > 0,
            "random weights label some of the free space occupied"
        );
        assert_eq!(carved.carved, changed);
    }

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
