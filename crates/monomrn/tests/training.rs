//! End-to-end tests of the training loop on a few tiny synthetic NYU scenes (`ssc_synth`, the same
//! writer `monomrn synth` uses): it learns, and resuming reproduces the uninterrupted run bit for bit.
//!
//! These live in their own test binary (a process of their own) because Burn's device RNG is global to the
//! process: the model's unit tests initialise models concurrently and would draw from the same stream.

mod common;

use std::path::Path;

use burn::prelude::*;

use common::{log_lines, short_run, write_dataset};
use monomrn::config::MonoMrnConfig;
use monomrn::train::*;

/// Burn's device RNG (seeded per step by the loop, used by init and dropout) is global to the process, so the
/// training tests of this file take turns: a concurrent run would draw from the same stream and break the
/// bit-exact comparison of `resume_continues_exactly`. (Separate processes, as in the CLI's SIGKILL test, need
/// no lock.)
static TRAINING: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn exclusive() -> std::sync::MutexGuard<'static, ()> {
    TRAINING
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// `configs/synth-tiny.toml` shrunk for tests ([`MonoMrnConfig::shrunk_for_tests`]), with `epochs` epochs.
fn tiny_config(epochs: usize) -> MonoMrnConfig {
    short_run(MonoMrnConfig::synth_tiny().shrunk_for_tests(), epochs)
}

/// [`common::options`] with a checkpoint every 3 steps as well, so that a stop can fall between two.
fn options(root: &Path, run_dir: &Path) -> TrainOptions {
    TrainOptions {
        checkpoint_every_steps: 3,
        ..common::options(root, run_dir)
    }
}

/// Training visibly learns: the mean loss of the last epoch is well below the first's, and the final output's
/// SC IoU and mIoU on the held-out scenes rise from the first validation to the last. Then the run directory
/// holds everything it should, and a second fresh start in it is refused.
#[test]
fn learns_on_synthetic_scenes() {
    let _turn = exclusive();
    let data = tempfile::tempdir().unwrap();
    write_dataset(data.path());
    let run = tempfile::tempdir().unwrap();
    let config = tiny_config(8);
    let summary = train(&config, &options(data.path(), run.path()), &mut NoEvents).unwrap();
    assert_eq!(summary.stop, StopReason::Finished);
    assert_eq!(summary.step, summary.total_steps);

    let epochs = log_lines(run.path(), "epoch");
    assert_eq!(epochs.len(), 8);
    let loss = |i: usize| epochs[i]["train_loss"].as_f64().unwrap();
    let score = |i: usize, key: &str| match key {
        "iou" => epochs[i]["val"]["final"]["completion"]["iou"]
            .as_f64()
            .unwrap(),
        _ => epochs[i]["val"]["final"]["ssc"]["miou"].as_f64().unwrap(),
    };
    eprintln!(
        "loss {:.3} -> {:.3}, SC IoU {:.3} -> {:.3}, mIoU {:.3} -> {:.3}",
        loss(0),
        loss(7),
        score(0, "iou"),
        score(7, "iou"),
        score(0, "miou"),
        score(7, "miou")
    );
    // L_scal on every output (train.scal_outputs = "sequence") falls more slowly than the CE, hence 0.85.
    assert!(loss(7) < 0.85 * loss(0), "loss {} -> {}", loss(0), loss(7));
    assert!(
        score(7, "miou") > score(0, "miou"),
        "mIoU {} -> {}",
        score(0, "miou"),
        score(7, "miou")
    );
    assert!(
        score(7, "iou") > score(0, "iou"),
        "SC IoU {} -> {}",
        score(0, "iou"),
        score(7, "iou")
    );
    assert!(score(7, "iou") > 0.2, "SC IoU {}", score(7, "iou"));

    for f in [
        LATEST_CHECKPOINT,
        BEST_CHECKPOINT,
        METRICS_LOG,
        PLOT_FILE,
        RUN_CONFIG,
        RUN_INFO,
    ] {
        assert!(run.path().join(f).is_file(), "{f} missing");
    }
    let saved = MonoMrnConfig::from_toml_str(
        &std::fs::read_to_string(run.path().join(RUN_CONFIG)).unwrap(),
    );
    assert_eq!(saved.unwrap(), config);
    let err = train(&config, &options(data.path(), run.path()), &mut NoEvents).unwrap_err();
    assert!(matches!(err, TrainError::RunExists { .. }), "{err}");
}

/// The loss of every step line of a run's `metrics.jsonl`, in order.
fn step_losses(dir: &Path) -> Vec<f64> {
    log_lines(dir, "step")
        .iter()
        .map(|v| v["loss"].as_f64().unwrap())
        .collect()
}

/// Every tensor of the model in a run's `latest.ckpt`: parameters and BatchNorm running statistics (the
/// visitor sees both).
fn checkpoint_tensors(config: &MonoMrnConfig, dir: &Path) -> Vec<f32> {
    let path = dir.join(LATEST_CHECKPOINT);
    let ckpt = Checkpoint::read(&path).unwrap();
    parameter_values(&load_model(config, &ckpt, &path, &Device::flex()).unwrap())
}

/// Stopping after 5 steps (mid-epoch, between two periodic checkpoints) and resuming gives exactly the
/// weights, optimizer state and log of the uninterrupted run.
#[test]
fn resume_continues_exactly() {
    let _turn = exclusive();
    let data = tempfile::tempdir().unwrap();
    write_dataset(data.path());
    let config = tiny_config(2);
    let full = tempfile::tempdir().unwrap();
    train(&config, &options(data.path(), full.path()), &mut NoEvents).unwrap();

    let split = tempfile::tempdir().unwrap();
    let mut first = options(data.path(), split.path());
    first.stop_after_steps = Some(5);
    let s = train(&config, &first, &mut NoEvents).unwrap();
    assert_eq!((s.stop, s.step), (StopReason::TimeBudget, 5));
    let mut second = options(data.path(), split.path());
    second.resume = true;
    let s = train(&config, &second, &mut NoEvents).unwrap();
    assert_eq!(s.step, s.total_steps);

    let a = Checkpoint::read(&full.path().join(LATEST_CHECKPOINT)).unwrap();
    let b = Checkpoint::read(&split.path().join(LATEST_CHECKPOINT)).unwrap();
    assert_eq!(a.header.step, b.header.step);
    let (wa, wb) = (
        checkpoint_tensors(&config, full.path()),
        checkpoint_tensors(&config, split.path()),
    );
    assert!(!wa.is_empty());
    assert!(wa == wb, "weights differ after resume");
    // The loss of every step after the resume depends on the restored optimizer state (AdamW moments).
    assert_eq!(step_losses(full.path()), step_losses(split.path()));

    let mut changed = config.clone();
    changed.train.lr *= 2.0;
    let err = train(&changed, &second, &mut NoEvents).unwrap_err();
    assert!(matches!(err, TrainError::ConfigChanged { .. }), "{err}");
}

/// A checkpoint written where nothing has synchronised the BatchNorm statistics (no validation set: a kill
/// after a periodic checkpoint sees the same file) holds the statistics of the step it names, so resuming from
/// it ends with every tensor, buffers included, and every step loss of the uninterrupted run.
#[test]
fn resume_without_validation_keeps_the_batchnorm_statistics() {
    let _turn = exclusive();
    let data = tempfile::tempdir().unwrap();
    write_dataset(data.path());
    let config = tiny_config(2);
    let opts = |dir: &Path| TrainOptions {
        max_val_samples: Some(0),
        checkpoint_every_steps: 0,
        ..options(data.path(), dir)
    };
    let full = tempfile::tempdir().unwrap();
    train(&config, &opts(full.path()), &mut NoEvents).unwrap();
    let split = tempfile::tempdir().unwrap();
    let first = TrainOptions {
        stop_after_steps: Some(3),
        ..opts(split.path())
    };
    assert_eq!(train(&config, &first, &mut NoEvents).unwrap().step, 3);
    let second = TrainOptions {
        resume: true,
        ..opts(split.path())
    };
    train(&config, &second, &mut NoEvents).unwrap();
    assert!(
        checkpoint_tensors(&config, full.path()) == checkpoint_tensors(&config, split.path()),
        "tensors differ after resume"
    );
    assert_eq!(step_losses(full.path()), step_losses(split.path()));
}

/// Recomputing the elementwise ops' outputs in the backward pass (`recompute`) changes where the
/// activations come from, not the arithmetic: the same steps end with the same tensors and step losses.
#[test]
fn recomputing_activations_trains_the_same_model() {
    let _turn = exclusive();
    let data = tempfile::tempdir().unwrap();
    write_dataset(data.path());
    let config = tiny_config(1);
    let run = |recompute: bool| {
        let dir = tempfile::tempdir().unwrap();
        let opts = TrainOptions {
            stop_after_steps: Some(4),
            max_val_samples: Some(0),
            recompute,
            ..options(data.path(), dir.path())
        };
        assert_eq!(train(&config, &opts, &mut NoEvents).unwrap().step, 4);
        (
            checkpoint_tensors(&config, dir.path()),
            step_losses(dir.path()),
        )
    };
    let (kept, recomputed) = (run(false), run(true));
    assert!(kept.0 == recomputed.0, "tensors differ with recompute");
    assert_eq!(kept.1, recomputed.1);
}

/// A dataset and a run directory whose names are not UTF-8 train (run.json names the data lossily) instead of
/// panicking.
#[cfg(unix)]
#[test]
fn non_utf8_paths_train() {
    use std::os::unix::ffi::OsStrExt;
    let _turn = exclusive();
    let root = tempfile::tempdir().unwrap();
    let data = root.path().join(std::ffi::OsStr::from_bytes(b"data-\xff"));
    write_dataset(&data);
    let run = root.path().join(std::ffi::OsStr::from_bytes(b"run-\xfe"));
    let opts = TrainOptions {
        stop_after_steps: Some(1),
        max_val_samples: Some(0),
        ..options(&data, &run)
    };
    let s = train(&tiny_config(1), &opts, &mut NoEvents).unwrap();
    assert_eq!(s.step, 1);
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join(RUN_INFO)).unwrap()).unwrap();
    assert!(info["data_root"].as_str().unwrap().contains("data-"));
}

/// A run directory another live process holds is refused naming it, and nothing is written into it; once the
/// holder is gone (killed), its claim is taken over and the run trains.
#[test]
fn a_held_run_directory_is_refused() {
    let _turn = exclusive();
    let data = tempfile::tempdir().unwrap();
    write_dataset(data.path());
    let run = tempfile::tempdir().unwrap();
    let mut holder = std::process::Command::new("sleep")
        .arg("30")
        .spawn()
        .unwrap();
    std::fs::write(run.path().join(LOCK_FILE), holder.id().to_string()).unwrap();
    let opts = TrainOptions {
        stop_after_steps: Some(1),
        max_val_samples: Some(0),
        ..options(data.path(), run.path())
    };
    let err = train(&tiny_config(1), &opts, &mut NoEvents).unwrap_err();
    assert!(
        matches!(err, TrainError::Locked { pid, .. } if pid == holder.id()),
        "{err}"
    );
    let left: Vec<_> = std::fs::read_dir(run.path()).unwrap().collect();
    assert_eq!(left.len(), 1, "only the holder's claim: {left:?}");
    holder.kill().unwrap();
    holder.wait().unwrap();
    assert_eq!(
        train(&tiny_config(1), &opts, &mut NoEvents).unwrap().step,
        1
    );
    assert!(
        !run.path().join(LOCK_FILE).exists(),
        "the claim is released"
    );
}

/// A fresh run loads the ImageNet encoder that `encoder.pretrained` names; a missing weights file is refused
/// before the run directory exists.
#[test]
fn fresh_run_loads_the_pretrained_encoder() {
    let _turn = exclusive();
    let data = tempfile::tempdir().unwrap();
    write_dataset(data.path());
    let run = tempfile::tempdir().unwrap();
    let run_dir = run.path().join("run");
    let mut config = tiny_config(1);
    config.encoder.pretrained = Some(run.path().join("missing-resnet.safetensors"));
    let err = train(&config, &options(data.path(), &run_dir), &mut NoEvents).unwrap_err();
    assert!(matches!(err, TrainError::Weights(_)), "{err}");
    assert!(
        err.to_string().contains("missing-resnet.safetensors"),
        "{err}"
    );
    assert!(!run_dir.exists());
}

/// A fresh run that fails before its first checkpoint (here at its first batch: every training `.bin` is cut
/// short, which only reading the sample finds) leaves no files behind, and removes the run directory it
/// created; a folder that existed before stays, empty.
#[test]
fn a_run_that_fails_before_its_first_checkpoint_leaves_nothing() {
    let _turn = exclusive();
    let data = tempfile::tempdir().unwrap();
    write_dataset(data.path());
    for entry in std::fs::read_dir(data.path().join("NYUtrain")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "bin") {
            let bytes = std::fs::read(&path).unwrap();
            std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        }
    }
    let root = tempfile::tempdir().unwrap();
    let new_dir = root.path().join("run");
    let err = train(
        &tiny_config(1),
        &options(data.path(), &new_dir),
        &mut NoEvents,
    )
    .unwrap_err();
    assert!(err.to_string().contains(".bin"), "{err}");
    assert!(!new_dir.exists(), "the run directory it created is gone");
    let err = train(
        &tiny_config(1),
        &options(data.path(), root.path()),
        &mut NoEvents,
    )
    .unwrap_err();
    assert!(err.to_string().contains(".bin"), "{err}");
    let left: Vec<_> = std::fs::read_dir(root.path()).unwrap().collect();
    assert!(left.is_empty(), "{left:?}");
    // A config kept in the run directory (`--config RUN/config.toml`) is the user's file: it stays.
    std::fs::write(
        root.path().join(RUN_CONFIG),
        tiny_config(1).to_toml_string(),
    )
    .unwrap();
    train(
        &tiny_config(1),
        &options(data.path(), root.path()),
        &mut NoEvents,
    )
    .unwrap_err();
    let left: Vec<_> = std::fs::read_dir(root.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left, vec![std::ffi::OsString::from(RUN_CONFIG)]);
}

/// A wall-time budget too short for any step still makes one, so that the run ends with a checkpoint to
/// resume from (before, it exited successfully with none).
#[test]
fn a_run_out_of_time_at_once_still_checkpoints_one_step() {
    let _turn = exclusive();
    let data = tempfile::tempdir().unwrap();
    write_dataset(data.path());
    let run = tempfile::tempdir().unwrap();
    let opts = TrainOptions {
        max_minutes: Some(1e-9),
        max_val_samples: Some(0),
        ..options(data.path(), run.path())
    };
    let s = train(&tiny_config(2), &opts, &mut NoEvents).unwrap();
    assert_eq!((s.stop, s.step), (StopReason::TimeBudget, 1));
    let ckpt = Checkpoint::read(&run.path().join(LATEST_CHECKPOINT)).unwrap();
    assert_eq!(ckpt.header.step, 1);
}
