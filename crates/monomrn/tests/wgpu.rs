//! The whole model on Burn's wgpu backend against Flex: every output, mask and loss term of a forward pass,
//! every parameter's gradient, and a few training steps. Built with `--features wgpu`; CI runs it on Mesa's
//! lavapipe (Vulkan on the CPU, `scripts/install-lavapipe.sh`), where it takes about a minute.
//!
//! On wgpu the sparse convolutions, the fused class statistics of the losses and the arg-max upsampling take
//! their composed paths (Burn ops), so these tests compare two implementations as well as two backends.
//!
//! Tolerances (relative to the largest magnitude of the compared tensor): outputs and losses 1e-4, gradients
//! 1e-2 ([`GRADIENT_TOLERANCE`]); training losses 1 % after three AdamW steps.
//! Masks are decisions on those outputs and must be identical.
#![cfg(feature = "wgpu")]

use std::path::Path;

use burn::prelude::*;

use monomrn::compute::Compute;
use monomrn::config::{GruKind, MonoMrnConfig, ProjectionKind};
use monomrn::data::{HostBatch, Split, SscDataset};
use monomrn::loss::{GridOccupancy, MaskTarget, SequenceLossConfig, SscTarget, monomrn_loss};
use monomrn::model::cost::for_each_trainable;
use monomrn::model::{ForwardOptions, MonoMrn};
use monomrn::train::{METRICS_LOG, NoEvents, RunInfo, TrainOptions, train};

/// Burn's device RNG is global to the process: the tests take turns so that each draws the same numbers.
static TURN: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn exclusive() -> std::sync::MutexGuard<'static, ()> {
    TURN.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn gpu() -> Device {
    Compute::Wgpu
        .open()
        .unwrap_or_else(|e| panic!("{e}"))
        .device
}

fn write_dataset(root: &Path, scenes: u64) {
    for i in 0..scenes {
        let sample = ssc_synth::dataset::nyu_sample(7, i, 0.125);
        ssc_synth::dataset::write_nyu(root, i, &sample).unwrap();
    }
}

/// `synth-tiny.toml` at test size, without the mask updater's dropout (each backend's RNG draws its own).
fn config() -> MonoMrnConfig {
    let mut c = MonoMrnConfig::synth_tiny().shrunk_for_tests();
    c.mask.dropout = 0.0;
    c.train.batch_size = 2;
    c.validate().unwrap();
    c
}

/// Largest |a - b| over the largest |a| (at least 1e-6).
fn relative_error(a: &[f32], b: &[f32]) -> f32 {
    relative_error_above(a, b, 1e-6)
}

/// Largest |a - b| over the largest |a|, or over `floor` when that is larger.
fn relative_error_above(a: &[f32], b: &[f32], floor: f32) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = a.iter().fold(floor, |m, v| m.max(v.abs()));
    a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs())) / scale
}

fn floats<const D: usize>(t: &Tensor<D>) -> Vec<f32> {
    t.clone()
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap()
}

/// What one forward + backward pass produced, on the host.
struct Pass {
    logits: Vec<Vec<f32>>,
    mask_logits: Vec<Vec<f32>>,
    masks: Vec<Vec<bool>>,
    losses: Vec<(&'static str, f32)>,
    grads: Vec<(String, Vec<f32>)>,
}

fn pass(model: &MonoMrn, config: &MonoMrnConfig, host: &HostBatch, device: &Device) -> Pass {
    let device = device.clone().autodiff();
    let model = model.clone().fork(&device);
    let out = model.forward(&host.to_scene_batch(&device), ForwardOptions::model_grid());
    let target =
        SscTarget::from_labels(&host.labels, host.label_dims, config.dataset.num_classes).unwrap();
    let occupancy =
        GridOccupancy::from_labels(&host.labels, host.label_dims, config.grid.eval_upsample)
            .unwrap();
    let mask_target = MaskTarget::from_occupancy(&occupancy, &device);
    let losses = monomrn_loss(
        &out,
        &target,
        Some(&mask_target),
        None,
        &SequenceLossConfig::from_config(config),
    )
    .unwrap();
    let scalar = |t: &Tensor<1>| t.clone().into_scalar::<f32>();
    let mut terms = vec![
        ("total", scalar(&losses.total)),
        ("mssc", scalar(&losses.mssc)),
    ];
    terms.extend(losses.mask.as_ref().map(|t| ("mask", scalar(t))));
    terms.extend(losses.scal.as_ref().map(|t| ("scal", scalar(t))));
    let grads = losses.total.backward();
    let mut parameter_grads = Vec::new();
    for_each_trainable(&model, |path, t| {
        if let Some(g) = t.grad_values(&grads) {
            parameter_grads.push((path.to_string(), g));
        }
    });
    Pass {
        logits: out.logits.iter().map(floats).collect(),
        mask_logits: out.mask_logits.iter().map(floats).collect(),
        masks: out.masks.iter().map(ssc_sparse::host_bools).collect(),
        losses: terms,
        grads: parameter_grads,
    }
}

/// Gradients pass back through the whole network and its batch norms, which amplify the reordered f32 sums;
/// measured on lavapipe: at most 4.8e-3 (the coarse network's transposed convolution), so 1e-2.
const GRADIENT_TOLERANCE: f32 = 1e-2;

fn assert_close(what: &str, want: &[f32], got: &[f32], tolerance: f32) {
    let e = relative_error(want, got);
    assert!(e < tolerance, "{what}: relative error {e} > {tolerance}");
}

/// Forward and backward of the whole model on wgpu equal Flex's for the default model (masked-sparse GRU, distance
/// attention projection, top-K mask updates) and the variants that take other code paths: the dense GRU, the
/// sight and surface projections, and m0 from the mask updater (mask initialisation off).
#[test]
fn whole_model_matches_flex_forward_and_backward() {
    let _turn = exclusive();
    let data = tempfile::tempdir().unwrap();
    write_dataset(data.path(), 2);
    let gpu = gpu();
    type Edit = fn(&mut MonoMrnConfig);
    let variants: [(&str, Edit); 5] = [
        ("default", |_| {}),
        ("dense GRU", |c| c.mrn.gru = GruKind::Dense),
        ("sight projection", |c| {
            c.projection.mrn = ProjectionKind::Sight
        }),
        ("surface projection", |c| {
            c.projection.mrn = ProjectionKind::Surface
        }),
        ("no mask init", |c| c.mask.init = false),
    ];
    for (name, edit) in variants {
        let mut c = config();
        edit(&mut c);
        let c = c.without_ineffective_keys();
        c.validate().unwrap();
        let dataset = SscDataset::open(data.path(), &c, Split::Train).unwrap();
        let samples = (0..2).map(|i| dataset.load(i, None).unwrap()).collect();
        let host = HostBatch::collate(samples, c.grid.eval_dims());
        let init = Device::flex().autodiff();
        init.seed(11);
        let model = MonoMrn::init(&c, &init);
        let want = pass(&model, &c, &host, &Device::flex());
        let got = pass(&model, &c, &host, &gpu);
        assert_eq!(want.masks, got.masks, "{name}: masks");
        for (i, (w, g)) in want.logits.iter().zip(&got.logits).enumerate() {
            assert_close(&format!("{name}: y{i}"), w, g, 1e-4);
        }
        for (i, (w, g)) in want.mask_logits.iter().zip(&got.mask_logits).enumerate() {
            assert_close(&format!("{name}: mask logits {i}"), w, g, 1e-4);
        }
        assert_eq!(want.losses.len(), got.losses.len(), "{name}: loss terms");
        for ((term, w), (_, g)) in want.losses.iter().zip(&got.losses) {
            assert_close(&format!("{name}: loss {term}"), &[*w], &[*g], 1e-4);
        }
        assert_eq!(
            want.grads.len(),
            got.grads.len(),
            "{name}: parameters with a gradient"
        );
        assert!(
            want.grads.len() > 50,
            "{name}: {} gradients",
            want.grads.len()
        );
        // A tensor whose gradient is tiny next to the model's (a conv bias ahead of a batch norm, whose true
        // gradient is 0) is compared at a scale of 1 % of the model's largest gradient.
        let floor = 0.01
            * want
                .grads
                .iter()
                .flat_map(|(_, g)| g)
                .fold(0f32, |m, v| m.max(v.abs()));
        let (worst, path) = want
            .grads
            .iter()
            .zip(&got.grads)
            .map(|((path, w), (_, g))| (relative_error_above(w, g, floor), path))
            .fold((0f32, ""), |m, (e, p)| if e > m.0 { (e, p) } else { m });
        eprintln!("{name}: largest gradient error {worst:.2e} ({path})");
        assert!(
            worst < GRADIENT_TOLERANCE,
            "{name}: gradient of {path}: relative error {worst}"
        );
    }
}

/// Three training steps on wgpu track Flex's: the same initial weights (drawn on the CPU for every device),
/// the same batches, losses within 1 % at every step.
#[test]
fn training_steps_track_flex() {
    let _turn = exclusive();
    let data = tempfile::tempdir().unwrap();
    write_dataset(data.path(), 10);
    let c = config();
    let mut losses = Vec::new();
    for device in [Device::flex(), gpu()] {
        let run = tempfile::tempdir().unwrap();
        let options = TrainOptions {
            data_root: data.path().to_path_buf(),
            run_dir: run.path().to_path_buf(),
            resume: false,
            max_minutes: None,
            checkpoint_every_steps: 100,
            max_train_samples: None,
            max_val_samples: Some(0),
            stop_after_steps: Some(3),
            device,
            recompute: false,
            run_info: RunInfo::default(),
            bad_scenes: monomrn::data::BadScenes::Refuse,
        };
        train(&c, &options, &mut NoEvents).unwrap();
        let log = std::fs::read_to_string(run.path().join(METRICS_LOG)).unwrap();
        let steps: Vec<f64> = log
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
            .filter(|v| v["type"] == "step")
            .map(|v| v["loss"].as_f64().unwrap())
            .collect();
        assert_eq!(steps.len(), 3);
        losses.push(steps);
    }
    for (step, (w, g)) in losses[0].iter().zip(&losses[1]).enumerate() {
        let e = (w - g).abs() / w.abs();
        assert!(e < 0.01, "step {}: flex {w}, wgpu {g}", step + 1);
    }
}
