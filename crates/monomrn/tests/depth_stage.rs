//! The depth stage end to end on tiny synthetic NYU scenes: `train-depth` learns depth and records its
//! validation metrics; a scene run starts from it, takes its RMS as δ, keeps it frozen and carries it, so that
//! the scene checkpoint predicts from the image alone.

mod common;

use std::path::Path;

use burn::prelude::*;

use common::{log_lines, options, short_run, write_dataset};
use monomrn::config::{DepthSource, MonoMrnConfig};
use monomrn::model::MonoMrn;
use monomrn::train::*;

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
    short_run(c, epochs)
}

/// Trains `config`'s depth stage on `data` to the end: its run directory and last validation RMS, checked to
/// have fallen below 0.8 of the first.
fn train_stage(config: &MonoMrnConfig, data: &Path) -> (tempfile::TempDir, f64) {
    let run = tempfile::tempdir().unwrap();
    let summary = train_for(
        Objective::Depth,
        config,
        &options(data, run.path()),
        &mut NoEvents,
    )
    .unwrap();
    assert_eq!(summary.stop, StopReason::Finished);
    let epochs = log_lines(run.path(), "epoch");
    let rms = |v: &serde_json::Value| v["depth_val"]["rmse"].as_f64().unwrap();
    let (first, last) = (rms(&epochs[0]), rms(epochs.last().unwrap()));
    assert!(last < 0.8 * first, "validation RMS {first} -> {last}");
    (run, last)
}

/// Trains the scene model `scene` on `data` into `run`, and loads what it wrote.
fn train_scene(scene: &MonoMrnConfig, data: &Path, run: &Path) -> (MonoMrn, MonoMrnConfig) {
    train(scene, &options(data, run), &mut NoEvents).unwrap();
    let (model, config, _) =
        load_checkpoint(&run.join(LATEST_CHECKPOINT), &Device::flex()).unwrap();
    (model, config)
}

#[test]
fn depth_stage_trains_then_feeds_the_scene_model() {
    let data = tempfile::tempdir().unwrap();
    write_dataset(data.path());

    // 1. The depth stage alone: its validation RMS falls and is recorded in the checkpoint.
    let (depth_run, last) = train_stage(&rgb_config(6), data.path());
    assert!(
        log_lines(depth_run.path(), "step")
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
    let (trained, trained_config) = train_scene(&scene, data.path(), scene_run.path());
    assert_eq!(trained_config.depth.source, DepthSource::Stage);
    assert_eq!(trained_config.depth.rms_error_m, last as f32);
    let (stage_model, _, _) = load_checkpoint(&latest, &Device::flex()).unwrap();
    let stage = |model: &MonoMrn| parameter_values(model.coarse.depth_stage.as_ref().unwrap());
    assert_eq!(stage(&trained), stage(&stage_model));
    // The preset's stage reads the camera's rays: RGB and two rays into its stem.
    let carried = trained.coarse.depth_stage.as_ref().unwrap();
    assert!(carried.camera_rays && trained_config.depth.camera_rays);
    assert_eq!(carried.encoder.backbone.conv1.weight.dims()[1], 5);

    // 4. Its validation reports the predicted depth against the maps, as the depth run measured it.
    let val = log_lines(scene_run.path(), "epoch")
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
    // So is one that reads the camera's rays when the config's does not, and the other way round.
    let mut rays = scene.clone();
    rays.depth.camera_rays = !scene.depth.camera_rays;
    let run = tempfile::tempdir().unwrap();
    let e = train(&rays, &options(data.path(), run.path()), &mut NoEvents).unwrap_err();
    assert!(e.to_string().contains("camera_rays"), "{e}");
}

/// A stage without the camera's rays (`depth.camera_rays = false`, the depth stages before the switch): its
/// stem reads RGB alone, it learns, and the scene model it feeds carries it with the switch off.
#[test]
fn a_stage_without_the_rays_trains_and_is_carried() {
    let data = tempfile::tempdir().unwrap();
    write_dataset(data.path());
    let mut config = rgb_config(6);
    config.depth.camera_rays = false;
    let (depth_run, _) = train_stage(&config, data.path());
    let mut scene = rgb_config(1);
    scene.depth.camera_rays = false;
    scene.depth.stage = Some(depth_run.path().join(LATEST_CHECKPOINT));
    let scene_run = tempfile::tempdir().unwrap();
    let (trained, trained_config) = train_scene(&scene, data.path(), scene_run.path());
    assert!(!trained_config.depth.camera_rays);
    let stage = trained.coarse.depth_stage.as_ref().unwrap();
    assert!(!stage.camera_rays);
    assert_eq!(stage.encoder.backbone.conv1.weight.dims()[1], 3, "RGB only");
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
