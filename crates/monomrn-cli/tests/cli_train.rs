//! `monomrn train` and `monomrn eval` end to end on tiny synthetic NYU scenes: the JSON reports, SIGKILL at
//! two points then `--resume` (nothing lost but the unfinished steps: the result equals an uninterrupted run),
//! and refusal of corrupted or truncated checkpoints.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use burn::prelude::Device;
use monomrn::config::MonoMrnConfig;
mod common;

use common::{assert_success, monomrn, tiny_nyu_setup};
use monomrn::train::{Checkpoint, LATEST_CHECKPOINT, METRICS_LOG, load_model, parameter_values};

fn train_cmd(config: &Path, data: &Path, out: &Path) -> Command {
    let mut cmd = monomrn();
    cmd.arg("train")
        .arg("--config")
        .arg(config)
        .arg("--data")
        .arg(data)
        .arg("--out")
        .arg(out);
    cmd.args(["--checkpoint-every", "2", "--quiet"]);
    cmd
}

fn step_losses(run: &Path) -> Vec<(u64, f64)> {
    std::fs::read_to_string(run.join(METRICS_LOG))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["type"] == "step")
        .map(|v| (v["step"].as_u64().unwrap(), v["loss"].as_f64().unwrap()))
        .collect()
}

fn weights(run: &Path, config: &Path) -> Vec<f32> {
    let c = MonoMrnConfig::load(config).unwrap();
    let path = run.join(LATEST_CHECKPOINT);
    let ckpt = Checkpoint::read(&path).unwrap();
    parameter_values(&load_model(&c, &ckpt, &path, &Device::flex()).unwrap())
}

/// With `RAYON_NUM_THREADS=1` the command holds the pool's one worker while it waits for the next batch, whose
/// loading jobs queue on that same pool: `train` and `eval` still finish (the waiting worker runs them).
#[test]
fn one_thread_pool_trains_and_evaluates() {
    let dir = tempfile::tempdir().unwrap();
    let (data, config) = tiny_nyu_setup(dir.path(), 5, 1);
    let run = dir.path().join("run");
    // Killed after 120 s: a hang fails the test instead of stalling the suite.
    let finishes = |cmd: Command| {
        assert_cmd::Command::from_std(cmd)
            .env("RAYON_NUM_THREADS", "1")
            .timeout(Duration::from_secs(120))
            .assert()
            .success();
    };
    finishes(train_cmd(&config, &data, &run));
    let mut eval = monomrn();
    eval.args(["eval", "--split", "test", "--checkpoint"])
        .arg(&run)
        .arg("--data")
        .arg(&data);
    finishes(eval);
}

/// `synth --camera random --appearance random`, then training and evaluation on those scenes: images of other
/// sizes and cameras go through the loader's fit to the model's input, and the run finishes with finite losses.
#[test]
fn trains_on_random_cameras() {
    let dir = tempfile::tempdir().unwrap();
    let (_, config) = tiny_nyu_setup(dir.path(), 1, 1);
    let data = dir.path().join("random");
    let out = monomrn()
        .args([
            "synth",
            "--kind",
            "nyu",
            "--seed",
            "3",
            "--scale",
            "0.125",
            "--scenes",
            "5",
            "--camera",
            "random",
            "--appearance",
            "random",
            "--out",
        ])
        .arg(&data)
        .output()
        .unwrap();
    assert_success(&out);
    assert!(data.join("NYUtrain/NYU0001_0000_camera.txt").is_file());
    let run = dir.path().join("run");
    let summary = dir.path().join("train.json");
    let out = train_cmd(&config, &data, &run)
        .arg("--json")
        .arg(&summary)
        .output()
        .unwrap();
    assert_success(&out);
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert_eq!(s["stop"], "finished");
    let losses = step_losses(&run);
    assert!(
        !losses.is_empty() && losses.iter().all(|(_, l)| l.is_finite()),
        "{losses:?}"
    );
    let out = monomrn()
        .args(["eval", "--split", "test", "--checkpoint"])
        .arg(&run)
        .arg("--data")
        .arg(&data)
        .output()
        .unwrap();
    assert_success(&out);
}

#[test]
fn train_then_eval_writes_reports() {
    let dir = tempfile::tempdir().unwrap();
    let (data, config) = tiny_nyu_setup(dir.path(), 10, 2);
    let run = dir.path().join("run");
    let summary = dir.path().join("train.json");
    let ok = train_cmd(&config, &data, &run)
        .arg("--json")
        .arg(&summary)
        .status()
        .unwrap();
    assert!(ok.success());
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert_eq!(s["stop"], "finished");
    assert_eq!(s["step"], s["total_steps"]);
    for f in [
        "config.toml",
        "run.json",
        "metrics.jsonl",
        "plot.png",
        "latest.ckpt",
        "best.ckpt",
    ] {
        assert!(run.join(f).is_file(), "{f}");
    }
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("run.json")).unwrap()).unwrap();
    assert_eq!(info["burn_version"], "0.22.1");

    let report = dir.path().join("eval.json");
    let out = monomrn()
        .args(["eval", "--split", "test", "--checkpoint"])
        .arg(&run)
        .arg("--data")
        .arg(&data)
        .arg("--json")
        .arg(&report)
        .output()
        .unwrap();
    assert_success(&out);
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        table.contains("coarse") && table.contains("mIoU") && table.contains("chair"),
        "{table}"
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["samples"], 2);
    assert!(r["fps"].as_f64().unwrap() > 0.0);
    for out in ["coarse", "final"] {
        assert_eq!(r[out]["ssc"]["iou"].as_array().unwrap().len(), 12);
        let iou = r[out]["completion"]["iou"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&iou));
    }
    // The masks' statistics: m0, one entry per MRN step (2 in the tiny config), and m_N.
    let mask = &r["mask"];
    assert_mask_quality(&mask["m0"]);
    assert_mask_quality(&mask["final"]);
    let steps = mask["steps"].as_array().unwrap();
    assert_eq!(steps.len(), 2, "{mask}");
    assert_eq!(
        steps[0]["coverage"], mask["m0"]["coverage"],
        "step 1 runs on m0"
    );
    for s in steps {
        assert_mask_quality(s);
        let (macs, dense) = (
            s["macs"].as_f64().unwrap(),
            s["dense_macs"].as_f64().unwrap(),
        );
        assert!(dense > 0.0 && macs <= dense, "{s}");
        assert!(s["candidate_outputs"].as_f64().unwrap() >= s["active"].as_f64().unwrap());
    }
    assert_eq!(r["initial_mask"], "predicted");
    assert!(
        table.contains("masks (model grid)") && table.contains("step 1"),
        "{table}"
    );
    // Every step line of metrics.jsonl carries the batch's mask statistics too.
    let log = std::fs::read_to_string(run.join(METRICS_LOG)).unwrap();
    for line in log
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
    {
        if line["type"] == "step" {
            assert_mask_quality(&line["mask"]["m0"]);
            assert_eq!(line["mask"]["steps"].as_array().unwrap().len(), 2);
        } else if line["val"].is_object() {
            assert_mask_quality(&line["val"]["mask"]["m0"]);
        }
    }

    // The oracle m0 is the ground-truth occupancy: its precision and recall are 1.
    let oracle = dir.path().join("oracle.json");
    let out = monomrn()
        .args(["eval", "--split", "test", "--oracle-mask", "--checkpoint"])
        .arg(&run)
        .arg("--data")
        .arg(&data)
        .arg("--json")
        .arg(&oracle)
        .output()
        .unwrap();
    common::assert_success(&out);
    let o: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&oracle).unwrap()).unwrap();
    assert_eq!(o["initial_mask"], "oracle");
    assert_eq!(o["mask"]["m0"]["precision"], 1.0);
    assert_eq!(o["mask"]["m0"]["recall"], 1.0);
    assert_eq!(
        o["coarse"], r["coarse"],
        "the coarse stage does not see the mask"
    );
}

/// A mask entry: coverage, precision, recall and IoU, all fractions.
fn assert_mask_quality(v: &serde_json::Value) {
    for key in ["coverage", "precision", "recall", "iou"] {
        let x = v[key].as_f64().unwrap_or_else(|| panic!("{key} in {v}"));
        assert!((0.0..=1.0).contains(&x), "{key} = {x}");
    }
}

/// Every line of `metrics.jsonl` without its timings (the only fields that differ between two runs).
fn log_lines(run: &Path) -> Vec<serde_json::Value> {
    fn drop_timings(v: &mut serde_json::Value) {
        if let Some(map) = v.as_object_mut() {
            map.remove("samples_per_s");
            map.remove("fps");
            map.values_mut().for_each(drop_timings);
        }
    }
    std::fs::read_to_string(run.join(METRICS_LOG))
        .unwrap_or_default()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            drop_timings(&mut v);
            v
        })
        .collect()
}

/// SIGKILL twice, mid-epoch in the first epoch and again two epoch ends later, each time followed by
/// `--resume`: the run ends with every tensor (weights and BatchNorm statistics) and every `metrics.jsonl`
/// line (steps and validations, timings aside) of an uninterrupted run.
#[test]
fn sigkill_then_resume_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (data, config) = tiny_nyu_setup(dir.path(), 10, 4);
    let full = dir.path().join("full");
    assert!(train_cmd(&config, &data, &full).status().unwrap().success());

    let run = dir.path().join("killed");
    // 16 steps in all (8 training scenes, batches of 2, 4 epochs).
    for (kill_at, resume) in [(3, false), (10, true)] {
        let mut cmd = train_cmd(&config, &data, &run);
        if resume {
            cmd.arg("--resume");
        }
        let mut child = cmd.spawn().unwrap();
        let t0 = Instant::now();
        while step_losses(&run).len() < kill_at {
            assert!(
                t0.elapsed() < Duration::from_secs(300),
                "training made no progress"
            );
            assert!(
                child.try_wait().unwrap().is_none(),
                "training ended before the kill"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        child.kill().unwrap(); // SIGKILL on Unix
        child.wait().unwrap();
        let ckpt = Checkpoint::read(&run.join(LATEST_CHECKPOINT)).unwrap();
        assert!(
            ckpt.header.step >= kill_at as u64 - 2 && !ckpt.header.finished,
            "{:?}",
            ckpt.header
        );
    }
    let ok = train_cmd(&config, &data, &run)
        .arg("--resume")
        .status()
        .unwrap();
    assert!(ok.success());
    assert_eq!(step_losses(&run), step_losses(&full));
    assert!(log_lines(&full).iter().any(|v| v["type"] == "epoch"));
    let (resumed, uninterrupted) = (log_lines(&run), log_lines(&full));
    assert_eq!(resumed.len(), uninterrupted.len());
    for (a, b) in resumed.iter().zip(&uninterrupted) {
        assert!(a == b, "metrics.jsonl differs:\n{a}\n{b}");
    }
    assert!(
        weights(&run, &config) == weights(&full, &config),
        "tensors differ after two kills and resumes"
    );
}

#[test]
fn corrupted_or_truncated_checkpoints_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (data, config) = tiny_nyu_setup(dir.path(), 10, 1);
    let run = dir.path().join("run");
    assert!(train_cmd(&config, &data, &run).status().unwrap().success());
    let latest = run.join(LATEST_CHECKPOINT);
    let bytes = std::fs::read(&latest).unwrap();

    let truncated = dir.path().join("truncated.ckpt");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let mut corrupted_bytes = bytes.clone();
    let mid = bytes.len() / 2;
    corrupted_bytes[mid] ^= 0xff;
    let corrupted = dir.path().join("corrupted.ckpt");
    std::fs::write(&corrupted, &corrupted_bytes).unwrap();
    for (path, word) in [(&truncated, "truncated"), (&corrupted, "corrupted")] {
        let out = monomrn()
            .args(["eval", "--checkpoint"])
            .arg(path)
            .arg("--data")
            .arg(&data)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(1));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(word) && err.contains(&*path.to_string_lossy()),
            "{err}"
        );
        assert_eq!(err.lines().count(), 1, "{err}");
    }
    // Resuming from a damaged latest.ckpt is refused too, and leaves it untouched.
    std::fs::write(&latest, &corrupted_bytes).unwrap();
    let out = train_cmd(&config, &data, &run)
        .arg("--resume")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("corrupted"));
    assert_eq!(std::fs::read(&latest).unwrap(), corrupted_bytes);
}

/// `--set` switches MonoScene's frustum loss on and the scene-class affinity loss off: every step logs a
/// positive frustum term, no affinity term, and a total that is the sum of the logged terms.
#[test]
fn set_switches_the_frustum_and_affinity_losses() {
    let dir = tempfile::tempdir().unwrap();
    let (data, config) = tiny_nyu_setup(dir.path(), 10, 1);
    let run = dir.path().join("run");
    let out = train_cmd(&config, &data, &run)
        .args(["--max-train-samples", "4", "--max-val-samples", "0"])
        .args([
            "--set",
            "train.frustum_loss=true",
            "--set",
            "train.frustum_size=4",
        ])
        .args([
            "--set",
            "train.scal_loss=false",
            "--set",
            "train.scal_outputs=",
        ])
        .output()
        .unwrap();
    common::assert_success(&out);
    assert!(
        !run.join("best.ckpt").exists(),
        "no validation, no best checkpoint"
    );
    let steps: Vec<serde_json::Value> = std::fs::read_to_string(run.join(METRICS_LOG))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v["type"] == "step")
        .collect();
    assert_eq!(steps.len(), 2);
    for s in &steps {
        let frustum = s["loss_frustum"].as_f64().unwrap();
        assert!(frustum.is_finite() && frustum > 0.0, "{s}");
        assert!(s["loss_scal"].is_null(), "{s}");
        let sum = s["loss_mssc"].as_f64().unwrap() + s["loss_mask"].as_f64().unwrap() + frustum;
        let total = s["loss"].as_f64().unwrap();
        assert!(
            (total - sum).abs() <= 1e-5 * total.abs(),
            "{total} vs {sum}"
        );
    }
    let saved = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(saved.contains("frustum_loss = true") && saved.contains("scal_loss = false"));
}
