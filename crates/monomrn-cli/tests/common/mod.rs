//! Shared set-up of the CLI tests that train: a tiny synthetic NYU dataset and a tiny model config.
#![allow(dead_code)] // each test binary uses a different subset

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use assert_cmd::cargo::CommandCargoExt;
use monomrn::config::MonoMrnConfig;

/// The built `monomrn` binary.
pub fn monomrn() -> Command {
    Command::cargo_bin("monomrn").unwrap()
}

/// Panics with the command's stderr unless it succeeded.
pub fn assert_success(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `scenes` synthetic NYU scenes at 80x60 in `dir/data` (every 5th, from index 4, is a test scene), and
/// `configs/synth-tiny.toml` shrunk to a 15x9x15 model grid (30x18x30 evaluation grid) with `epochs` epochs,
/// written as `dir/tiny.toml`. Returns (data root, config path).
pub fn tiny_nyu_setup(dir: &Path, scenes: usize, epochs: usize) -> (PathBuf, PathBuf) {
    let data = dir.join("data");
    let out = monomrn()
        .args([
            "synth", "--kind", "nyu", "--seed", "7", "--scale", "0.125", "--scenes",
        ])
        .arg(scenes.to_string())
        .arg("--out")
        .arg(&data)
        .output()
        .unwrap();
    assert_success(&out);
    let mut c = MonoMrnConfig::synth_tiny().shrunk_for_tests();
    c.train.epochs = epochs;
    c.train.lr = 5e-3;
    c.validate().unwrap();
    let config = dir.join("tiny.toml");
    std::fs::write(&config, c.to_toml_string()).unwrap();
    (data, config)
}

/// `configs/synth-tiny-kitti.toml` with the image pooled 8x instead of 4x: a faster untrained KITTI-kind model
/// for the tests that check plumbing only.
pub fn tiny_kitti_config() -> MonoMrnConfig {
    let p = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/synth-tiny-kitti.toml"
    );
    let mut c = MonoMrnConfig::load(Path::new(p)).unwrap();
    c.encoder.input_downsample = 8;
    c.validate().unwrap();
    c
}
