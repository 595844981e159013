//! `monomrn corrupt` end to end: outputs on the committed photo (`fixtures/corrupt/`, see its README for how the
//! `imagecorruptions` references were made), named levels, seeds, and one-line errors with no output file.

use std::path::{Path, PathBuf};

use assert_cmd::Command;
use predicates::prelude::*;
use ssc_synth::corrupt::read_rgb;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../fixtures/corrupt"
    ))
    .join(name)
}

fn monomrn() -> Command {
    Command::cargo_bin("monomrn").unwrap()
}

fn run_ok(args: &[&str], input: &Path, output: &Path) {
    monomrn()
        .arg("corrupt")
        .args(args)
        .arg(input)
        .arg(output)
        .assert()
        .success();
    assert!(output.exists());
}

/// Mean absolute difference in grey levels.
fn mean_diff(a: &Path, b: &Path) -> f64 {
    let (a, b) = (read_rgb(a).unwrap(), read_rgb(b).unwrap());
    assert_eq!(a.dimensions(), b.dimensions());
    let sum: u64 = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(x, y)| u64::from(x.abs_diff(*y)))
        .sum();
    sum as f64 / a.as_raw().len() as f64
}

#[test]
fn brightness_and_fixed_angle_motion_blur_match_the_package() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("b3.png");
    run_ok(
        &["--kind", "brightness", "--severity", "3"],
        &fixture("photo.png"),
        &out,
    );
    assert!(mean_diff(&out, &fixture("brightness_s3.png")) < 0.01);
    let out = dir.path().join("m.png");
    run_ok(
        &["--kind", "motion-blur", "--severity", "3", "--angle", "-20"],
        &fixture("photo.png"),
        &out,
    );
    assert!(mean_diff(&out, &fixture("motion_blur_s3_a-20.png")) < 0.05);
}

#[test]
fn named_levels_resolve_to_their_severities() {
    let dir = tempfile::tempdir().unwrap();
    let photo = fixture("photo.png");
    let [weak, two, strong, five] =
        ["weak.png", "two.png", "strong.png", "five.png"].map(|n| dir.path().join(n));
    run_ok(
        &["--kind", "brightness", "--severity", "weak"],
        &photo,
        &weak,
    );
    run_ok(&["--kind", "brightness", "--severity", "2"], &photo, &two);
    run_ok(
        &["--kind", "brightness", "--severity", "strong"],
        &photo,
        &strong,
    );
    run_ok(&["--kind", "brightness", "--severity", "5"], &photo, &five);
    assert_eq!(std::fs::read(&weak).unwrap(), std::fs::read(&two).unwrap());
    assert_eq!(
        std::fs::read(&strong).unwrap(),
        std::fs::read(&five).unwrap()
    );
    assert_ne!(
        std::fs::read(&weak).unwrap(),
        std::fs::read(&strong).unwrap()
    );
    // --strong-severity moves the name.
    let strong3 = dir.path().join("strong3.png");
    run_ok(
        &[
            "--kind",
            "brightness",
            "--severity",
            "strong",
            "--strong-severity",
            "3",
        ],
        &photo,
        &strong3,
    );
    assert!(mean_diff(&strong3, &fixture("brightness_s3.png")) < 0.01);
}

#[test]
fn seeded_kinds_are_reproducible() {
    let dir = tempfile::tempdir().unwrap();
    let photo = fixture("photo.png");
    for kind in ["fog", "dark", "motion-blur"] {
        let [a, b, c] = ["a.png", "b.png", "c.png"].map(|n| dir.path().join(format!("{kind}-{n}")));
        run_ok(
            &["--kind", kind, "--severity", "4", "--seed", "11"],
            &photo,
            &a,
        );
        run_ok(
            &["--kind", kind, "--severity", "4", "--seed", "11"],
            &photo,
            &b,
        );
        run_ok(
            &["--kind", kind, "--severity", "4", "--seed", "12"],
            &photo,
            &c,
        );
        assert_eq!(
            std::fs::read(&a).unwrap(),
            std::fs::read(&b).unwrap(),
            "{kind}"
        );
        assert_ne!(
            std::fs::read(&a).unwrap(),
            std::fs::read(&c).unwrap(),
            "{kind}"
        );
    }
}

/// Runs a failing `corrupt` and checks: exit `code`, stderr starting `error: ` and containing `needle`, one line
/// for a bad input (exit 1; clap adds its usage lines to a bad argument, exit 2), no output file.
fn fails_with(code: i32, args: &[&str], input: &Path, needle: &str) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.png");
    let assert = monomrn()
        .arg("corrupt")
        .args(args)
        .arg(input)
        .arg(&out)
        .assert()
        .code(code)
        .stderr(predicate::str::starts_with("error: ").and(predicate::str::contains(needle)));
    if code == 1 {
        assert.stderr(predicate::function(|s: &str| {
            s.trim_end().lines().count() == 1
        }));
    }
    assert!(!out.exists(), "no output on failure");
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        0,
        "no temporary files left"
    );
}

#[test]
fn bad_input_exits_1_with_one_line_and_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.png");
    std::fs::write(&junk, b"definitely not a PNG").unwrap();
    let args = ["--kind", "fog", "--severity", "2"];
    fails_with(1, &args, &junk, "junk.png");
    fails_with(1, &args, &dir.path().join("missing.png"), "missing.png");
}

#[test]
fn bad_arguments_exit_2_before_the_input_is_read() {
    // The input does not exist: an argument check that ran after reading it would report the file instead.
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.png");
    for (args, needle) in [
        (&["--kind", "fog", "--severity", "6"][..], "severity \"6\""),
        (&["--kind", "fog", "--severity", "0"], "out of range"),
        (&["--kind", "fog", "--severity", "medium"], "out of range"),
        (
            &["--kind", "snow", "--severity", "2"],
            "unknown corruption kind",
        ),
        (
            &["--kind", "fog", "--severity", "2", "--angle", "10"],
            "--angle",
        ),
        (
            &[
                "--kind",
                "dark",
                "--severity",
                "weak",
                "--weak-severity",
                "9",
            ],
            "--weak-severity",
        ),
    ] {
        fails_with(2, args, &missing, needle);
    }
}

#[test]
fn unknown_output_extension_is_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.bmp");
    monomrn()
        .args(["corrupt", "--kind", "dark", "--severity", "1"])
        .arg(fixture("photo.png"))
        .arg(&out)
        .assert()
        .code(1)
        .stderr(predicate::str::contains("out.bmp"));
    assert!(!out.exists());
}

#[test]
fn help_lists_the_kinds() {
    monomrn()
        .args(["corrupt", "--help"])
        .assert()
        .success()
        .stdout(predicate::str::contains("motion-blur").and(predicate::str::contains("weak")));
}
