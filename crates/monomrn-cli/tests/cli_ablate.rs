//! `monomrn ablate` end to end on tiny synthetic NYU scenes: the tables it writes, the coarse-only baseline
//! scoring exactly as its coarse output, reuse of finished variants, scoring a finished run again from its
//! checkpoint while keeping the results of variants it does not run, the splits that selected and scored,
//! and one-line errors for bad variants and overrides.

mod common;

use std::path::Path;
use std::process::{Command, Output};

use common::{assert_success, monomrn, tiny_nyu_setup};

fn ablate(config: &Path, data: &Path, out: &Path, only: &str) -> Command {
    let mut cmd = monomrn();
    cmd.arg("ablate")
        .arg("--config")
        .arg(config)
        .arg("--data")
        .arg(data)
        .arg("--out")
        .arg(out)
        .args(["--only", only, "--epochs", "1", "--max-train-samples", "4"])
        .args(["--split", "test", "--selected-on", "holdout"]);
    cmd
}

fn results(out: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(out.join("ablation.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn list_names_every_variant_and_table() {
    let out = monomrn().args(["ablate", "--list"]).output().unwrap();
    assert_success(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    for v in monomrn::ablation::VARIANTS {
        assert!(text.contains(v.id), "{}: {text}", v.id);
    }
    for t in monomrn::ablation::TABLES {
        assert!(text.contains(t.title), "{}", t.title);
        // Every row reads "label  id", the id apart from the longest label too.
        for (label, id) in t.rows.iter().filter(|(l, _)| !l.is_empty()) {
            assert!(
                text.lines()
                    .any(|l| l.trim_start().starts_with(label) && l.ends_with(&format!(" {id}"))),
                "{label} / {id}: {text}"
            );
        }
    }
    assert!(text.contains("mrn.gru=dense"));
}

#[test]
fn ablate_trains_scores_and_reuses_variants() {
    let dir = tempfile::tempdir().unwrap();
    let (data, config) = tiny_nyu_setup(dir.path(), 10, 1);
    let study = dir.path().join("study");
    let out = ablate(&config, &data, &study, "coarse-only,full")
        .arg("--quiet")
        .output()
        .unwrap();
    assert_success(&out);
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        table.contains("| Baseline (coarse MSSC) | `coarse-only` |")
            && table.contains("| + Mask Updating | `full` |")
            && table.contains("| MS-GRU | `full` |"),
        "{table}"
    );
    assert!(
        !table.contains("`surface`"),
        "variants not run are left out: {table}"
    );
    let md = std::fs::read_to_string(study.join("ablation.md")).unwrap();
    assert_eq!(md, table, "stdout and ablation.md agree");

    let r = results(&study);
    assert_eq!(r.len(), 2);
    let by_id =
        |r: &[serde_json::Value], id: &str| r.iter().find(|v| v["id"] == id).cloned().unwrap();
    let (full, coarse_only) = (by_id(&r, "full"), by_id(&r, "coarse-only"));
    for v in &r {
        assert_eq!(v["steps"], 2, "4 scenes, batch 2, 1 epoch");
        assert_eq!(v["samples"], 2, "the tiny set's 2 test scenes");
        for output in ["coarse", "final"] {
            let iou = v[output]["sc_iou"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&iou), "{v}");
        }
    }
    // Without iterations the final output is y0, and the GRU costs nothing.
    assert_eq!(coarse_only["coarse"], coarse_only["final"]);
    assert_eq!(coarse_only["gru_macs"], 0);
    assert!(full["gru_macs"].as_u64().unwrap() > 0);
    assert!(full["params"].as_u64().unwrap() > coarse_only["params"].as_u64().unwrap());
    assert!(study.join("full/latest.ckpt").is_file() && !study.join("full/best.ckpt").exists());
    // The MRN's masks were measured as they ran, and the oracle-m0 upper bound scored.
    assert!(
        full["mask"]["m0"]["coverage"].as_f64().unwrap() > 0.0,
        "{full}"
    );
    assert_eq!(full["mask"]["steps"].as_array().unwrap().len(), 2);
    let step_macs: f64 = full["mask"]["steps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["macs"].as_f64().unwrap())
        .sum();
    assert_eq!(full["gru_macs"].as_u64().unwrap(), step_macs.round() as u64);
    assert!(full["oracle"]["ssc_miou"].is_number() && coarse_only["oracle"].is_null());
    assert!(table.contains("**Oracle m0"), "{table}");

    // The same command again reuses both results without training.
    let again = ablate(&config, &data, &study, "coarse-only,full")
        .output()
        .unwrap();
    assert_success(&again);
    assert_eq!(
        stderr(&again).matches("reused").count(),
        2,
        "{}",
        stderr(&again)
    );
    assert_eq!(results(&study), r);

    // A lost result is scored again from the finished run's checkpoint, with the same numbers.
    std::fs::remove_file(study.join("full/ablation-result.json")).unwrap();
    let rescored = ablate(&config, &data, &study, "full").output().unwrap();
    assert_success(&rescored);
    assert!(stderr(&rescored).contains("done"), "{}", stderr(&rescored));
    let after = results(&study);
    assert_eq!(
        after.len(),
        2,
        "the tables keep the result this run did not make"
    );
    let rescored = by_id(&after, "full");
    for key in ["steps", "coarse", "final", "params", "gru_macs"] {
        assert_eq!(rescored[key], full[key], "{key}");
    }
}

/// The default protocol selects on the held-out training scenes: `paper-as-printed` and the unmasked
/// `standard-gru` build and train, every result records the split that selected and the one that scored, the
/// header says so, and scoring test scenes for choices selected on them is flagged.
#[test]
fn studies_record_the_splits_that_select_and_score() {
    let dir = tempfile::tempdir().unwrap();
    let (data, config) = tiny_nyu_setup(dir.path(), 10, 1);
    let study = dir.path().join("study");
    let mut cmd = monomrn();
    cmd.arg("ablate")
        .arg("--config")
        .arg(&config)
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(&study)
        .args(["--only", "paper-as-printed,standard-gru", "--epochs", "1"])
        .args(["--max-train-samples", "4", "--quiet"]);
    let out = cmd.output().unwrap();
    assert_success(&out);
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        table.contains("selected on the holdout split, scored on the holdout split.")
            && table.contains("These scores are for choosing")
            && !table.contains("flatter"),
        "{table}"
    );
    assert!(
        table.contains("| The paper as printed | `paper-as-printed` |")
            && table.contains("| GRU (standard: dense, unmasked) | `standard-gru` |"),
        "{table}"
    );
    let r = results(&study);
    assert_eq!(r.len(), 2);
    for v in &r {
        assert_eq!(v["setup"]["selected_on"], "holdout", "{v}");
        assert_eq!(v["setup"]["scored_on"], "holdout", "{v}");
        assert_eq!(v["steps"], 2, "4 training scenes, batch 2");
        assert_eq!(v["samples"], 4, "the 4 training scenes not trained on");
    }
    let standard = r.iter().find(|v| v["id"] == "standard-gru").unwrap();
    let toml = standard["config_toml"].as_str().unwrap();
    assert!(
        toml.contains("gru = \"standard\"") && !toml.contains("conv ="),
        "{toml}"
    );
    // Every step of the unmasked GRU runs on the whole grid.
    for step in standard["mask"]["steps"].as_array().unwrap() {
        assert_eq!(step["macs"], step["dense_macs"], "{step}");
    }

    // Test scores for choices selected on test scenes are flagged; --split test needs --selected-on.
    let mut flagged = monomrn();
    flagged
        .args(["ablate", "--config"])
        .arg(&config)
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(&study)
        .args([
            "--only",
            "coarse-only",
            "--epochs",
            "1",
            "--max-train-samples",
            "4",
        ])
        .args(["--split", "test", "--selected-on", "val", "--quiet"]);
    let flagged = flagged.output().unwrap();
    assert_success(&flagged);
    let table = String::from_utf8_lossy(&flagged.stdout);
    assert!(
        table.contains("selected on the val split, scored on the test split.")
            && table.contains("flatter them"),
        "{table}"
    );
    let mut unstated = monomrn();
    unstated
        .args(["ablate", "--config"])
        .arg(&config)
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(&study)
        .args(["--only", "full", "--split", "test"]);
    let out = unstated.output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("--selected-on"), "{}", stderr(&out));
    let mut no_holdout = monomrn();
    no_holdout
        .args(["ablate", "--config"])
        .arg(&config)
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(&study)
        .args(["--only", "full"]);
    let out = no_holdout.output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains("--max-train-samples"),
        "{}",
        stderr(&out)
    );
}

/// `--seeds`: each seed trains into OUT/seed-<S>/ with that seed, and the table shows mean ± std over them.
#[test]
fn seeds_train_apart_and_aggregate() {
    let dir = tempfile::tempdir().unwrap();
    let (data, config) = tiny_nyu_setup(dir.path(), 10, 1);
    let study = dir.path().join("study");
    let out = ablate(&config, &data, &study, "coarse-only")
        .args(["--seeds", "7,8", "--quiet"])
        .output()
        .unwrap();
    assert_success(&out);
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        table.contains("| Baseline (coarse MSSC) | `coarse-only` | 2 | "),
        "{table}"
    );
    assert!(
        table.contains(" ± ") && table.contains("seeds 7, 8"),
        "{table}"
    );
    for seed in [7, 8] {
        let saved =
            std::fs::read_to_string(study.join(format!("seed-{seed}/coarse-only/config.toml")))
                .unwrap();
        assert!(saved.contains(&format!("seed = {seed}")), "{saved}");
    }
    let r = results(&study);
    assert_eq!(r.len(), 2);
    assert_ne!(r[0]["final"], r[1]["final"], "the seeds differ");
}

#[test]
fn an_unknown_variant_is_a_bad_argument() {
    let dir = tempfile::tempdir().unwrap();
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/synth-tiny.toml");
    let study = dir.path().join("study");
    let out = monomrn()
        .args(["ablate", "--config", config, "--data"])
        .arg(dir.path())
        .arg("--out")
        .arg(&study)
        .args(["--only", "full,bogus"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(
        err.starts_with("error: ") && err.contains("'bogus'") && err.contains("coarse-only"),
        "{err}"
    );
    assert!(!study.exists());
}

#[test]
fn bad_overrides_fail_in_one_line_before_training() {
    let dir = tempfile::tempdir().unwrap();
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/synth-tiny.toml");
    let study = dir.path().join("study");
    // A value of the wrong type is a bad argument (clap's exit 2); a value out of range is a bad config (1).
    for (extra, says, code) in [
        (
            vec!["--set", "mrn.iterations=many"],
            "mrn.iterations=many",
            2,
        ),
        (vec!["--set", "mask.threshold=2"], "mask.threshold", 1),
    ] {
        let out = monomrn()
            .args(["ablate", "--config", config, "--data"])
            .arg(dir.path())
            .arg("--out")
            .arg(&study)
            .args(&extra)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(code), "{extra:?}");
        let err = stderr(&out);
        assert!(
            err.starts_with("error: ") && err.contains(says),
            "{extra:?}: {err}"
        );
        if code == 1 {
            assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        }
        assert!(
            !study.exists(),
            "nothing is created before the configs are checked"
        );
    }
}
