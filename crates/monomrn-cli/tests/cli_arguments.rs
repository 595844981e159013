//! Bad argument values are clap's to refuse: exit 2, a message naming the flag, and nothing read or written
//! (the files the commands name here do not exist, so a check that ran after loading would report them
//! instead).

mod common;

use common::monomrn;

#[test]
fn bad_values_exit_2_naming_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let none = dir.path().join("none").display().to_string();
    let out = dir.path().join("out").display().to_string();
    let train = |extra: &[&str]| -> Vec<String> {
        ["train", "--config", &none, "--data", &none, "--out", &out]
            .iter()
            .chain(extra)
            .map(|s| s.to_string())
            .collect()
    };
    let cases: Vec<(Vec<String>, &str)> = vec![
        (train(&["--max-minutes", "nan"]), "--max-minutes"),
        (train(&["--max-minutes", "0"]), "--max-minutes"),
        (train(&["--max-minutes=-1"]), "--max-minutes"),
        (train(&["--max-train-samples", "0"]), "--max-train-samples"),
        (train(&["--epochs", "4611686018427387904"]), "--epochs"),
        (train(&["--epochs", "0"]), "--epochs"),
        (train(&["--set", "mrn.no_such_field=1"]), "--set"),
        (train(&["--set", "mrn.iterations=two"]), "--set"),
        (train(&["--set", "iterations"]), "--set"),
        (train(&["--set", "nosection.x=1"]), "--set"),
        (
            [
                "ablate", "--config", &none, "--data", &none, "--out", &out, "--set", "x=1",
            ]
            .map(String::from)
            .to_vec(),
            "--set",
        ),
        (
            [
                "eval",
                "--checkpoint",
                &none,
                "--data",
                &none,
                "--max-samples",
                "0",
            ]
            .map(String::from)
            .to_vec(),
            "--max-samples",
        ),
        (
            [
                "corrupt",
                "--kind",
                "motion-blur",
                "--severity",
                "1",
                "--angle",
                "nan",
                &none,
                &out,
            ]
            .map(String::from)
            .to_vec(),
            "--angle",
        ),
        (
            [
                "eval",
                "--checkpoint",
                &none,
                "--data",
                &none,
                "--split",
                "benchmark",
            ]
            .map(String::from)
            .to_vec(),
            "--split benchmark",
        ),
        (
            ["bench", "sparse", "--threads", "100000"]
                .map(String::from)
                .to_vec(),
            "--threads",
        ),
        (
            ["bench", "sparse", "--threads", "0"]
                .map(String::from)
                .to_vec(),
            "--threads",
        ),
        (
            ["synth", "--kind", "nyu", "--scenes", "0", "--out", &out]
                .map(String::from)
                .to_vec(),
            "--scenes",
        ),
        (
            [
                "synth",
                "--kind",
                "nyu",
                "--test-scenes",
                "2",
                "--out",
                &out,
            ]
            .map(String::from)
            .to_vec(),
            "--test-scenes",
        ),
    ];
    for (args, flag) in cases {
        let o = monomrn().args(&args).output().unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(
            stderr.starts_with("error: ") && stderr.contains(flag),
            "{args:?}: {stderr}"
        );
        assert!(!dir.path().join("out").exists(), "{args:?} wrote output");
    }
}

/// A reader that closes the pipe early (`monomrn demo | head -1`) ends the process quietly, by SIGPIPE as for
/// any Unix tool, instead of a panic in the next `println!` (Rust ignores SIGPIPE; the binary restores the
/// default action). The pipe is closed before the demo prints anything, so its first line meets it closed.
#[cfg(unix)]
#[test]
fn a_closed_stdout_ends_quietly() {
    use std::os::unix::process::ExitStatusExt;
    use std::process::Stdio;
    let dir = tempfile::tempdir().unwrap();
    let mut child = std::process::Command::new(assert_cmd::cargo::cargo_bin("monomrn"))
        .arg("demo")
        .arg("--out")
        .arg(dir.path().join("demo"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(
        out.status.signal(),
        Some(libc_sigpipe()),
        "{:?}",
        out.status
    );
}

/// SIGPIPE's number on Linux and the BSDs.
#[cfg(unix)]
fn libc_sigpipe() -> i32 {
    13
}
