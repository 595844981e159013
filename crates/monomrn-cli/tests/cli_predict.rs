//! `monomrn predict` end to end: SemanticKITTI's submission layout for the hidden test sequences and the
//! validation sequence, NYU's per-scene `.npy`; `score` on the predictions equals `eval`; reruns skip what is
//! done; a bad frame is reported and the others are written.

mod common;

use std::path::{Path, PathBuf};

use burn::prelude::Device;
use common::{assert_success, monomrn, tiny_nyu_setup};
use monomrn::config::MonoMrnConfig;
use monomrn::infer::inference_checkpoint;
use monomrn::model::MonoMrn;

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// `eval --json` and `score --json` of the same predictions: SC IoU and mIoU, coarse aside.
fn eval_and_score(
    checkpoint: &Path,
    data: &Path,
    split: &str,
    dataset: &str,
    pred: &Path,
    gt: &Path,
    dir: &Path,
) -> ((f64, f64), (f64, f64)) {
    let (e, s) = (dir.join("eval.json"), dir.join("score.json"));
    let o = monomrn()
        .args(["eval", "--checkpoint"])
        .arg(checkpoint)
        .arg("--data")
        .arg(data)
        .args(["--split", split, "--json"])
        .arg(&e)
        .output()
        .unwrap();
    assert_success(&o);
    let o = monomrn()
        .args(["score", "--dataset", dataset, "--pred"])
        .arg(pred)
        .arg("--gt")
        .arg(gt)
        .arg("--json")
        .arg(&s)
        .output()
        .unwrap();
    assert_success(&o);
    let (e, s) = (json(&e), json(&s));
    let pick = |v: &serde_json::Value| {
        (
            v["completion"]["iou"].as_f64().unwrap(),
            v["ssc"]["miou"].as_f64().unwrap(),
        )
    };
    (pick(&e["final"]), pick(&s))
}

fn predict(checkpoint: &Path, data: &Path, split: &str, out: &Path) -> std::process::Output {
    monomrn()
        .args(["predict", "--checkpoint"])
        .arg(checkpoint)
        .arg("--data")
        .arg(data)
        .args(["--split", split, "--out"])
        .arg(out)
        .output()
        .unwrap()
}

/// NYU: one `.npy` and one `.scene.json` per test scene; `score` against the scenes' targets gives `eval`'s
/// numbers; a rerun writes nothing; a scene whose image is broken is reported by name, exit 1, and the others
/// are written.
#[test]
fn nyu_predictions_score_as_eval_does() {
    let dir = tempfile::tempdir().unwrap();
    let (data, config) = tiny_nyu_setup(dir.path(), 10, 1);
    let ckpt = dir.path().join("model.ckpt");
    let config = MonoMrnConfig::load(&config).unwrap();
    let model = MonoMrn::init(&config, &Device::flex());
    inference_checkpoint(&model, &config)
        .unwrap()
        .write(&ckpt)
        .unwrap();
    let out = dir.path().join("preds");
    let o = predict(&ckpt, &data, "test", &out);
    assert_success(&o);
    let gt = dir.path().join("gt");
    std::fs::create_dir(&gt).unwrap();
    for name in ["NYU0005_0000", "NYU0010_0000"] {
        let a = ssc_core::npy::read_labels(&out.join(format!("{name}.npy"))).unwrap();
        assert_eq!(a.shape, vec![30, 18, 30]);
        let scene = json(&out.join(format!("{name}.scene.json")));
        assert_eq!(scene["dims"], serde_json::json!([30, 18, 30]));
        let volume =
            ssc_core::nyu::read_bin(&data.join("NYUtest").join(format!("{name}.bin"))).unwrap();
        let (target, _) = ssc_core::nyu::targets(&volume).unwrap();
        // The tiny model's evaluation grid is the 1:8 target (30x18x30): pooled as the loader pools it.
        let pooled = ssc_core::downsample::downsample_label(&target, [60, 36, 60], 2).unwrap();
        ssc_core::npy::write_npy(&gt.join(format!("{name}.npy")), &[30, 18, 30], &pooled).unwrap();
    }
    let (eval, score) = eval_and_score(&ckpt, &data, "test", "nyu", &out, &gt, dir.path());
    assert_eq!(eval, score);

    let o = predict(&ckpt, &data, "test", &out);
    assert_success(&o);
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("0 frames written, 2 already there"),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );

    std::fs::write(data.join("NYUtest/NYU0005_0000_color.jpg"), b"not a JPEG").unwrap();
    let fresh = dir.path().join("fresh");
    let o = predict(&ckpt, &data, "test", &fresh);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("error: NYU0005_0000: ") && stderr.contains("1 of 2 frames failed"),
        "{stderr}"
    );
    assert!(fresh.join("NYU0010_0000.npy").is_file());
    assert!(!fresh.join("NYU0005_0000.npy").exists());
}

/// SemanticKITTI: the hidden test sequence (`synth --test-scenes`: sequence 11 with images, calibration and
/// depth, without voxel labels) gets `sequences/11/predictions/NNNNNN.label` of exactly 256x256x32 uint16 for
/// every image, and the scene descriptions beside, not inside, the submission folders; on the labelled
/// validation sequence `score` equals `eval`.
#[test]
fn kitti_predictions_are_a_submission() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("kitti");
    let o = monomrn()
        .args([
            "synth",
            "--kind",
            "kitti",
            "--scenes",
            "5",
            "--test-scenes",
            "2",
            "--seed",
            "3",
            "--out",
        ])
        .arg(&data)
        .output()
        .unwrap();
    assert_success(&o);
    let sequences = data.join("dataset/sequences");
    assert!(
        !sequences.join("11/voxels").exists(),
        "test frames have no labels"
    );

    let c = common::tiny_kitti_config();
    let ckpt = dir.path().join("kitti.ckpt");
    inference_checkpoint(&MonoMrn::init(&c, &Device::flex()), &c)
        .unwrap()
        .write(&ckpt)
        .unwrap();

    let out = dir.path().join("submission");
    assert_success(&predict(&ckpt, &data, "benchmark", &out));
    let frames: Vec<PathBuf> = std::fs::read_dir(sequences.join("11/image_2"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(frames.len(), 2);
    let predictions = out.join("sequences/11/predictions");
    let written: Vec<_> = std::fs::read_dir(&predictions).unwrap().collect();
    assert_eq!(
        written.len(),
        frames.len(),
        "only .label files in predictions/"
    );
    for frame in &frames {
        let stem = frame.file_stem().unwrap().to_str().unwrap();
        let label = predictions.join(format!("{stem}.label"));
        assert_eq!(std::fs::metadata(&label).unwrap().len(), 256 * 256 * 32 * 2);
        let raw = ssc_core::kitti::read_label(&label, ssc_core::kitti::KITTI_VOXELS).unwrap();
        let lut = ssc_core::labels::kitti_remap_lut();
        let classes = ssc_core::labels::kitti_remap(&raw, &lut);
        assert!(
            classes.iter().all(|&c| c < 20),
            "raw ids that map back to classes"
        );
        let scene = json(&out.join(format!("sequences/11/scenes/{stem}.json")));
        assert_eq!(scene["dims"], serde_json::json!([256, 256, 32]));
    }

    let val = dir.path().join("val");
    assert_success(&predict(&ckpt, &data, "val", &val));
    let (eval, score) = eval_and_score(
        &ckpt,
        &data,
        "val",
        "kitti",
        &val.join("sequences/08/predictions"),
        &sequences.join("08/voxels"),
        dir.path(),
    );
    assert!(
        (eval.0 - score.0).abs() < 1e-12 && (eval.1 - score.1).abs() < 1e-12,
        "eval {eval:?} vs score {score:?}"
    );
}
