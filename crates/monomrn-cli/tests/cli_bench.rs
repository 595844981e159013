//! `monomrn bench model --twin` and `--parts`: the PyTorch twin's report read beside ours, and the model's parts
//! timed alone, on the small synth-tiny model.

mod common;

use common::monomrn;

/// The entry of `report[list]` whose `key` is `value` (a row by its GRU, a part by its name).
fn entry<'a>(
    report: &'a serde_json::Value,
    list: &str,
    key: &str,
    value: &str,
) -> &'a serde_json::Value {
    report[list]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r[key] == value)
        .unwrap()
}

/// `bench model --repeat 1 --backward --config CONFIG`: one training step of the config.
fn training_step(config: &str) -> std::process::Command {
    let mut cmd = monomrn();
    cmd.args([
        "bench",
        "model",
        "--repeat",
        "1",
        "--backward",
        "--config",
        config,
    ]);
    cmd
}

/// Runs `command --json FILE`, which must succeed, and returns its stdout and the JSON it wrote.
fn stdout_and_json(
    command: &mut std::process::Command,
    json: &std::path::Path,
) -> (String, serde_json::Value) {
    let o = command.arg("--json").arg(json).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report = serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
    (String::from_utf8_lossy(&o.stdout).into_owned(), report)
}

const TWIN: &str = r#"{"torch": "2.15.0", "threads": 2, "mkldnn": true, "active_voxels": 1, "pass": "forward",
 "parts": {"whole_dense": {"median_s": 0.5, "min_s": 0.5, "all_s": [0.5]},
           "whole_sparse": {"median_s": 0.25, "min_s": 0.25, "all_s": [0.25]},
           "encoder": {"median_s": 0.125, "min_s": 0.125, "all_s": [0.125]},
           "gru_step_sparse": {"median_s": 0.0625, "min_s": 0.0625, "all_s": [0.0625]}},
 "conv3d": {"channels": 32, "pass": "forward", "median_s": 0.05, "min_s": 0.04, "all_s": [0.04, 0.05]}}"#;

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
    let (stdout, report) = stdout_and_json(
        monomrn()
            .args([
                "bench", "model", "--repeat", "1", "--parts", "--config", config, "--twin",
            ])
            .arg(&twin)
            .env("SSC_SPARSE_ISA", "portable"),
        &json,
    );
    assert!(stdout.contains("against the PyTorch twin"), "{stdout}");
    assert!(stdout.contains("sparse micro-kernel portable"), "{stdout}");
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
            "mrn_head",
            "mask_updater",
            "top_k"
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

    macs_and_rates_are_consistent(&report, &stdout, config, dir.path());

    let o = training_step(config)
        .arg("--twin")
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

/// The MACs of the dense pass and of one dense GRU step are `monomrn stats`'s counts of the same model and scene;
/// the twin's conv3d (32 -> 32, 3x3x3 on 60x36x60: 3.58 GMAC in its 0.04 s best) is one of the two yardsticks,
/// the best of them divides every rate, and each part without convolutions is named as such.
fn macs_and_rates_are_consistent(
    report: &serde_json::Value,
    stdout: &str,
    config: &str,
    dir: &std::path::Path,
) {
    let (_, stats) = stdout_and_json(
        monomrn().args(["stats", "--seed", "42", "--config", config]),
        &dir.join("stats.json"),
    );
    let row = |gru: &str| entry(report, "rows", "gru", gru).clone();
    let part = |name: &str| entry(report, "parts", "part", name).clone();
    assert_eq!(row("dense")["macs"], stats["total_dense_macs"]);
    assert_eq!(
        part("gru_step_dense")["macs"],
        stats["gru"]["dense_macs_per_iteration"]
    );
    let sparse = row("masked-sparse");
    assert!(sparse["macs"].as_u64() < row("dense")["macs"].as_u64());
    let rates = report["conv_rates"].as_array().unwrap();
    assert_eq!(rates.len(), 2);
    let onednn = &rates[1];
    assert_eq!(onednn["macs"].as_u64(), Some(32 * 32 * 27 * 60 * 36 * 60));
    assert!((onednn["gmac_per_s"].as_f64().unwrap() - 3.5831808 / 0.04).abs() < 1e-6);
    let best = report["best_conv_gmac_per_s"].as_f64().unwrap();
    let fastest = rates
        .iter()
        .map(|r| r["gmac_per_s"].as_f64().unwrap())
        .fold(0.0, f64::max);
    assert_eq!(best, fastest);
    for r in [&sparse, &part("coarse")] {
        let rate = r["macs"].as_f64().unwrap() / 1e9 / r["median_s"].as_f64().unwrap();
        assert!((r["gmac_per_s"].as_f64().unwrap() - rate).abs() < 1e-9 * rate.max(1.0));
        assert!((r["share_of_best_conv"].as_f64().unwrap() - rate / best).abs() < 1e-9);
    }
    for name in ["projection", "top_k"] {
        assert_eq!(part(name)["macs"], 0);
        assert!(
            stdout
                .lines()
                .any(|l| l.contains(name) && l.contains("no convolutions")),
            "{stdout}"
        );
    }
    assert!(stdout.contains("by PyTorch (oneDNN)"), "{stdout}");
    assert!(part("encoder")["peak_heap_mib"].as_f64().unwrap() > 0.0);
}

/// `--conv-reference` takes PyTorch's conv3d from a `twin.py conv` report as the second yardstick, refused when
/// it timed another layer; `--twin` mirrors one model, so it is refused beside two configs. Both refusals are
/// one line naming the problem, before anything is timed.
#[test]
fn a_pytorch_conv_is_the_second_yardstick() {
    let dir = tempfile::tempdir().unwrap();
    let conv = dir.path().join("conv-fwd.json");
    std::fs::write(
        &conv,
        r#"{"torch": "2.16.0", "threads": 2, "mkldnn": true,
            "conv3d": {"channels": 32, "pass": "forward", "median_s": 0.05, "min_s": 0.04, "all_s": [0.04]}}"#,
    )
    .unwrap();
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/synth-tiny.toml");
    let (_, report) = stdout_and_json(
        monomrn()
            .args([
                "bench",
                "model",
                "--repeat",
                "1",
                "--config",
                config,
                "--conv-reference",
            ])
            .arg(&conv),
        &dir.path().join("bench.json"),
    );
    let rates = report["conv_rates"].as_array().unwrap();
    assert_eq!(rates[1]["by"], "PyTorch (oneDNN)");
    assert!((rates[1]["gmac_per_s"].as_f64().unwrap() - 3.5831808 / 0.04).abs() < 1e-6);

    let refused = |extra: &[&str], expect: &str| {
        let o = monomrn()
            .args(["bench", "model", "--repeat", "1"])
            .args(extra)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{stderr}");
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
        assert!(stderr.contains(expect), "{stderr}");
        assert!(o.stdout.is_empty(), "nothing timed");
    };
    let conv = conv.to_str().unwrap();
    std::fs::write(
        conv,
        r#"{"conv3d": {"channels": 16, "pass": "forward", "median_s": 0.05, "min_s": 0.04}}"#,
    )
    .unwrap();
    refused(
        &["--config", config, "--conv-reference", conv],
        "its conv3d has 16 channels",
    );
    refused(
        &["--config", config, "--config", config, "--twin", conv],
        "exactly one --config",
    );
    refused(
        &["--config", config, "--recompute"],
        "give it with --backward",
    );
}

/// `--recompute` (as `train --recompute` trains) lowers a training step's heap peak: the elementwise ops'
/// outputs are recomputed in the backward pass instead of kept. The report says which way it ran.
#[test]
fn recomputing_activations_lowers_the_training_peak() {
    let dir = tempfile::tempdir().unwrap();
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/synth-tiny.toml");
    let step = |recompute: bool| {
        let json = dir.path().join(format!("bench-{recompute}.json"));
        let mut cmd = training_step(config);
        if recompute {
            cmd.arg("--recompute");
        }
        let (_, report) = stdout_and_json(&mut cmd, &json);
        assert_eq!(report["recompute"], recompute);
        entry(&report, "rows", "gru", "masked-sparse")["peak_heap_mib"]
            .as_f64()
            .unwrap()
    };
    let (kept, recomputed) = (step(false), step(true));
    assert!(
        recomputed < 0.9 * kept,
        "recomputed {recomputed:.1} MiB, kept {kept:.1} MiB"
    );
}

/// A part's heap peak is its own: the encoder alone, forward + backward, holds less at once than the whole
/// training step it belongs to. (The pass that gives the parts their input shapes leaves its graph on the
/// autodiff device until a backward frees it; left there, it landed in the first part's figure.)
#[test]
fn a_part_holds_less_memory_than_the_whole_step() {
    let dir = tempfile::tempdir().unwrap();
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/synth-tiny.toml");
    let (_, report) = stdout_and_json(
        training_step(config).arg("--parts"),
        &dir.path().join("bench.json"),
    );
    let heap = |list: &str, key: &str, value: &str| {
        entry(&report, list, key, value)["peak_heap_mib"]
            .as_f64()
            .unwrap()
    };
    let (encoder, whole) = (
        heap("parts", "part", "encoder"),
        heap("rows", "gru", "masked-sparse"),
    );
    assert!(
        encoder < whole,
        "encoder {encoder:.1} MiB, whole step {whole:.1} MiB"
    );
}
