//! `--device wgpu` end to end: `eval` of the shipped checkpoint scores the same on wgpu as on Flex. Built with
//! `--features wgpu`; CI runs it on Mesa's lavapipe (`scripts/install-lavapipe.sh`).
#![cfg(feature = "wgpu")]

mod common;

use common::{assert_success, monomrn};

/// Every number under `coarse`, `final` and `mask` of two `eval --json` reports, by path.
fn scores(path: &std::path::Path) -> Vec<(String, f64)> {
    fn walk(prefix: String, v: &serde_json::Value, out: &mut Vec<(String, f64)>) {
        match v {
            serde_json::Value::Number(n) => out.push((prefix, n.as_f64().unwrap())),
            serde_json::Value::Array(a) => {
                for (i, v) in a.iter().enumerate() {
                    walk(format!("{prefix}[{i}]"), v, out);
                }
            }
            serde_json::Value::Object(o) => {
                for (k, v) in o {
                    walk(format!("{prefix}.{k}"), v, out);
                }
            }
            _ => {}
        }
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let mut out = Vec::new();
    for key in ["coarse", "final", "mask"] {
        walk(key.to_string(), &report[key], &mut out);
    }
    out
}

/// The shipped `assets/demo.ckpt` on a synthetic test room: every score (SC IoU, mIoU, per-class IoU,
/// precision, recall, mask statistics) within 1e-3 of Flex's, and the run names the adapter it used.
#[test]
fn eval_on_wgpu_scores_the_shipped_checkpoint_as_flex_does() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let out = monomrn()
        .args([
            "synth", "--kind", "nyu", "--seed", "5", "--scenes", "5", "--out",
        ])
        .arg(&data)
        .output()
        .unwrap();
    assert_success(&out);
    let checkpoint = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/demo.ckpt");
    let mut reports = Vec::new();
    for device in ["flex", "wgpu"] {
        let json = dir.path().join(format!("{device}.json"));
        let out = monomrn()
            .args([
                "eval",
                "--checkpoint",
                checkpoint,
                "--split",
                "test",
                "--device",
                device,
            ])
            .arg("--data")
            .arg(&data)
            .arg("--json")
            .arg(&json)
            .output()
            .unwrap();
        assert_success(&out);
        if device == "wgpu" {
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert!(stderr.contains("device: "), "{stderr}");
        }
        reports.push(scores(&json));
    }
    assert!(reports[0].len() > 30, "{} scores", reports[0].len());
    assert_eq!(reports[0].len(), reports[1].len());
    for ((path, flex), (_, wgpu)) in reports[0].iter().zip(&reports[1]) {
        let tolerance = 1e-3 * flex.abs().max(1.0);
        assert!(
            (flex - wgpu).abs() <= tolerance,
            "{path}: flex {flex}, wgpu {wgpu}"
        );
    }
}
