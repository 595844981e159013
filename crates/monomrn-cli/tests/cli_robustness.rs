//! `monomrn robustness` end to end on tiny synthetic NYU scenes with a tiny model trained for a few epochs in
//! the test (so its predictions depend on the input): the JSON schema, the clean condition equal to
//! `monomrn eval` on the same data, corrupted conditions scored on corrupted images, determinism, the bar
//! chart, and one-line errors for bad input.

use std::path::{Path, PathBuf};

mod common;

use common::{assert_success, monomrn, tiny_nyu_setup};

/// Epochs of the tiny training run: enough that the model's predictions depend on its input.
const TRAIN_EPOCHS: usize = 4;

/// 5 synthetic NYU scenes at 80x60 (scene 4 is the test scene) and a tiny `configs/synth-tiny.toml` model
/// trained on them for [`TRAIN_EPOCHS`] epochs. Returns (data root, run directory).
fn setup(dir: &Path) -> (PathBuf, PathBuf) {
    let (data, config) = tiny_nyu_setup(dir, 5, TRAIN_EPOCHS);
    let run = dir.join("run");
    let ok = monomrn()
        .arg("train")
        .arg("--config")
        .arg(&config)
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(&run)
        .arg("--quiet")
        .output()
        .unwrap();
    assert_success(&ok);
    (data, run)
}

fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn robustness_reports_match_eval_and_draw_a_chart() {
    let dir = tempfile::tempdir().unwrap();
    let (data, ckpt) = setup(dir.path());
    let json = dir.path().join("rob.json");
    let plot = dir.path().join("rob.png");
    let out = monomrn()
        .args(["robustness", "--seed", "3", "--checkpoint"])
        .arg(&ckpt)
        .arg("--data")
        .arg(&data)
        .arg("--json")
        .arg(&json)
        .arg("--plot")
        .arg(&plot)
        .output()
        .unwrap();
    assert_success(&out);
    let table = String::from_utf8_lossy(&out.stdout);
    for row in [
        "clean",
        "dark@weak",
        "dark@strong",
        "motion-blur@weak",
        "motion-blur@strong",
    ] {
        assert!(table.contains(row), "{row} missing from\n{table}");
    }

    // Schema: NYU's default kinds, weak = 2 and strong = 5, metric JSON per output.
    let r = read_json(&json);
    assert_eq!(r["samples"], 1);
    assert_eq!(r["seed"], 3);
    let conds = r["conditions"].as_array().unwrap();
    let keys: Vec<(String, serde_json::Value, serde_json::Value)> = conds
        .iter()
        .map(|c| {
            (
                c["kind"].as_str().unwrap().to_owned(),
                c["level"].clone(),
                c["severity"].clone(),
            )
        })
        .collect();
    use serde_json::{Value, json};
    assert_eq!(
        keys,
        vec![
            ("clean".into(), Value::Null, Value::Null),
            ("dark".into(), json!("weak"), json!(2)),
            ("dark".into(), json!("strong"), json!(5)),
            ("motion-blur".into(), json!("weak"), json!(2)),
            ("motion-blur".into(), json!("strong"), json!(5)),
        ]
    );
    for c in conds {
        for o in ["coarse", "final"] {
            let m = &c[o];
            assert_eq!(m["ssc"]["iou"].as_array().unwrap().len(), 12);
            assert_eq!(m["classes"].as_array().unwrap().len(), 12);
            let miou = m["ssc"]["miou"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&miou));
            assert!((0.0..=1.0).contains(&m["completion"]["iou"].as_f64().unwrap()));
            // The same voxels are scored under every condition.
            assert_eq!(m["counts"]["voxels"], conds[0][o]["counts"]["voxels"]);
        }
    }

    // The clean condition is exactly `monomrn eval` on the same data.
    let eval_json = dir.path().join("eval.json");
    let ok = monomrn()
        .args(["eval", "--checkpoint"])
        .arg(&ckpt)
        .arg("--data")
        .arg(&data)
        .arg("--json")
        .arg(&eval_json)
        .status()
        .unwrap();
    assert!(ok.success());
    let e = read_json(&eval_json);
    assert_eq!(conds[0]["coarse"], e["coarse"]);
    assert_eq!(conds[0]["final"], e["final"]);

    // Strong darkness changes what the (seeded, input-dependent) untrained model predicts: the corruption
    // reaches the model's input.
    let outputs = |c: &Value| (c["coarse"].clone(), c["final"].clone(), c["mask"].clone());
    assert_ne!(outputs(&conds[2]), outputs(&conds[0]));
    assert!(conds[0]["mask"]["m0"]["coverage"].is_number() && table.contains("m0 cov"));

    // The chart: a PNG with both bar colours and dark text on white.
    let img = image::open(&plot).unwrap().to_rgb8();
    assert!(img.width() >= 400 && img.height() > 200);
    let count = |rgb: [u8; 3]| img.pixels().filter(|p| p.0 == rgb).count();
    assert!(count([30, 30, 30]) > 500, "axes and labels drawn");
    assert!(count([255, 255, 255]) > (img.width() * img.height() / 2) as usize);

    // Same seed, same result.
    let json2 = dir.path().join("rob2.json");
    let ok = monomrn()
        .args([
            "robustness",
            "--seed",
            "3",
            "--kinds",
            "dark",
            "--checkpoint",
        ])
        .arg(&ckpt)
        .arg("--data")
        .arg(&data)
        .arg("--json")
        .arg(&json2)
        .status()
        .unwrap();
    assert!(ok.success());
    let r2 = read_json(&json2);
    assert_eq!(r2["conditions"].as_array().unwrap().len(), 3);
    assert_eq!(r2["conditions"][2], conds[2]);
}

/// Bad arguments are refused by clap (exit 2) before the checkpoint is read; a bad input file is one line
/// (exit 1). Neither writes the JSON.
#[test]
fn bad_inputs_fail_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let (data, ckpt) = setup(dir.path());
    let json = dir.path().join("never.json");
    let missing = dir.path().join("none.ckpt");
    let cases: [(&str, Vec<String>, &str); 3] = [
        (
            "unknown kind",
            vec!["--kinds".into(), "dark,snow".into()],
            "snow",
        ),
        (
            "bad severity",
            vec!["--strong-severity".into(), "6".into()],
            "strong-severity",
        ),
        ("missing checkpoint", vec![], "none.ckpt"),
    ];
    for (what, extra, needle) in cases {
        let ck = if what == "missing checkpoint" {
            &missing
        } else {
            &ckpt
        };
        let out = monomrn()
            .args(["robustness", "--checkpoint"])
            .arg(ck)
            .arg("--data")
            .arg(&data)
            .arg("--json")
            .arg(&json)
            .args(&extra)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        let bad_argument = what != "missing checkpoint";
        let code = if bad_argument { 2 } else { 1 };
        assert_eq!(out.status.code(), Some(code), "{what}: {stderr}");
        if !bad_argument {
            assert_eq!(stderr.trim_end().lines().count(), 1, "{what}: {stderr}");
        }
        assert!(
            stderr.starts_with("error: ") && stderr.contains(needle),
            "{what}: {stderr}"
        );
        assert!(!json.exists(), "{what}: no output on failure");
    }
}
