//! The depth stage end to end on tiny synthetic NYU scenes: `train-depth` learns depth and records its
//! validation metrics; a scene run starts from it, takes its RMS as δ, keeps it frozen and carries it, so that
//! the scene checkpoint predicts from the image alone.

use std::path::Path;

use burn::prelude::*;

use monomrn::config::{DepthSource, MonoMrnConfig};
use monomrn::train::*;

/// Scenes rendered at 1/8 of NYU's 640x480 (80x60); indices 4 and 9 go to `NYUtest`.
const SCENES: u64 = 10;

fn write_dataset(root: &Path) {
    for i in 0..SCENES {
        let sample = ssc_synth::dataset::nyu_sample(7, i, 0.125);
        ssc_synth::dataset::write_nyu(root, i, &sample).unwrap();
    }
}

/// `configs/synth-tiny-rgb.toml` shrunk for tests (the depth stage on the 80x60 image without pooling).
fn rgb_config(epochs: usize) -> MonoMrnConfig {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/synth-tiny-rgb.toml"
    );
    let mut c = MonoMrnConfig::load(Path::new(path))
        .unwrap()
        .shrunk_for_tests();
    let e = c.depth.encoder.as_mut().unwrap();
    e.input_downsample = 1;
    e.base_width = 8;
    e.feature_channels = 8;
    c.train.epochs = epochs;
    c.train.batch_size = 2;
    c.train.lr = 5e-3;
    c.validate().unwrap();
    c
}

fn options(root: &Path, run_dir: &Path) -> TrainOptions {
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
        run_info: RunInfo::default(),
        bad_scenes: monomrn::data::BadScenes::Refuse,
    }
}

fn epoch_lines(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join(METRICS_LOG))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v["type"] == "epoch")
        .collect()
}

fn stage_values(model: &monomrn::model::MonoMrn) -> Vec<f32> {
    struct Collect(Vec<f32>);
    impl burn::module::ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            let data = param.val().into_data().convert::<f32>();
            self.0.extend(data.iter::<f32>());
        }
    }
    let mut c = Collect(Vec::new());
    model.coarse.depth_stage.as_ref().unwrap().visit(&mut c);
    c.0
}

#[test]
fn depth_stage_trains_then_feeds_the_scene_model() {
    let data = tempfile::tempdir().unwrap();
    write_dataset(data.path());

    // 1. The depth stage alone: its validation RMS falls and is recorded in the checkpoint.
    let depth_run = tempfile::tempdir().unwrap();
    let config = rgb_config(6);
    let summary = train_for(
        Objective::Depth,
        &config,
        &options(data.path(), depth_run.path()),
        &mut NoEvents,
    )
    .unwrap();
    assert_eq!(summary.stop, StopReason::Finished);
    let epochs = epoch_lines(depth_run.path());
    let rms = |v: &serde_json::Value| v["depth_val"]["rmse"].as_f64().unwrap();
    let (first, last) = (rms(&epochs[0]), rms(epochs.last().unwrap()));
    assert!(last < 0.8 * first, "validation RMS {first} -> {last}");
    let steps: Vec<serde_json::Value> = std::fs::read_to_string(depth_run.path().join(METRICS_LOG))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v["type"] == "step")
        .collect();
    assert!(
        steps
            .iter()
            .all(|s| s["loss_mssc"].is_null() && s["loss_depth"].is_f64())
    );
    let latest = depth_run.path().join(LATEST_CHECKPOINT);
    let recorded = Checkpoint::read(&latest).unwrap().header.depth_val.unwrap();
    assert_eq!(recorded.rmse, last);

    // 2. A scene model without `depth.stage` is refused with the field named.
    let scene_run = tempfile::tempdir().unwrap();
    let mut scene = rgb_config(1);
    let e = train(
        &scene,
        &options(data.path(), scene_run.path()),
        &mut NoEvents,
    )
    .unwrap_err();
    assert!(e.to_string().contains("depth.stage"), "{e}");

    // 3. With it: δ is the stage's RMS, the stage stays as trained, and the scene checkpoint carries it.
    scene.depth.stage = Some(latest.clone());
    train(
        &scene,
        &options(data.path(), scene_run.path()),
        &mut NoEvents,
    )
    .unwrap();
    let (trained, trained_config, _) =
        load_checkpoint(&scene_run.path().join(LATEST_CHECKPOINT), &Device::flex()).unwrap();
    assert_eq!(trained_config.depth.source, DepthSource::Stage);
    assert_eq!(trained_config.depth.rms_error_m, last as f32);
    let (stage_model, _, _) = load_checkpoint(&latest, &Device::flex()).unwrap();
    assert_eq!(stage_values(&trained), stage_values(&stage_model));

    // 4. Its validation reports the predicted depth against the maps, as the depth run measured it.
    let val = epoch_lines(scene_run.path())
        .last()
        .unwrap()
        .get("val")
        .cloned()
        .unwrap();
    let d = val["depth"]["rmse"].as_f64().unwrap();
    assert!((d - last).abs() < 1e-6, "{d} vs {last}");

    // 5. A stage whose network differs from the config's is refused.
    let mut other = scene.clone();
    other.depth.encoder.as_mut().unwrap().base_width = 4;
    let run = tempfile::tempdir().unwrap();
    let e = train(&other, &options(data.path(), run.path()), &mut NoEvents).unwrap_err();
    assert!(e.to_string().contains("differ"), "{e}");
}

/// `train-depth` of a config whose depth comes from a file is refused.
#[test]
fn train_depth_needs_a_stage() {
    let mut c = MonoMrnConfig::synth_tiny().shrunk_for_tests();
    c.depth.source = DepthSource::File;
    let run = tempfile::tempdir().unwrap();
    let e = train_for(
        Objective::Depth,
        &c,
        &options(run.path(), &run.path().join("r")),
        &mut NoEvents,
    )
    .unwrap_err();
    assert!(e.to_string().contains("depth.source"), "{e}");
}
