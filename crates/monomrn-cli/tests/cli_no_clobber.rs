//! An output path that names one of the command's inputs is refused before anything is read or written: one
//! line naming the flag and the input, exit 1, and the input byte for byte as it was. Paths are compared
//! canonically, so `./x` and a symbolic link to `x` are `x`.

mod common;

use std::path::Path;

use common::monomrn;

fn repo(path: &str) -> String {
    format!("{}/../../{path}", env!("CARGO_MANIFEST_DIR"))
}

/// Runs `monomrn args`, expects the refusal naming `says`, and checks that `victim` is unchanged.
fn refused(args: &[&str], victim: &Path, says: &str) {
    let before = std::fs::read(victim).unwrap();
    let out = monomrn().args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{args:?}: {stderr}");
    assert_eq!(stderr.trim_end().lines().count(), 1, "{args:?}: {stderr}");
    assert!(
        stderr.starts_with("error: ") && stderr.contains("would destroy") && stderr.contains(says),
        "{args:?}: {stderr}"
    );
    assert_eq!(
        std::fs::read(victim).unwrap(),
        before,
        "{args:?}: the input changed"
    );
}

#[test]
fn outputs_that_are_inputs_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).display().to_string();
    std::fs::copy(repo("fixtures/corrupt/photo.png"), d("p.png")).unwrap();
    std::fs::copy(repo("configs/synth-tiny.toml"), d("config.toml")).unwrap();
    std::fs::copy(repo("assets/demo.ckpt"), d("d.ckpt")).unwrap();
    std::fs::create_dir(d("run")).unwrap();
    std::fs::write(d("run/latest.ckpt"), b"a checkpoint").unwrap();
    std::fs::write(d("pred.npy"), b"a prediction").unwrap();
    std::os::unix::fs::symlink(d("p.png"), d("link.png")).unwrap();

    let p = d("p.png");
    refused(
        &["corrupt", "--kind", "dark", "--severity", "1", &p, &p],
        dir.path().join("p.png").as_path(),
        "the input image",
    );
    refused(
        &[
            "corrupt",
            "--kind",
            "dark",
            "--severity",
            "1",
            &p,
            &d("link.png"),
        ],
        dir.path().join("p.png").as_path(),
        "the input image",
    );
    let config = d("config.toml");
    refused(
        &["stats", "--config", &config, "--json", &config],
        dir.path().join("config.toml").as_path(),
        "the config",
    );
    let ckpt = d("d.ckpt");
    refused(
        &[
            "eval",
            "--checkpoint",
            &ckpt,
            "--data",
            &d("none"),
            "--json",
            &ckpt,
        ],
        dir.path().join("d.ckpt").as_path(),
        "the checkpoint",
    );
    let latest = d("run/latest.ckpt");
    refused(
        &[
            "train",
            "--config",
            &config,
            "--data",
            &d("none"),
            "--out",
            &d("run"),
            "--json",
            &latest,
        ],
        dir.path().join("run/latest.ckpt").as_path(),
        "a file of the run",
    );
    let pred = d("pred.npy");
    refused(
        &[
            "score",
            "--dataset",
            "nyu",
            "--pred",
            &pred,
            "--gt",
            &pred,
            "--json",
            &pred,
        ],
        dir.path().join("pred.npy").as_path(),
        "--pred",
    );
}
