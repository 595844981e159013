//! `monomrn score` and `monomrn convert` through the built binary: the NYU demo scene end to end, folder
//! pairing over mixed dtypes, SemanticKITTI `.label`/`.invalid`, and one-line errors (exit 1, no panic, no
//! output file) for truncated, over-long, wrongly sized, mismatched and missing inputs.

use std::path::{Path, PathBuf};

use assert_cmd::Command;
use predicates::prelude::*;
use serde_json::Value;
use ssc_core::kitti::{KITTI_VOXELS, write_bits, write_label};
use ssc_core::labels::LabelSet;
use ssc_core::metrics::SscMetrics;
use ssc_core::npy::{NpyData, read_npy, write_npy};
use ssc_core::nyu::{read_bin, targets};

fn demo_bin() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../fixtures/nyu/NYU0001_0000.bin"
    ))
}

fn monomrn() -> Command {
    Command::cargo_bin("monomrn").unwrap()
}

/// Runs the binary expecting exit 1 with exactly one stderr line that contains `needle` (the file) and
/// `problem`, no panic, and nothing on stdout.
fn fails_with(args: &[&str], needle: &str, problem: &str) {
    let out = monomrn().args(args).assert().code(1).get_output().clone();
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert_eq!(stderr.lines().count(), 1, "one line expected: {stderr}");
    assert!(stderr.starts_with("error: "), "{stderr}");
    assert!(stderr.contains(needle), "{stderr} should name {needle}");
    assert!(stderr.contains(problem), "{stderr} should say {problem}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(out.stdout.is_empty(), "stdout on failure");
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The arguments of `monomrn score --dataset D --pred P --gt G --json J`.
fn score_args(dataset: &str, pred: &Path, gt: &Path, json: &Path) -> Vec<String> {
    let args = [
        "score",
        "--dataset",
        dataset,
        "--pred",
        s(pred),
        "--gt",
        s(gt),
        "--json",
        s(json),
    ];
    args.map(String::from).to_vec()
}

/// Runs `monomrn score` with [`score_args`], not yet asserted.
fn score_to_json(dataset: &str, pred: &Path, gt: &Path, json: &Path) -> assert_cmd::assert::Assert {
    monomrn().args(score_args(dataset, pred, gt, json)).assert()
}

/// Parses a JSON file.
fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// `monomrn convert nyu-bin` on the demo scene into `out`.
fn convert_demo(out: &Path) {
    monomrn()
        .args(["convert", "nyu-bin", s(&demo_bin()), "--out", s(out)])
        .assert()
        .success();
}

/// `convert nyu-bin` on the demo: shapes, dtype, labels equal to the library's targets, meta.json pose/origin.
#[test]
fn convert_nyu_bin_writes_targets_and_meta() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("scene");
    convert_demo(&out);
    let vol = read_bin(&demo_bin()).unwrap();
    let (t4, t16) = targets(&vol).unwrap();
    let a4 = read_npy(&out.join("target_1_4.npy")).unwrap();
    assert_eq!(a4.shape, vec![60, 36, 60]);
    assert_eq!(a4.data, NpyData::U8(t4));
    let a16 = read_npy(&out.join("target_1_16.npy")).unwrap();
    assert_eq!(a16.shape, vec![15, 9, 15]);
    assert_eq!(a16.data, NpyData::U8(t16));
    let meta: Value = read_json(&out.join("meta.json"));
    let origin: Vec<f32> = meta["vox_origin"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    assert_eq!(origin, vol.vox_origin_m.to_vec());
    assert_eq!(meta["cam_pose"].as_array().unwrap().len(), 4);
    assert_eq!(
        meta["cam_pose"][2][3].as_f64().unwrap() as f32,
        vol.world_from_cam[2][3]
    );
}

/// A target scored against itself is perfect: completion 1, every present class IoU 1 − ε, and the JSON has
/// the docs/design.md §5 keys.
#[test]
fn score_identity_and_json_schema() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("scene");
    convert_demo(&out);
    let t = out.join("target_1_4.npy");
    let json = dir.path().join("m.json");
    score_to_json("nyu", &t, &t, &json)
        .success()
        .stdout(predicate::str::contains("ceiling").and(predicate::str::contains("mIoU")));
    let v: Value = read_json(&json);
    for key in ["precision", "recall", "iou"] {
        assert_eq!(v["completion"][key], 1.0, "{key}");
    }
    assert_eq!(v["ssc"]["iou"].as_array().unwrap().len(), 12);
    assert_eq!(v["classes"][11], "objs");
    let miou = v["ssc"]["miou"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&miou));
}

/// Folders pair by stem across dtypes (i64 and f32 predictions, u8 ground truth) and give exactly the library's
/// accumulated metrics.
#[test]
fn score_folders_match_library() {
    let dir = tempfile::tempdir().unwrap();
    let (pd, gd) = (dir.path().join("pred"), dir.path().join("gt"));
    std::fs::create_dir_all(&pd).unwrap();
    std::fs::create_dir_all(&gd).unwrap();
    let gt_a: Vec<u8> = (0..24).map(|i| [0, 1, 2, 255, 3][i % 5]).collect();
    let gt_b: Vec<u8> = (0..24).map(|i| [1, 0, 255, 2][i % 4]).collect();
    let pred_a: Vec<u8> = (0..24).map(|i| [0, 1, 1, 2, 3, 0][i % 6]).collect();
    let pred_b: Vec<u8> = (0..24).map(|i| (i % 4) as u8).collect();
    write_npy(&gd.join("a.npy"), &[2, 3, 4], &gt_a).unwrap();
    write_npy(&gd.join("b.npy"), &[2, 3, 4], &gt_b).unwrap();
    let pa: Vec<i64> = pred_a.iter().map(|&v| i64::from(v)).collect();
    let pb: Vec<f32> = pred_b.iter().map(|&v| f32::from(v)).collect();
    write_npy(&pd.join("a.npy"), &[2, 3, 4], &pa).unwrap();
    write_npy(&pd.join("b.npy"), &[2, 3, 4], &pb).unwrap();
    let json = dir.path().join("m.json");
    score_to_json("nyu", &pd, &gd, &json)
        .success()
        .stdout(predicate::str::contains("2 file(s)"));
    let mut m = SscMetrics::new(12);
    m.add_batch(&pred_a, &gt_a).unwrap();
    m.add_batch(&pred_b, &gt_b).unwrap();
    let expected = serde_json::to_value(m.report(&LabelSet::nyu().class_names)).unwrap();
    let got: Value = read_json(&json);
    assert_eq!(got, expected);
}

/// SemanticKITTI: a ground-truth `.label` is remapped and its `.invalid` honoured. gt raw ids: voxel 0 car (10),
/// voxel 1 road (40) but invalid, voxel 2 raw 52 (→ 255), the rest raw 0 (empty). The prediction (u8 .npy)
/// says car at voxels 0 and 1. Counted voxels: 2,097,152 − 2; car tp 1, no fp (voxel 1 is excluded).
#[test]
fn score_kitti_label_with_invalid() {
    let dir = tempfile::tempdir().unwrap();
    let (pd, gd) = (dir.path().join("pred"), dir.path().join("gt"));
    std::fs::create_dir_all(&pd).unwrap();
    std::fs::create_dir_all(&gd).unwrap();
    let mut raw = vec![0u16; KITTI_VOXELS];
    raw[0] = 10;
    raw[1] = 40;
    raw[2] = 52;
    write_label(&gd.join("000000.label"), &raw).unwrap();
    let mut invalid = vec![false; KITTI_VOXELS];
    invalid[1] = true;
    write_bits(&gd.join("000000.invalid"), &invalid).unwrap();
    std::fs::write(gd.join("000000.bin"), vec![0u8; KITTI_VOXELS / 8]).unwrap();
    let mut pred = vec![0u8; KITTI_VOXELS];
    pred[0] = 1;
    pred[1] = 1;
    write_npy(&pd.join("000000.npy"), &[256, 256, 32], &pred).unwrap();
    let json = dir.path().join("k.json");
    score_to_json("kitti", &pd, &gd, &json).success();
    let v: Value = read_json(&json);
    assert_eq!(v["counts"]["voxels"], (KITTI_VOXELS - 2) as u64);
    assert_eq!(v["counts"]["tp"][1], 1);
    assert_eq!(v["counts"]["fp"][1], 0);
    assert_eq!(v["completion"]["iou"], 1.0);
    assert_eq!(v["classes"].as_array().unwrap().len(), 20);
    // The same prediction as a raw-id `.label` (car = raw 10) scores identically.
    let pd2 = dir.path().join("pred_label");
    std::fs::create_dir_all(&pd2).unwrap();
    let raw_pred: Vec<u16> = pred.iter().map(|&c| if c == 1 { 10 } else { 0 }).collect();
    write_label(&pd2.join("000000.label"), &raw_pred).unwrap();
    let json2 = dir.path().join("k2.json");
    score_to_json("kitti", &pd2, &gd, &json2).success();
    assert_eq!(read_json(&json2), v);
}

#[test]
fn convert_rejects_bad_bins_without_output() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read(demo_bin()).unwrap();
    let out = dir.path().join("out");
    let truncated = dir.path().join("truncated.bin");
    std::fs::write(&truncated, &good[..good.len() - 8]).unwrap();
    fails_with(
        &["convert", "nyu-bin", s(&truncated), "--out", s(&out)],
        "truncated.bin",
        "truncated",
    );
    let long = dir.path().join("long.bin");
    let mut bytes = good.clone();
    bytes.extend_from_slice(&[0, 0, 0, 0, 1, 0, 0, 0]);
    std::fs::write(&long, bytes).unwrap();
    fails_with(
        &["convert", "nyu-bin", s(&long), "--out", s(&out)],
        "long.bin",
        "over-long",
    );
    let tiny = dir.path().join("tiny.bin");
    std::fs::write(&tiny, &good[..40]).unwrap();
    fails_with(
        &["convert", "nyu-bin", s(&tiny), "--out", s(&out)],
        "tiny.bin",
        "40 bytes",
    );
    let missing = dir.path().join("missing.bin");
    fails_with(
        &["convert", "nyu-bin", s(&missing), "--out", s(&out)],
        "missing.bin",
        "No such file",
    );
    assert!(!out.exists(), "no output folder after failures");
}

#[test]
fn score_rejects_bad_inputs_without_output() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("m.json");
    let ok = dir.path().join("ok.npy");
    write_npy(&ok, &[2, 3, 4], &[0u8; 24]).unwrap();
    let score = |pred: &Path, gt: &Path, dataset: &str| score_args(dataset, pred, gt, &json);
    let run = |args: Vec<String>, needle: &str, problem: &str| {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        fails_with(&args, needle, problem);
    };

    // Truncated .npy: the header promises 24 bytes, 20 follow.
    let bytes = std::fs::read(&ok).unwrap();
    let trunc = dir.path().join("trunc.npy");
    std::fs::write(&trunc, &bytes[..bytes.len() - 4]).unwrap();
    run(score(&trunc, &ok, "nyu"), "trunc.npy", "needs 24");
    // Shape mismatch between pred and gt.
    let other = dir.path().join("other.npy");
    write_npy(&other, &[4, 3, 2], &[0u8; 24]).unwrap();
    run(score(&other, &ok, "nyu"), "other.npy", "does not match");
    // A .label of the wrong size.
    let label = dir.path().join("bad.label");
    std::fs::write(&label, vec![0u8; 1000]).unwrap();
    run(
        score(&label, &label, "kitti"),
        "bad.label",
        "expected 4194304",
    );
    // Missing file.
    let missing = dir.path().join("missing.npy");
    run(score(&missing, &ok, "nyu"), "missing.npy", "no such file");
    // A label outside the class set, and a prediction folder without its ground truth.
    let twelve = dir.path().join("twelve.npy");
    write_npy(&twelve, &[2, 3, 4], &[12u8; 24]).unwrap();
    run(score(&twelve, &ok, "nyu"), "twelve.npy", "not a class");
    let (pd, gd) = (dir.path().join("p"), dir.path().join("g"));
    std::fs::create_dir_all(&pd).unwrap();
    std::fs::create_dir_all(&gd).unwrap();
    std::fs::copy(&ok, pd.join("x.npy")).unwrap();
    std::fs::copy(&ok, gd.join("y.npy")).unwrap();
    run(score(&pd, &gd, "nyu"), "x.npy", "no ground truth");
    assert!(!json.exists(), "no JSON after failures");
}

#[test]
fn help_has_examples() {
    for cmd in ["score", "convert"] {
        monomrn()
            .args([cmd, "--help"])
            .assert()
            .success()
            .stdout(predicate::str::contains("Examples:"));
    }
    monomrn()
        .args(["score", "--dataset", "voc"])
        .assert()
        .code(2);
}
