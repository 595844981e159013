//! `monomrn bench model --twin` and `--parts`: the PyTorch twin's report read beside ours, and the model's parts
//! timed alone, on the small synth-tiny model.

mod common;

use common::monomrn;

const TWIN: &str = r#"{"torch": "2.15.0", "threads": 2, "mkldnn": true, "active_voxels": 1, "pass": "forward",
 "parts": {"whole_dense": {"median_s": 0.5, "min_s": 0.5, "all_s": [0.5]},
           "whole_sparse": {"median_s": 0.25, "min_s": 0.25, "all_s": [0.25]},
           "encoder": {"median_s": 0.125, "min_s": 0.125, "all_s": [0.125]},
           "gru_step_sparse": {"median_s": 0.0625, "min_s": 0.0625, "all_s": [0.0625]}}}"#;

/// Each GRU kind's row gets the twin's median of the same kind, printed as a ratio and kept in `--json`; every
/// part is timed under the twin's name, and those the twin timed get their ratio too; a report of the other
/// pass is refused in one line naming the file, before anything is timed. The report names the sparse
/// micro-kernel that ran, which `SSC_SPARSE_ISA` chooses.
#[test]
fn twin_timings_are_put_beside_ours() {
    let dir = tempfile::tempdir().unwrap();
    let twin = dir.path().join("torch-fwd.json");
    std::fs::write(&twin, TWIN).unwrap();
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/synth-tiny.toml");
    let json = dir.path().join("bench.json");
    let o = monomrn()
        .args([
            "bench", "model", "--repeat", "1", "--parts", "--config", config, "--twin",
        ])
        .arg(&twin)
        .arg("--json")
        .arg(&json)
        .env("SSC_SPARSE_ISA", "portable")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("against the PyTorch twin"), "{stdout}");
    assert!(stdout.contains("sparse micro-kernel portable"), "{stdout}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["sparse_kernel"], "portable");
    let rows = report["rows"].as_array().unwrap();
    let twin_of = |gru: &str| {
        rows.iter().find(|r| r["gru"] == gru).unwrap()["twin_median_s"]
            .as_f64()
            .unwrap()
    };
    assert_eq!((twin_of("masked-sparse"), twin_of("dense")), (0.25, 0.5));
    let parts = report["parts"].as_array().unwrap();
    let names: Vec<&str> = parts.iter().map(|p| p["part"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "encoder",
            "coarse",
            "head",
            "losses",
            "projection",
            "input_aic",
            "gru_step_dense",
            "gru_step_sparse",
            "mask_updater"
        ]
    );
    let twin_parts: Vec<(&str, f64)> = parts
        .iter()
        .filter_map(|p| Some((p["part"].as_str()?, p["twin_median_s"].as_f64()?)))
        .collect();
    assert_eq!(
        twin_parts,
        [("encoder", 0.125), ("gru_step_sparse", 0.0625)]
    );
    for r in rows
        .iter()
        .chain(parts.iter().filter(|p| p["twin_median_s"].is_number()))
    {
        let ratio = r["median_s"].as_f64().unwrap() / r["twin_median_s"].as_f64().unwrap();
        assert!(
            stdout.contains(&format!("ratio {ratio:.2}x")),
            "{ratio} not in {stdout}"
        );
    }

    let o = monomrn()
        .args([
            "bench",
            "model",
            "--repeat",
            "1",
            "--backward",
            "--config",
            config,
            "--twin",
        ])
        .arg(&twin)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("torch-fwd.json") && stderr.contains("the twin timed forward"),
        "{stderr}"
    );
    assert!(o.stdout.is_empty(), "nothing timed");
}
