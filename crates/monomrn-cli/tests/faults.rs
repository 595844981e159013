//! The fault campaign of issue 14, kept as regression tests: malformed, truncated, absurd and special files
//! for every reader, each given to the command that reads it. Every case must fail with exit 1 and one line
//! `error: ...` that names the file or the field, and leave no output behind: no `--out` folder, no run
//! files, no staging folder. (Bad argument values, which exit 2, are `cli_arguments.rs`; outputs that name
//! inputs are `cli_no_clobber.rs`; kills during training are `cli_train.rs`.)

mod common;

use std::path::{Path, PathBuf};

use burn::prelude::Device;
use common::{monomrn, tiny_nyu_setup};
use monomrn::config::MonoMrnConfig;
use monomrn::infer::inference_checkpoint;
use monomrn::model::MonoMrn;

/// The inputs every case starts from, in one temporary folder: a tiny NYU dataset (`data/`), its config
/// (`tiny.toml`) and an untrained checkpoint of it (`model.ckpt`); cases copy and break them.
struct Campaign {
    dir: tempfile::TempDir,
    data: PathBuf,
    config: PathBuf,
    checkpoint: PathBuf,
}

/// One bad input: the command line, and what the one error line must mention.
struct Case {
    what: &'static str,
    args: Vec<String>,
    names: String,
}

impl Campaign {
    fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let (data, config) = tiny_nyu_setup(dir.path(), 5, 1);
        let loaded = MonoMrnConfig::load(&config).unwrap();
        let model = MonoMrn::init(&loaded, &Device::flex());
        let checkpoint = dir.path().join("model.ckpt");
        inference_checkpoint(&model, &loaded)
            .unwrap()
            .write(&checkpoint)
            .unwrap();
        Self {
            dir,
            data,
            config,
            checkpoint,
        }
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    /// Writes `bytes` to `name` in the campaign folder and returns its path.
    fn file(&self, name: &str, bytes: impl AsRef<[u8]>) -> String {
        let p = self.path(name);
        std::fs::write(&p, bytes).unwrap();
        p.display().to_string()
    }

    /// A FIFO named `name` (nothing ever writes to it: a reader that opened it would block).
    fn fifo(&self, name: &str) -> String {
        let p = self.path(name);
        let made = std::process::Command::new("mkfifo")
            .arg(&p)
            .status()
            .unwrap();
        assert!(made.success());
        p.display().to_string()
    }

    /// The tiny config with one `KEY=VALUE` override ([`MonoMrnConfig::with_override`]), not validated.
    fn config_with(&self, name: &str, assignment: &str) -> String {
        let config = MonoMrnConfig::load(&self.config)
            .unwrap()
            .with_override(assignment)
            .unwrap();
        self.file(name, config.to_toml_string())
    }

    /// A copy of the dataset named `name` with `break_it` applied to its test scene `NYU0005_0000`
    /// (the stem's path without extension is passed).
    fn dataset_with(&self, name: &str, break_it: impl FnOnce(&Path)) -> String {
        let copy = self.path(name);
        for split in ["NYUtrain", "NYUtest"] {
            std::fs::create_dir_all(copy.join(split)).unwrap();
            for e in std::fs::read_dir(self.data.join(split)).unwrap() {
                let e = e.unwrap();
                std::fs::copy(e.path(), copy.join(split).join(e.file_name())).unwrap();
            }
        }
        break_it(&copy.join("NYUtest/NYU0005_0000"));
        copy.display().to_string()
    }

    /// Entries of the campaign folder other than the inputs (outputs or staging folders left behind).
    fn leftovers(&self, inputs: &[PathBuf]) -> Vec<String> {
        std::fs::read_dir(self.dir.path())
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| !inputs.contains(p))
            .map(|p| p.display().to_string())
            .collect()
    }
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

fn truncate(path: &Path) {
    let bytes = std::fs::read(path).unwrap();
    std::fs::write(path, &bytes[..bytes.len() / 2]).unwrap();
}

/// A 16-bit grey PNG of `w`x`h` pixels, all 1 m in the NYU encoding.
fn grey16_png(w: u32, h: u32) -> Vec<u8> {
    let img = image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(w, h, image::Luma([8000]));
    let mut bytes = std::io::Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Png).unwrap();
    bytes.into_inner()
}

/// A 4x4 pose file of the rows given.
fn pose(rows: [[&str; 4]; 4]) -> String {
    rows.iter().map(|r| r.join(" ") + "\n").collect()
}

const IDENTITY: [[&str; 4]; 4] = [
    ["1", "0", "0", "0"],
    ["0", "1", "0", "0"],
    ["0", "0", "1", "0"],
    ["0", "0", "0", "1"],
];

/// KITTI's calib.txt with `Tr` and the focal length of `P2` given.
fn calib(fx: &str, tr: &str) -> String {
    let p = |f: &str| format!("{f} 0 40 0 0 {f} 30 0 0 0 1 0");
    format!(
        "P0: {}\nP1: {}\nP2: {}\nP3: {}\nTr: {tr}\n",
        p("60"),
        p("60"),
        p(fx),
        p("60")
    )
}

#[test]
fn every_bad_input_fails_with_one_line_and_leaves_nothing() {
    let c = Campaign::new();
    let out = c.path("out");
    let out_s = out.display().to_string();
    let ckpt = c.checkpoint.display().to_string();
    let config = c.config.display().to_string();
    let data = c.data.display().to_string();
    let image = c.data.join("NYUtest/NYU0005_0000_color.jpg");
    let depth = c.data.join("NYUtest/NYU0005_0000.png");
    let image_s = image.display().to_string();
    let depth_s = depth.display().to_string();
    let intrinsics = "64.857,64.857,40,30";

    let train = |config: &str, data: &str| {
        strings(&[
            "train",
            "--config",
            config,
            "--data",
            data,
            "--out",
            &out_s,
            "--max-val-samples",
            "1",
        ])
    };
    let eval = |checkpoint: &str, data: &str| {
        strings(&[
            "eval",
            "--checkpoint",
            checkpoint,
            "--data",
            data,
            "--json",
            &out_s,
        ])
    };
    // infer with the good inputs, except for the flags `extra` gives (`--calib` stands for `--intrinsics`).
    let infer = |extra: &[&str]| {
        let mut args = strings(&["infer", "--out", &out_s]);
        for (flag, value) in [
            ("--checkpoint", ckpt.as_str()),
            ("--image", image_s.as_str()),
            ("--depth", depth_s.as_str()),
            ("--intrinsics", intrinsics),
        ] {
            let replaced =
                extra.contains(&flag) || (flag == "--intrinsics" && extra.contains(&"--calib"));
            if !replaced {
                args.extend(strings(&[flag, value]));
            }
        }
        args.extend(strings(extra));
        args
    };

    let zero_bytes = c.file("zero-bytes.ckpt", b"");
    let noise = c.file("noise.ckpt", vec![0xA5u8; 4096]);
    let truncated_ckpt = {
        let p = c.path("truncated.ckpt");
        std::fs::copy(&c.checkpoint, &p).unwrap();
        truncate(&p);
        p.display().to_string()
    };
    // Valid files (their CRC matches) whose stored config is absurd, or does not describe their weights.
    let with_config = |name: &str, assignment: &str| {
        let mut ckpt = monomrn::train::Checkpoint::read(&c.checkpoint).unwrap();
        let config = MonoMrnConfig::from_toml_str(&ckpt.header.config_toml)
            .unwrap()
            .with_override(assignment)
            .unwrap();
        ckpt.header.config_toml = config.to_toml_string();
        let p = c.path(name);
        ckpt.write(&p).unwrap();
        p.display().to_string()
    };
    let absurd_ckpt = with_config("absurd.ckpt", "mrn.hidden_channels=100000000");
    let misfit_ckpt = with_config("misfit.ckpt", "mrn.hidden_channels=24");
    let half_jpeg = {
        let p = c.path("half.jpg");
        std::fs::copy(&image, &p).unwrap();
        truncate(&p);
        p.display().to_string()
    };
    let text_as_image = c.file("notes.png", "not an image\n");
    let fifo = c.fifo("fifo.png");
    let big_depth = c.file("big-depth.png", grey16_png(160, 120));
    let mut scaled = IDENTITY;
    scaled[0][0] = "2";
    let mut mirrored = IDENTITY;
    mirrored[2][2] = "-1";
    let mut nan_pose = IDENTITY;
    nan_pose[1][3] = "nan";

    let with = |mut args: Vec<String>, extra: &[&str]| {
        args.extend(strings(extra));
        args
    };
    let mut cases = vec![
        // A backend the binary was built without (`cuda` needs network access to build).
        Case {
            what: "train --device cuda without the cuda feature",
            args: with(train(&config, &data), &["--device", "cuda"]),
            names: "--features cuda".into(),
        },
        Case {
            what: "eval --device cuda without the cuda feature",
            args: with(eval(&ckpt, &data), &["--device", "cuda"]),
            names: "--features cuda".into(),
        },
        // Configs.
        Case {
            what: "config /dev/zero",
            args: train("/dev/zero", &data),
            names: "/dev/zero".into(),
        },
        Case {
            what: "config FIFO",
            args: train(&c.fifo("fifo.toml"), &data),
            names: "fifo.toml".into(),
        },
        Case {
            what: "config not TOML",
            args: train(&c.file("broken.toml", "[mrn\nx = "), &data),
            names: "broken.toml".into(),
        },
        Case {
            what: "config field of the wrong type",
            args: train(
                &c.file(
                    "type.toml",
                    std::fs::read_to_string(&c.config).unwrap().replacen(
                        "iterations = ",
                        "iterations = \"two\" # ",
                        1,
                    ),
                ),
                &data,
            ),
            names: "type.toml".into(),
        },
        Case {
            what: "300 classes",
            args: train(
                &c.config_with("classes.toml", "dataset.num_classes=300"),
                &data,
            ),
            names: "dataset.num_classes".into(),
        },
        Case {
            what: "hidden channels 1e8",
            args: train(
                &c.config_with("hidden.toml", "mrn.hidden_channels=100000000"),
                &data,
            ),
            names: "mrn.hidden_channels".into(),
        },
        Case {
            what: "a million-pixel-wide image",
            args: train(
                &c.config_with("image.toml", "dataset.image_size=[1000000, 1000000]"),
                &data,
            ),
            names: "dataset.image_size".into(),
        },
        Case {
            what: "a billion iterations",
            args: train(
                &c.config_with("iter.toml", "mrn.iterations=1000000000"),
                &data,
            ),
            names: "mrn.iterations".into(),
        },
        Case {
            what: "frustum size 1e8",
            args: train(
                &c.config_with("frustum.toml", "train.frustum_size=100000000"),
                &data,
            ),
            names: "train.frustum_size".into(),
        },
        // Checkpoints.
        Case {
            what: "empty checkpoint",
            args: eval(&zero_bytes, &data),
            names: "zero-bytes.ckpt".into(),
        },
        Case {
            what: "noise checkpoint",
            args: eval(&noise, &data),
            names: "noise.ckpt".into(),
        },
        Case {
            what: "truncated checkpoint",
            args: infer(&["--checkpoint", &truncated_ckpt]),
            names: "truncated.ckpt".into(),
        },
        Case {
            what: "a checkpoint whose config is absurd",
            args: infer(&["--checkpoint", &absurd_ckpt]),
            names: "mrn.hidden_channels".into(),
        },
        Case {
            what: "a checkpoint whose weights do not fit its config",
            args: eval(&misfit_ckpt, &data),
            names: "misfit.ckpt: model record: Record validation error: Apply errors: coarse.to_hidden.weight: shape mismatch".into(),
        },
        Case {
            what: "checkpoint /dev/zero",
            args: eval("/dev/zero", &data),
            names: "/dev/zero".into(),
        },
        // Images, depth maps, poses and calibration given to infer.
        Case {
            what: "half a JPEG",
            args: infer(&["--image", &half_jpeg]),
            names: "half.jpg".into(),
        },
        Case {
            what: "text as an image",
            args: infer(&["--image", &text_as_image]),
            names: "notes.png".into(),
        },
        Case {
            what: "image FIFO",
            args: infer(&["--image", &fifo]),
            names: "fifo.png".into(),
        },
        Case {
            what: "depth of another size",
            args: infer(&["--depth", &big_depth]),
            names: "big-depth.png".into(),
        },
        Case {
            what: "depth /dev/zero",
            args: infer(&["--depth", "/dev/zero", "--depth-format", "npy"]),
            names: "/dev/zero".into(),
        },
        Case {
            what: "scaled pose",
            args: infer(&["--pose", &c.file("scaled.txt", pose(scaled))]),
            names: "scaled.txt".into(),
        },
        Case {
            what: "mirrored pose",
            args: infer(&["--pose", &c.file("mirrored.txt", pose(mirrored))]),
            names: "mirrored.txt".into(),
        },
        Case {
            what: "NaN in a pose",
            args: infer(&["--pose", &c.file("nan.txt", pose(nan_pose))]),
            names: "nan.txt".into(),
        },
        Case {
            what: "NaN in calib.txt's Tr",
            args: infer(&[
                "--calib",
                &c.file("calib-nan.txt", calib("60", "nan 0 0 0 0 1 0 0 0 0 1 0")),
            ]),
            names: "calib-nan.txt".into(),
        },
        Case {
            what: "a negative focal length in calib.txt",
            args: infer(&[
                "--calib",
                &c.file("calib-fx.txt", calib("-60", "1 0 0 0 0 1 0 0 0 0 1 0")),
            ]),
            names: "calib-fx.txt".into(),
        },
        // Dataset samples, found when the sample is read.
        Case {
            what: "a truncated .bin in the test split",
            args: eval(
                &ckpt,
                &c.dataset_with("d-bin", |s| truncate(&s.with_extension("bin"))),
            ),
            names: "NYU0005_0000.bin".into(),
        },
        Case {
            what: "half a JPEG in the test split",
            args: eval(
                &ckpt,
                &c.dataset_with("d-jpg", |s| {
                    truncate(&PathBuf::from(format!("{}_color.jpg", s.display())))
                }),
            ),
            names: "NYU0005_0000_color.jpg".into(),
        },
        Case {
            what: "a FIFO as a dataset image",
            args: eval(
                &ckpt,
                &c.dataset_with("d-fifo", |s| {
                    let p = PathBuf::from(format!("{}_color.jpg", s.display()));
                    std::fs::remove_file(&p).unwrap();
                    assert!(
                        std::process::Command::new("mkfifo")
                            .arg(&p)
                            .status()
                            .unwrap()
                            .success()
                    );
                }),
            ),
            names: "NYU0005_0000_color.jpg".into(),
        },
        Case {
            what: "a 1x1 depth map in the test split",
            args: eval(
                &ckpt,
                &c.dataset_with("d-depth", |s| {
                    std::fs::write(s.with_extension("png"), grey16_png(1, 1)).unwrap()
                }),
            ),
            names: "NYU0005_0000.png".into(),
        },
        Case {
            what: "a .bin whose grid the camera does not see",
            args: eval(
                &ckpt,
                &c.dataset_with("d-view", |s| {
                    let p = s.with_extension("bin");
                    let mut bytes = std::fs::read(&p).unwrap();
                    for axis in 0..3 {
                        bytes[4 * axis..4 * axis + 4].copy_from_slice(&1000.0f32.to_le_bytes());
                    }
                    std::fs::write(&p, bytes).unwrap();
                }),
            ),
            names: "NYU0005_0000.bin".into(),
        },
        Case {
            what: "training on a truncated .bin",
            args: train(
                &config,
                &c.dataset_with("t-bin", |s| {
                    let train_scene = s.parent().unwrap().parent().unwrap().join("NYUtrain");
                    for e in std::fs::read_dir(train_scene).unwrap() {
                        let p = e.unwrap().path();
                        if p.extension().is_some_and(|e| e == "bin") {
                            truncate(&p);
                        }
                    }
                }),
            ),
            names: ".bin".into(),
        },
        Case {
            what: "predict into a file",
            args: strings(&[
                "predict",
                "--checkpoint",
                &ckpt,
                "--data",
                &data,
                "--out",
                &c.file("not-a-folder", "x"),
            ]),
            names: "not-a-folder exists and is not a folder".into(),
        },
        // Arrays.
        Case {
            what: "a .npy whose shape overflows",
            args: strings(&[
                "score",
                "--dataset",
                "nyu",
                "--pred",
                &c.file("huge.npy", npy_header("(4294967296, 4294967296)")),
                "--gt",
                &c.file("gt.npy", npy_header("(2,)")),
            ]),
            names: "huge.npy".into(),
        },
        Case {
            what: "a truncated .bin to convert",
            args: {
                let p = c.path("scene.bin");
                std::fs::copy(c.data.join("NYUtest/NYU0005_0000.bin"), &p).unwrap();
                truncate(&p);
                strings(&[
                    "convert",
                    "nyu-bin",
                    &p.display().to_string(),
                    "--out",
                    &out_s,
                ])
            },
            names: "scene.bin".into(),
        },
    ];
    // The dataset copies and files the cases made are inputs too.
    let inputs: Vec<PathBuf> = std::fs::read_dir(c.dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| *p != out)
        .collect();
    for case in cases.drain(..) {
        let o = monomrn().args(&case.args).output().unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        let what = case.what;
        assert_eq!(o.status.code(), Some(1), "{what}: {stderr}");
        assert_eq!(stderr.trim_end().lines().count(), 1, "{what}: {stderr}");
        assert!(
            stderr.starts_with("error: ") && stderr.contains(&case.names),
            "{what}: expected one line naming {}: {stderr}",
            case.names
        );
        assert!(!out.exists(), "{what}: {} was created", out.display());
        assert_eq!(c.leftovers(&inputs), Vec::<String>::new(), "{what}");
    }
}

/// A `.npy` header of unsigned bytes and the shape given, with no data after it (unpadded: readers do not
/// need numpy's 64-byte alignment).
fn npy_header(shape: &str) -> Vec<u8> {
    let header = format!("{{'descr': '|u1', 'fortran_order': False, 'shape': {shape}, }}\n");
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out
}

/// What the campaign found refused although documented: a float64 depth `.npy` (numpy's default dtype) is a
/// depth map like a float32 one.
#[test]
fn a_float64_depth_npy_is_accepted() {
    let c = Campaign::new();
    let depth =
        ssc_core::depth::DepthMap::read_nyu_png(&c.data.join("NYUtest/NYU0005_0000.png")).unwrap();
    let metres: Vec<f64> = depth.depth_m.iter().map(|&d| f64::from(d)).collect();
    let npy = c.path("depth64.npy");
    ssc_core::npy::write_npy(&npy, &[depth.height, depth.width], &metres).unwrap();
    let out = c.path("out");
    let o = monomrn()
        .args(["infer", "--checkpoint"])
        .arg(&c.checkpoint)
        .arg("--image")
        .arg(c.data.join("NYUtest/NYU0005_0000_color.jpg"))
        .arg("--depth")
        .arg(&npy)
        .args(["--intrinsics", "64.857,64.857,40,30", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    common::assert_success(&o);
    assert!(out.join("prediction.npy").is_file());
}
