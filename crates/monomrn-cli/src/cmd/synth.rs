//! `monomrn synth`: a dataset of synthetic scenes in the real NYUv2 / SemanticKITTI file formats
//! ([`ssc_synth`]).
//!
//! Scenes are generated in parallel (rayon), each from its own random stream `(seed, index)`, so the files are
//! the same bytes whatever the thread count. `--stats` reads every written scene back through the dataset
//! readers and reports the round-trip figures (depth pixels landing on occupied voxels, hidden share, classes).
//!
//! `--camera random` and `--appearance random` randomise the camera (intrinsics, image size, height, pitch,
//! roll) and the lighting and textures within the ranges of [`ssc_synth::variation`]; the layout of scene `i`
//! is the same with either. The default is the dataset's own camera and the standard look, so a seed gives the
//! files it always gave (and the figures measured on them stay reproducible).

use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use ssc_core::labels::{KITTI_CLASS_NAMES, NYU_CLASS_NAMES};
use ssc_synth::check::{SceneCheck, check_kitti, check_nyu};
use ssc_synth::dataset::{
    KITTI_TEST_STREAM, kitti_sample_with, nyu_sample_with, write_image, write_kitti,
    write_kitti_test, write_nyu,
};
use ssc_synth::preview::{colorize_depth, contact_sheet};
use ssc_synth::variation::Variation;

use super::DatasetArg;
use crate::guard::Guard;
use crate::output::write_json;
use crate::output_set::{replace_folder, stage_beside};

/// The contact sheet `--preview` writes into the dataset folder.
const PREVIEW_PNG: &str = "preview.png";

/// Flags of `monomrn synth`.
#[derive(clap::Args)]
#[command(after_help = "Examples:
  monomrn synth --kind nyu --scenes 50 --seed 1 --out data/synth-nyu --preview
  monomrn synth --kind kitti --scenes 20 --out data/synth-kitti --scale 0.5
  monomrn synth --kind nyu --scenes 50 --out /tmp/s --scale 0.25 --stats --json stats.json
  monomrn synth --kind nyu --scenes 240 --seed 1 --camera random --appearance random --out data/synth-nyu-rand

Split rule: NYU scene i (1-based name NYU%04d_0000) goes to NYUtest/ when i is a multiple of 5, else NYUtrain/.
KITTI scene i is frame 5*i (0-based) of sequence 08 (validation) when i % 5 == 4, else of sequence 00 (train);
--test-scenes N adds N unlabelled frames 5*j to sequence 11 (the benchmark split of `monomrn predict`).
KITTI depth maps are written to image_2_depth/NNNNNN.png (uint16 depth*256, 0 = none).
With --camera random, each NYU scene gets NYU%04d_0000_camera.txt (fx fy cx cy width height of its image);
KITTI frames carry their camera in calib.txt as always.")]
pub struct Args {
    /// Dataset format: nyu writes indoor rooms in NYUv2 / SSCNet format (`NYUtrain/`, `NYUtest/`), kitti
    /// streets in SemanticKITTI format (`dataset/sequences/XX/`).
    #[arg(long, value_enum)]
    pub kind: DatasetArg,
    /// Number of scenes.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    pub scenes: u64,
    /// KITTI only: also write this many unlabelled test scenes into sequence 11 (images, depth and calib.txt,
    /// no voxels, as SemanticKITTI's hidden test split), for `monomrn predict --split benchmark`.
    #[arg(long, default_value_t = 0)]
    pub test_scenes: u64,
    /// Random seed; the same seed gives the same files.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Output folder: created, or an empty folder (a folder holding files is refused unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace a non-empty --out whole with the new dataset (the old folder is deleted once the new one is
    /// in place).
    #[arg(long)]
    pub force: bool,
    /// Image scale (1 = 640x480 NYU / 1241x376 KITTI, or the random camera's own size); below 1 for small test
    /// images. KITTI's calib.txt and a random camera's _camera.txt are scaled with it; readers of NYU-camera
    /// scenes scale the fixed NYU intrinsics by the image size.
    #[arg(long, default_value_t = 1.0, value_parser = image_scale)]
    pub scale: f32,
    /// Camera: the dataset's own (NYU's Kinect at 640x480, KITTI's rig; also spelt nyu or kitti), or random
    /// intrinsics, image size, height, pitch and roll, different in every scene.
    #[arg(long, value_enum, default_value_t = CameraArg::Dataset)]
    pub camera: CameraArg,
    /// With --camera random: the horizontal field of view's range, degrees, as MIN,MAX (default 40,75 indoor,
    /// 70,95 outdoor). Every other draw of a scene is the same with any range.
    #[arg(long, value_name = "MIN,MAX", value_parser = hfov_range)]
    pub hfov_deg: Option<[f32; 2]>,
    /// Lighting and textures: the generators' standard look, or random light intensity, colour and direction,
    /// ambient level, texture scale and contrast.
    #[arg(long, value_enum, default_value_t = AppearanceArg::Standard)]
    pub appearance: AppearanceArg,
    /// Also write OUT/preview.png: a contact sheet of up to 8 images and their depth maps.
    #[arg(long)]
    pub preview: bool,
    /// Read every scene back through the dataset readers and print round-trip figures.
    #[arg(long)]
    pub stats: bool,
    /// With --stats: also write the figures as JSON to this file.
    #[arg(long, requires = "stats")]
    pub json: Option<PathBuf>,
}

/// `--camera`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum CameraArg {
    /// The dataset's own camera.
    #[value(alias = "nyu", alias = "kitti")]
    Dataset,
    /// A random camera per scene.
    Random,
}

/// `--appearance`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum AppearanceArg {
    /// The generators' lighting and textures.
    Standard,
    /// Random lighting and textures per scene.
    Random,
}

/// `--scale`: a number in (0, 4] (a larger image would take minutes per scene to render).
fn image_scale(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if v > 0.0 && v <= 4.0 => Ok(v),
        _ => Err(format!("expected a number in (0, 4], got {s}")),
    }
}

/// `--hfov-deg`: `MIN,MAX` with 10 <= MIN <= MAX <= 150 (a pinhole render beyond that is not a camera).
fn hfov_range(s: &str) -> Result<[f32; 2], String> {
    match super::parse::numbers(s) {
        Some([lo, hi]) if (10.0..=150.0).contains(&lo) && (lo..=150.0).contains(&hi) => {
            Ok([lo as f32, hi as f32])
        }
        _ => Err(format!(
            "expected MIN,MAX in degrees with 10 <= MIN <= MAX <= 150, got {s}"
        )),
    }
}

/// Scenes shown in the preview sheet.
const PREVIEW_SCENES: u64 = 8;

/// Round-trip figures over the dataset (`--stats`).
#[derive(serde::Serialize)]
struct StatsReport {
    kind: &'static str,
    scenes: u64,
    seed: u64,
    scale: f32,
    camera: CameraArg,
    #[serde(skip_serializing_if = "Option::is_none")]
    hfov_deg: Option<[f32; 2]>,
    appearance: AppearanceArg,
    /// Share of valid depth pixels (inside the grid) whose back-projection lands on an occupied GT voxel.
    depth_on_occupied: f64,
    /// Share of in-view occupied voxels hidden more than one voxel behind the visible surface.
    occluded_occupied: f64,
    /// Per class (0 = empty first): scenes whose target holds it.
    classes: Vec<String>,
    scenes_with_class: Vec<u64>,
    voxels_per_class: Vec<u64>,
    seconds_per_scene: f64,
}

impl Args {
    /// What the flags randomise.
    pub fn variation(&self) -> Variation {
        Variation {
            camera: self.camera == CameraArg::Random,
            appearance: self.appearance == AppearanceArg::Random,
            hfov_deg: self.hfov_deg,
        }
    }

    /// The flag combination clap's attributes cannot express.
    pub fn usage_error(&self) -> Option<String> {
        if self.test_scenes > 0 && self.kind != DatasetArg::Kitti {
            return Some(
                "--test-scenes applies only to --kind kitti (NYU has no hidden test split)".into(),
            );
        }
        (self.hfov_deg.is_some() && self.camera != CameraArg::Random)
            .then(|| "--hfov-deg applies only to --camera random".to_string())
    }
}

/// Runs `monomrn synth` (clap and [`Args::usage_error`] checked the flags).
pub fn run(args: Args) -> anyhow::Result<()> {
    Guard::new()
        .writes_folder("--out", &args.out)
        .writes("--json", args.json.as_deref())
        .check()?;
    if args.out.exists() && !args.out.is_dir() {
        anyhow::bail!("--out {} exists and is not a folder", args.out.display());
    }
    let holds_files = std::fs::read_dir(&args.out).is_ok_and(|mut d| d.next().is_some());
    if holds_files && !args.force {
        anyhow::bail!(
            "--out {} is not empty; a dataset is never overwritten (pass --force to replace the folder whole)",
            args.out.display()
        );
    }
    // Written into a staging folder and moved in whole: a failed or killed run leaves no half dataset.
    let staging = stage_beside(&args.out)?;
    let root = staging.path().to_path_buf();
    let bar = ProgressBar::new(args.scenes + args.test_scenes);
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} scenes ({elapsed}, eta {eta})")
            .context("progress bar template")?
            .progress_chars("=> "),
    );
    bar.set_message(format!("synth {:?}", args.kind).to_lowercase());
    let variation = args.variation();
    let previews = Mutex::new(Vec::new());
    let start = Instant::now();
    let written: Vec<PathBuf> = (0..args.scenes)
        .into_par_iter()
        .map(|i| -> anyhow::Result<PathBuf> {
            let (path, view) = match args.kind {
                DatasetArg::Nyu => {
                    let s = nyu_sample_with(args.seed, i, args.scale, variation);
                    (write_nyu(&root, i, &s)?, s.view)
                }
                DatasetArg::Kitti => {
                    let s = kitti_sample_with(args.seed, i, args.scale, variation);
                    (write_kitti(&root, i, &s)?, s.view)
                }
            };
            if args.preview && i < PREVIEW_SCENES {
                let max_m = if args.kind == DatasetArg::Nyu {
                    6.0
                } else {
                    60.0
                };
                let depth =
                    colorize_depth(view.rgb.width(), view.rgb.height(), &view.depth_m, max_m);
                previews
                    .lock()
                    .map_err(|_| anyhow::anyhow!("preview lock poisoned"))?
                    .push((i, view.rgb, depth));
            }
            bar.inc(1);
            Ok(path)
        })
        .collect::<anyhow::Result<_>>()?;
    (0..args.test_scenes)
        .into_par_iter()
        .try_for_each(|j| -> anyhow::Result<()> {
            let s = kitti_sample_with(args.seed, KITTI_TEST_STREAM + j, args.scale, variation);
            write_kitti_test(&root, j, &s)?;
            bar.inc(1);
            Ok(())
        })?;
    let seconds = start.elapsed().as_secs_f64();
    bar.finish_and_clear();
    eprintln!(
        "wrote {} scenes to {} in {seconds:.1} s",
        args.scenes + args.test_scenes,
        args.out.display()
    );
    if args.preview {
        let mut p = previews
            .into_inner()
            .map_err(|_| anyhow::anyhow!("preview lock poisoned"))?;
        p.sort_by_key(|(i, _, _)| *i);
        let pairs: Vec<_> = p.into_iter().map(|(_, rgb, depth)| (rgb, depth)).collect();
        let (columns, tile_w) = if args.kind == DatasetArg::Nyu {
            (2, 400)
        } else {
            (1, 620)
        };
        write_image(
            &root.join(PREVIEW_PNG),
            &contact_sheet(&pairs, columns, tile_w),
        )?;
    }
    let checks = if args.stats {
        Some(check_scenes(&args, &written)?)
    } else {
        None
    };
    replace_folder(staging, &args.out)?;
    if args.preview {
        eprintln!("preview: {}", args.out.join(PREVIEW_PNG).display());
    }
    if let Some(checks) = checks {
        stats(&args, &checks, seconds)?;
    }
    Ok(())
}

/// Every written scene read back through the dataset readers (`--stats`).
fn check_scenes(args: &Args, written: &[PathBuf]) -> anyhow::Result<Vec<SceneCheck>> {
    Ok(written
        .par_iter()
        .map(|p| match args.kind {
            DatasetArg::Nyu => check_nyu(p),
            DatasetArg::Kitti => check_kitti(p),
        })
        .collect::<Result<_, _>>()?)
}

/// Prints (and with `--json` writes) the round-trip figures of [`check_scenes`].
fn stats(args: &Args, checks: &[SceneCheck], seconds: f64) -> anyhow::Result<()> {
    let names: Vec<String> = match args.kind {
        DatasetArg::Nyu => NYU_CLASS_NAMES.iter().map(|s| s.to_string()).collect(),
        DatasetArg::Kitti => KITTI_CLASS_NAMES.iter().map(|s| s.to_string()).collect(),
    };
    let mut total = SceneCheck::default();
    let mut with_class = vec![0u64; names.len()];
    for c in checks {
        total.add(c);
        for (k, &n) in c.class_voxels.iter().enumerate().take(names.len()) {
            with_class[k] += u64::from(n > 0);
        }
    }
    let report = StatsReport {
        kind: if args.kind == DatasetArg::Nyu {
            "nyu"
        } else {
            "kitti"
        },
        scenes: args.scenes,
        seed: args.seed,
        scale: args.scale,
        camera: args.camera,
        hfov_deg: args.hfov_deg,
        appearance: args.appearance,
        depth_on_occupied: total.on_occupied_share(),
        occluded_occupied: total.occluded_share(),
        classes: names.clone(),
        scenes_with_class: with_class.clone(),
        voxels_per_class: total.class_voxels.clone(),
        seconds_per_scene: seconds / args.scenes as f64,
    };
    println!(
        "scenes: {}  seconds/scene: {:.3} (incl. writing)",
        args.scenes, report.seconds_per_scene
    );
    println!(
        "depth pixels on occupied GT voxels: {:.2}% of {}",
        100.0 * report.depth_on_occupied,
        total.valid_pixels
    );
    println!(
        "occupied in-view voxels hidden behind the surface: {:.2}% of {}",
        100.0 * report.occluded_occupied,
        total.occupied_in_view
    );
    println!("{:<16} {:>8} {:>12}", "class", "scenes", "voxels");
    for (k, name) in names.iter().enumerate() {
        println!(
            "{:<16} {:>8} {:>12}",
            name,
            with_class[k],
            total.class_voxels.get(k).copied().unwrap_or(0)
        );
    }
    if let Some(path) = &args.json {
        write_json(path, &report)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn args(kind: DatasetArg, out: &Path, scenes: u64) -> Args {
        Args {
            kind,
            scenes,
            test_scenes: 0,
            seed: 5,
            out: out.to_path_buf(),
            scale: 0.1,
            camera: CameraArg::Dataset,
            hfov_deg: None,
            appearance: AppearanceArg::Standard,
            preview: false,
            stats: false,
            json: None,
            force: false,
        }
    }

    fn files(root: &Path) -> Vec<(PathBuf, Vec<u8>)> {
        let mut out = Vec::new();
        let mut stack = vec![root.to_path_buf()];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    stack.push(p);
                } else {
                    out.push((
                        p.strip_prefix(root).unwrap().to_path_buf(),
                        std::fs::read(&p).unwrap(),
                    ));
                }
            }
        }
        out.sort();
        out
    }

    /// Same seed, same bytes: two runs give identical trees; scene 5 (1-based) lands in NYUtest/.
    #[test]
    fn nyu_same_seed_same_bytes() {
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        run(args(DatasetArg::Nyu, a.path(), 5)).unwrap();
        run(args(DatasetArg::Nyu, b.path(), 5)).unwrap();
        let (fa, fb) = (files(a.path()), files(b.path()));
        assert_eq!(fa.len(), 15);
        assert!(fa == fb, "runs differ");
        assert!(a.path().join("NYUtest/NYU0005_0000.bin").is_file());
        assert!(a.path().join("NYUtrain/NYU0001_0000_color.jpg").is_file());
    }

    /// A random camera: same rooms, a `_camera.txt` per scene with the size of its image; rerunning with NYU's
    /// camera into the same folder removes them (no scene keeps a camera it was not seen with).
    #[test]
    fn nyu_random_camera_files() {
        let dir = tempfile::tempdir().unwrap();
        let mut a = args(DatasetArg::Nyu, dir.path(), 2);
        a.camera = CameraArg::Random;
        a.appearance = AppearanceArg::Random;
        run(a).unwrap();
        let train = dir.path().join("NYUtrain");
        let scenes =
            ssc_core::nyu::list_scenes(dir.path(), ssc_core::nyu::NyuSplit::Train).unwrap();
        assert_eq!(scenes.len(), 2);
        for s in &scenes {
            let cam = ssc_core::nyu::read_camera(&s.camera_path).unwrap();
            let img = image::open(&s.color_path).unwrap();
            assert_eq!(
                cam.image_size,
                [img.width() as usize, img.height() as usize]
            );
        }
        let random_bin = std::fs::read(train.join("NYU0001_0000.bin")).unwrap();
        let mut again = args(DatasetArg::Nyu, dir.path(), 2);
        again.force = true; // the set is replaced whole: the random cameras' files go with it
        run(again).unwrap();
        assert!(!train.join("NYU0001_0000_camera.txt").exists());
        let nyu_bin = std::fs::read(train.join("NYU0001_0000.bin")).unwrap();
        // Same room (labels after the 76-byte header), another camera pose.
        assert_eq!(random_bin[76..], nyu_bin[76..]);
        assert_ne!(random_bin[12..76], nyu_bin[12..76]);
    }

    /// `--hfov-deg` changes the lens alone: the same rooms, poses and image sizes as the default random
    /// cameras, every field of view inside the range; it is refused without random cameras.
    #[test]
    fn nyu_hfov_range_changes_only_the_lens() {
        let camera_files = |hfov_deg: Option<[f32; 2]>| {
            let dir = tempfile::tempdir().unwrap();
            let mut a = args(DatasetArg::Nyu, dir.path(), 4);
            a.camera = CameraArg::Random;
            a.hfov_deg = hfov_deg;
            run(a).unwrap();
            let scenes =
                ssc_core::nyu::list_scenes(dir.path(), ssc_core::nyu::NyuSplit::Train).unwrap();
            scenes
                .iter()
                .map(|s| {
                    let cam = ssc_core::nyu::read_camera(&s.camera_path).unwrap();
                    (cam, std::fs::read(&s.bin_path).unwrap())
                })
                .collect::<Vec<_>>()
        };
        let (default, narrow) = (camera_files(None), camera_files(Some([30.0, 32.0])));
        assert_eq!(narrow.len(), 4);
        for ((d, d_bin), (n, n_bin)) in default.iter().zip(&narrow) {
            assert_eq!(d_bin, n_bin, "room and pose");
            assert_eq!(d.image_size, n.image_size);
            let hfov = 2.0
                * (0.5 * n.image_size[0] as f64 / n.intrinsics.fx)
                    .atan()
                    .to_degrees();
            assert!((30.0 - 0.01..=32.0 + 0.01).contains(&hfov), "{hfov}");
        }
        let mut refused = args(DatasetArg::Nyu, Path::new("unused"), 1);
        refused.hfov_deg = Some([30.0, 75.0]);
        assert!(refused.usage_error().unwrap().contains("--camera random"));
        assert!(hfov_range("75,30").is_err() && hfov_range("30").is_err());
        assert_eq!(hfov_range("30, 75"), Ok([30.0, 75.0]));
    }

    /// KITTI layout: frames enumerate through the reader, `--stats --json` writes the report, `--preview` the sheet.
    #[test]
    fn kitti_layout_stats_preview() {
        let dir = tempfile::tempdir().unwrap();
        let json = dir.path().join("stats.json");
        let mut a = args(DatasetArg::Kitti, dir.path(), 2);
        a.scale = 0.05;
        a.stats = true;
        a.preview = true;
        a.json = Some(json.clone());
        run(a).unwrap();
        let seq = dir.path().join("dataset/sequences/00");
        assert_eq!(
            ssc_core::kitti::frames(&seq).unwrap(),
            vec!["000000", "000005"]
        );
        assert!(seq.join("image_2_depth/000005.png").is_file());
        let report: serde_json::Value =
            serde_json::from_slice(&std::fs::read(json).unwrap()).unwrap();
        assert!(report["depth_on_occupied"].as_f64().unwrap() >= 0.95);
        assert!(dir.path().join("preview.png").is_file());
    }

    /// Bad flags are refused by clap (exit 2) before anything runs.
    #[test]
    fn rejects_bad_scale_and_zero_scenes() {
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            args: Args,
        }
        let parse = |extra: &[&str]| {
            let base = ["synth", "--kind", "nyu", "--out", "x"];
            <Cli as clap::Parser>::try_parse_from(base.iter().chain(extra)).map(|c| c.args.scale)
        };
        for (flags, says) in [
            (&["--scale", "0"][..], "--scale"),
            (&["--scale", "4.5"], "--scale"),
            (&["--scale", "big"], "--scale"),
            (&["--scenes", "0"], "--scenes"),
        ] {
            let err = parse(flags).unwrap_err();
            assert_eq!(
                err.kind(),
                clap::error::ErrorKind::ValueValidation,
                "{flags:?}"
            );
            assert!(err.to_string().contains(says), "{flags:?}: {err}");
        }
        assert_eq!(parse(&["--scale", "4"]).unwrap(), 4.0);
    }
}
