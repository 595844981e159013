//! `monomrn infer`: a checkpoint on the user's own image and camera. Input handling (image fitting, depth and
//! pose files, default camera placement) is [`monomrn::infer`]; this file parses flags, writes the outputs
//! through one [`ssc_export::write_scene`] call and prints timings. [`write_outputs`] and
//! [`print_report`] are shared with `monomrn demo`.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use image::RgbImage;
use monomrn::config::{DatasetKind, MonoMrnConfig};
use monomrn::infer::DepthAgreement;
use monomrn::infer::{
    CameraPlacement, DepthFormat, PlacementSource, Prediction, PreparedInput, SceneDescription,
    SensorView, default_placement, prepare_input, read_depth, read_pose, run_inference,
};
use monomrn::loss::GridOccupancy;
use monomrn::train::load_checkpoint;
use ssc_core::camera::Intrinsics;
use ssc_core::metrics::{MetricReport, SscMetrics};
use ssc_export::{ExportCamera, SceneExport, write_scene};

use crate::output::mask_report_text;

/// Name of the label grid written by `infer` and `demo`.
pub const PREDICTION_NPY: &str = "prediction.npy";
/// Name of the SemanticKITTI submission file (KITTI models only).
pub const PREDICTION_LABEL: &str = "prediction.label";
/// Name of the model-size input image.
pub const INPUT_PNG: &str = "input.png";
/// Name of the grid's placement and cameras ([`SceneDescription`]).
pub const SCENE_JSON: &str = "scene.json";

/// `--depth-format` values.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum DepthFormatArg {
    /// `.npy` = float metres; `.png` = the checkpoint dataset's encoding (NYU: bit-rotated mm; KITTI: x256).
    Auto,
    /// SSCNet/NYU 16-bit PNG (millimetres, bits rotated by 3).
    NyuPng,
    /// KITTI depth-benchmark 16-bit PNG (depth x 256).
    KittiPng,
    /// Plain 16-bit PNG of millimetres (raw RGB-D camera output).
    MmPng,
    /// float32 (H, W) `.npy` of metres.
    Npy,
}

impl From<DepthFormatArg> for DepthFormat {
    fn from(f: DepthFormatArg) -> Self {
        match f {
            DepthFormatArg::Auto => DepthFormat::Auto,
            DepthFormatArg::NyuPng => DepthFormat::NyuPng,
            DepthFormatArg::KittiPng => DepthFormat::KittiPng,
            DepthFormatArg::MmPng => DepthFormat::MillimetrePng,
            DepthFormatArg::Npy => DepthFormat::Npy,
        }
    }
}

/// `--free-space` values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum FreeSpace {
    /// Set the voxels the depth map sees through (more than two voxels in front of its surface) to empty.
    Carve,
    /// Write the network's prediction as it is.
    Keep,
}

/// Flags of `monomrn infer`.
#[derive(clap::Args)]
#[command(
    group(clap::ArgGroup::new("camera").required(true).args(["intrinsics", "calib"])),
    after_help = "Examples:\n  \
    monomrn infer --checkpoint runs/nyu --image room.jpg --depth room_depth.png --intrinsics 518.86,518.86,320,240 --out out/room\n  \
    monomrn infer --checkpoint runs/kitti/best.ckpt --image 000000.png --calib calib.txt --out out/kitti\n\n\
    The image may have any size: a KITTI-sized frame is cropped top-left to the model input, any other image is\n\
    centre-cropped to the model's aspect ratio and resized, the intrinsics with it; the principal point must lie\n\
    inside the image. Without --pose the camera is placed as in the dataset preset (NYU: 1.18 m above the floor\n\
    looking level at a room grid starting 0.5 m ahead; KITTI with --calib: calib.txt's Tr and SemanticKITTI's grid).\n\
    Writes prediction.npy (+ prediction.label for KITTI models: raw ids, ready for submission), input.png,\n\
    scene.ply, scene.glb, render.png and viewer.html; nothing is written when an input is bad."
)]
pub struct Args {
    #[command(flatten)]
    pub device: super::DeviceArg,
    /// Checkpoint file, or a run directory (its best.ckpt, else latest.ckpt).
    #[arg(long, value_name = "RUN")]
    pub checkpoint: PathBuf,
    /// RGB image (PNG, JPEG, ...), any size.
    #[arg(long, value_name = "RGB")]
    pub image: PathBuf,
    /// Depth map of the image, same size (required unless the model has a depth head).
    #[arg(long, value_name = "D")]
    pub depth: Option<PathBuf>,
    /// How to decode --depth.
    #[arg(long, value_enum, default_value = "auto")]
    pub depth_format: DepthFormatArg,
    /// Pinhole intrinsics of the image in pixels: fx,fy,cx,cy.
    #[arg(long, value_name = "FX,FY,CX,CY", value_parser = parse_intrinsics, allow_negative_numbers = true)]
    pub intrinsics: Option<Intrinsics>,
    /// KITTI calib.txt: P2 gives the intrinsics, Tr the camera placement (unless --pose).
    #[arg(long, value_name = "FILE")]
    pub calib: Option<PathBuf>,
    /// 4x4 camera-to-world (grid frame) pose, 16 numbers row-major (numpy.savetxt of a 4x4 array).
    #[arg(long, value_name = "FILE")]
    pub pose: Option<PathBuf>,
    /// Ground truth on the model's evaluation grid (.npy labels, NYU .bin, or KITTI .label): adds GT and
    /// difference panels and prints SC IoU / mIoU.
    #[arg(long, value_name = "FILE")]
    pub gt: Option<PathBuf>,
    /// Output folder (created; an earlier run's outputs in it are replaced as one set, other files are kept).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// With --depth: what to do with the voxels the depth map sees as free space. A sensor that sees through a
    /// voxel proves it empty; the network, which sees only its input, may still fill it.
    #[arg(long, value_enum, default_value = "carve")]
    pub free_space: FreeSpace,
    /// Write the report (scores, masks, depth agreement, timings) as JSON to FILE.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

/// `infer --json`: what the text report says.
#[derive(serde::Serialize)]
struct InferReport {
    checkpoint: PathBuf,
    image: PathBuf,
    scene: SceneDescription,
    /// Against `--gt`.
    scores: Option<Outputs<MetricReport>>,
    masks: monomrn::mask_stats::MaskReport,
    /// Against `--depth`.
    depth_agreement: Option<AgreementReport>,
    timings_s: monomrn::infer::StageTimings,
    files: Vec<PathBuf>,
}

/// How the outputs agree with the depth map: the network's coarse and final outputs, then what was written
/// after carving the free space (absent with `--free-space keep`).
#[derive(serde::Serialize)]
pub struct AgreementReport {
    coarse: DepthAgreement,
    r#final: DepthAgreement,
    carved: Option<DepthAgreement>,
    /// Voxels of the final output that carving emptied.
    carved_voxels: usize,
}

/// One value for the coarse output y0 and one for the final output.
#[derive(serde::Serialize)]
pub struct Outputs<T> {
    coarse: T,
    r#final: T,
}

/// Runs `monomrn infer`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let started = Instant::now();
    let opened = args.device.open()?;
    let device = opened.device.clone();
    let t = Instant::now();
    let (model, config, ckpt_path) = load_checkpoint(&args.checkpoint, &device)?;
    let load_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let image = read_image(&args.image)?;
    let depth = match &args.depth {
        Some(p) => Some(read_depth(
            p,
            args.depth_format.into(),
            config.dataset.kind,
        )?),
        None => None,
    };
    let (intrinsics, calib_pose) = camera_from_args(&args)?;
    let placement = match (&args.pose, calib_pose) {
        (Some(p), _) => CameraPlacement {
            cam_from_world: read_pose(p)?,
            source: PlacementSource::PoseFile,
            ..default_placement(&config)?
        },
        (None, Some(tr)) if config.dataset.kind == DatasetKind::Kitti => CameraPlacement {
            cam_from_world: tr,
            eval_grid: ssc_core::grid::VoxelGrid::semantic_kitti(),
            source: PlacementSource::CalibTr,
        },
        (None, _) => default_placement(&config)?,
    };
    let input = prepare_input(
        &config,
        &args.image,
        &image,
        args.depth.as_deref().zip(depth.as_ref()),
        intrinsics,
        placement,
    )?;
    let gt = match &args.gt {
        Some(p) => Some(read_ground_truth(p, &input, &config)?),
        None => None,
    };
    let prepare_s = t.elapsed().as_secs_f64();

    let mut prediction = run_inference(&model, &input, &device)?;
    let title = format!("monomrn infer: {}", args.image.display());
    let scene = SceneDescription::new(
        &input.placement,
        &input.fit,
        &config.dataset.kind.label_set(),
    );
    let agreement = depth.as_ref().map(|d| {
        let view = SensorView::new(&scene, d);
        let mut a = AgreementReport::new(&view, &prediction);
        if args.free_space == FreeSpace::Carve {
            a.carve(&view, &mut prediction.final_labels);
        }
        a
    });
    let t = Instant::now();
    let files = write_outputs(
        &args.out,
        &config,
        &input,
        &scene,
        &prediction,
        gt.as_deref(),
        &title,
    )?;
    let write_s = t.elapsed().as_secs_f64();

    println!("checkpoint   {}", ckpt_path.display());
    let f = &input.fit;
    println!(
        "image        {}x{} -> crop {}x{} at ({}, {}) -> model input {}x{}; intrinsics fx={:.3} fy={:.3} cx={:.3} cy={:.3}",
        image.width(),
        image.height(),
        f.crop_size[0],
        f.crop_size[1],
        f.crop_origin[0],
        f.crop_origin[1],
        f.model_size[0],
        f.model_size[1],
        f.intrinsics.fx,
        f.intrinsics.fy,
        f.intrinsics.cx,
        f.intrinsics.cy
    );
    let scores = match &gt {
        Some(gt) => Some(print_scores(&config, &prediction, gt)?),
        None => None,
    };
    if let Some(a) = &agreement {
        print_agreement(a);
    }
    let masks = print_masks(&config, &prediction, gt.as_deref())?;
    print_report(
        &opened.adapter,
        &[
            ("load checkpoint", load_s),
            ("read + prepare inputs", prepare_s),
        ],
        &prediction,
        write_s,
        started,
    );
    print_files(&args.out, &files);
    if let Some(path) = &args.json {
        let report = InferReport {
            checkpoint: ckpt_path,
            image: args.image.clone(),
            scene,
            scores,
            masks,
            depth_agreement: agreement,
            timings_s: prediction.timings.clone(),
            files,
        };
        crate::output::write_json(path, &report)?;
    }
    Ok(())
}

impl AgreementReport {
    /// The network's coarse and final outputs against the depth map's `view`; nothing carved.
    pub fn new(view: &SensorView, prediction: &Prediction) -> Self {
        Self {
            coarse: view.agreement(&prediction.coarse_labels),
            r#final: view.agreement(&prediction.final_labels),
            carved: None,
            carved_voxels: 0,
        }
    }

    /// Empties the voxels of `labels` (the final output) that the depth map sees as free, and scores the
    /// result.
    fn carve(&mut self, view: &SensorView, labels: &mut [u8]) {
        self.carved_voxels = view.carve(labels);
        self.carved = Some(view.agreement(labels));
    }
}

/// Prints how the outputs agree with the depth map.
pub fn print_agreement(a: &AgreementReport) {
    println!(
        "depth agreement ({} voxels seen free, {} depth pixels in the grid):",
        a.r#final.seen_free_voxels, a.r#final.surface_pixels
    );
    let carved = a.carved.as_ref().map(|c| ("carved", c));
    for (name, x) in [("coarse y0", &a.coarse), ("final", &a.r#final)]
        .into_iter()
        .chain(carved)
    {
        println!(
            "  {name:<10} free-space violations {:>6.2}%  surface hits {:>6.2}%",
            100.0 * x.free_space_violations,
            100.0 * x.surface_hits
        );
    }
    if a.carved.is_some() {
        println!(
            "  carving the seen free space emptied {} voxels of the final output (--free-space keep: none)",
            a.carved_voxels
        );
    }
}

/// Decodes an image as RGB8, naming the file on failure.
pub fn read_image(path: &Path) -> anyhow::Result<RgbImage> {
    Ok(ssc_core::files::read_image(path)
        .with_context(|| format!("reading image {}", path.display()))?
        .to_rgb8())
}

/// `--intrinsics`: four finite numbers, the focal lengths positive (where the principal point may lie
/// depends on the image, which `prepare_input` checks).
fn parse_intrinsics(s: &str) -> Result<Intrinsics, String> {
    let numbers: Result<Vec<f64>, _> = s.split(',').map(|v| v.trim().parse::<f64>()).collect();
    match numbers.as_deref() {
        Ok(&[fx, fy, cx, cy]) if [fx, fy, cx, cy].iter().all(|v| v.is_finite()) => {
            if fx > 0.0 && fy > 0.0 {
                Ok(Intrinsics { fx, fy, cx, cy })
            } else {
                Err(format!(
                    "the focal lengths must be positive, got fx={fx} fy={fy}"
                ))
            }
        }
        _ => Err(format!("expected four numbers fx,fy,cx,cy, got {s}")),
    }
}

/// The intrinsics (and, with --calib, calib.txt's `Tr` = cam_from_velo).
fn camera_from_args(args: &Args) -> anyhow::Result<(Intrinsics, Option<[[f64; 4]; 4]>)> {
    if let Some(k) = args.intrinsics {
        return Ok((k, None));
    }
    let path = args
        .calib
        .as_deref()
        .context("--intrinsics or --calib is required")?;
    let calib = ssc_core::kitti::Calib::read(path)?;
    Ok((calib.intrinsics(), Some(calib.tr)))
}

/// Reads ground truth on the input's evaluation grid: `.npy` labels of exactly that shape, an NYU `.bin`
/// (its 60x36x60 target) or a SemanticKITTI `.label` (with its `.invalid` beside it when present).
fn read_ground_truth(
    path: &Path,
    input: &PreparedInput,
    config: &MonoMrnConfig,
) -> anyhow::Result<Vec<u8>> {
    let dims = input.placement.eval_grid.dims;
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    let (labels, shape) = match ext {
        "npy" => {
            let a = ssc_core::npy::read_labels(path)?;
            (a.labels, a.shape)
        }
        "bin" => {
            let vol = ssc_core::nyu::read_bin(path)?;
            (
                ssc_core::nyu::targets(&vol)?.0,
                ssc_core::grid::VoxelGrid::nyu_target(vol.vox_origin_m)
                    .dims
                    .to_vec(),
            )
        }
        "label" => (
            ssc_core::kitti::read_target(path)?,
            ssc_core::grid::KITTI_DIMS.to_vec(),
        ),
        _ => anyhow::bail!(
            "ground truth {}: expected a .npy, NYU .bin or KITTI .label file",
            path.display()
        ),
    };
    if shape != dims {
        anyhow::bail!(
            "ground truth {} has shape {shape:?}, the model's grid is {dims:?}",
            path.display()
        );
    }
    let classes = config.dataset.num_classes;
    if let Some(bad) = labels
        .iter()
        .find(|&&l| l != ssc_core::labels::IGNORE_LABEL && usize::from(l) >= classes)
    {
        anyhow::bail!(
            "ground truth {} has label {bad}, expected 0..{classes} or 255",
            path.display()
        );
    }
    Ok(labels)
}

/// Writes every output into `dir`. Everything is written into a hidden staging folder beside `dir` first, then
/// moved in (one rename per file, or of the whole folder when `dir` does not exist yet), so a failure leaves no
/// partial output. Returns the final paths.
pub fn write_outputs(
    dir: &Path,
    config: &MonoMrnConfig,
    input: &PreparedInput,
    scene: &SceneDescription,
    prediction: &Prediction,
    ground_truth: Option<&[u8]>,
    title: &str,
) -> anyhow::Result<Vec<PathBuf>> {
    if dir.exists() && !dir.is_dir() {
        anyhow::bail!("--out {} exists and is not a folder", dir.display());
    }
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&parent).with_context(|| format!("creating {}", parent.display()))?;
    let staging = tempfile::Builder::new()
        .prefix(".monomrn-out-")
        .tempdir_in(&parent)
        .with_context(|| format!("creating a staging folder in {}", parent.display()))?;
    let stage = staging.path();
    let grid = input.placement.eval_grid;

    let npy_path = stage.join(PREDICTION_NPY);
    let npy = ssc_core::npy::encode_npy(&npy_path, &grid.dims, &prediction.final_labels)?;
    std::fs::write(&npy_path, npy).with_context(|| format!("writing {}", npy_path.display()))?;
    if config.dataset.kind == DatasetKind::Kitti && grid.dims == ssc_core::grid::KITTI_DIMS {
        ssc_core::kitti::write_prediction_label(
            &stage.join(PREDICTION_LABEL),
            &prediction.final_labels,
        )?;
    }
    let scene_path = stage.join(SCENE_JSON);
    scene
        .write(&scene_path)
        .with_context(|| format!("writing {}", scene_path.display()))?;
    let png_path = stage.join(INPUT_PNG);
    input
        .image_rgb
        .save(&png_path)
        .with_context(|| format!("writing {}", png_path.display()))?;

    let labels = config.dataset.kind.label_set();
    let [w, h] = input.fit.model_size;
    let scene = SceneExport {
        title,
        grid,
        class_names: &labels.class_names,
        palette_rgb: &labels.palette_rgb,
        prediction: &prediction.final_labels,
        coarse: Some(&prediction.coarse_labels),
        ground_truth,
        camera: Some(ExportCamera {
            intrinsics: input.fit.intrinsics,
            cam_from_world: input.placement.cam_from_world,
            image_size: ssc_core::camera::ImageSize {
                width: w,
                height: h,
            },
        }),
        image: Some(&input.image_rgb),
    };
    write_scene(stage, &scene)?;

    let names: Vec<OsString> = std::fs::read_dir(stage)
        .with_context(|| format!("listing {}", stage.display()))?
        .map(|e| e.map(|e| e.file_name()))
        .collect::<Result<_, _>>()
        .with_context(|| format!("listing {}", stage.display()))?;
    if !dir.exists() {
        let kept = staging.keep();
        if let Err(e) = std::fs::rename(&kept, dir) {
            let _ = std::fs::remove_dir_all(&kept);
            return Err(e).with_context(|| format!("moving outputs to {}", dir.display()));
        }
        set_dir_mode(dir);
    } else {
        let owned = [PREDICTION_NPY, PREDICTION_LABEL, INPUT_PNG, SCENE_JSON];
        let owned: Vec<&str> = owned.into_iter().chain(ssc_export::SCENE_FILES).collect();
        crate::output::replace_file_set(stage, dir, &names, &owned)?;
    }
    let mut files: Vec<PathBuf> = names.iter().map(|n| dir.join(n)).collect();
    files.sort();
    Ok(files)
}

/// tempfile creates folders 0700; an output folder is an ordinary one (0755).
fn set_dir_mode(dir: &Path) {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let _ = std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o755));
    }
}

/// SC IoU / mIoU of the coarse and final predictions against `gt` (MonoScene's protocol, 255 ignored).
pub fn score(config: &MonoMrnConfig, labels: &[u8], gt: &[u8]) -> anyhow::Result<MetricReport> {
    let mut m = SscMetrics::new(config.dataset.num_classes);
    m.add_batch(labels, gt)?;
    Ok(m.report(&config.dataset.kind.label_set().class_names))
}

/// Prints the masks' statistics, against `gt` (evaluation-grid labels) when given.
pub fn print_masks(
    config: &MonoMrnConfig,
    prediction: &Prediction,
    gt: Option<&[u8]>,
) -> anyhow::Result<monomrn::mask_stats::MaskReport> {
    let truth = match gt {
        Some(gt) => {
            let f = config.grid.eval_upsample;
            let [x, y, z] = config.grid.eval_dims();
            Some(GridOccupancy::from_labels(gt, [1, x, y, z], f)?)
        }
        None => None,
    };
    let report = prediction.mask_report(truth.as_ref());
    print!("{}", mask_report_text(&report));
    Ok(report)
}

/// Prints the scores of the coarse and final outputs.
pub fn print_scores(
    config: &MonoMrnConfig,
    prediction: &Prediction,
    gt: &[u8],
) -> anyhow::Result<Outputs<MetricReport>> {
    let coarse = score(config, &prediction.coarse_labels, gt)?;
    let final_ = score(config, &prediction.final_labels, gt)?;
    for (name, r) in [("coarse y0", &coarse), ("final", &final_)] {
        println!(
            "{name:<12} SC IoU {:.2}%  precision {:.2}%  recall {:.2}%  SSC mIoU {:.2}%",
            100.0 * r.completion.iou,
            100.0 * r.completion.precision,
            100.0 * r.completion.recall,
            100.0 * r.ssc.miou
        );
    }
    Ok(Outputs {
        coarse,
        r#final: final_,
    })
}

/// Prints the latency of every stage and the peak memory.
pub fn print_report(
    adapter: &str,
    before: &[(&str, f64)],
    prediction: &Prediction,
    write_s: f64,
    started: Instant,
) {
    let t = &prediction.timings;
    println!(
        "latency ({adapter}, {} CPU threads):",
        rayon::current_num_threads()
    );
    for (name, s) in before {
        println!("  {name:<32} {:>9.1} ms", 1e3 * s);
    }
    println!("  {:<32} {:>9.1} ms", "upload tensors", 1e3 * t.upload_s);
    println!("  {:<32} {:>9.1} ms", "forward pass", 1e3 * t.forward_s);
    println!(
        "    {:<30} {:>9.1} ms",
        "encoder + coarse + heads + masks",
        1e3 * t.coarse_and_heads_s
    );
    for (i, (s, step)) in t.mrn_steps_s.iter().zip(&prediction.gru_steps).enumerate() {
        println!(
            "    {:<30} {:>9.1} ms  ({} active voxels)",
            format!("MRN step y{}", i + 1),
            1e3 * s,
            step.active
        );
    }
    println!("  {:<32} {:>9.1} ms", "arg-max to labels", 1e3 * t.argmax_s);
    println!("  {:<32} {:>9.1} ms", "write outputs", 1e3 * write_s);
    println!(
        "  {:<32} {:>9.1} ms",
        "total",
        1e3 * started.elapsed().as_secs_f64()
    );
    match crate::output::peak_rss_mib() {
        Some(mib) => println!("peak memory (VmHWM) {mib:.0} MiB"),
        None => println!("peak memory: unavailable (no /proc/self/status)"),
    }
}

/// Prints where the files are.
pub fn print_files(dir: &Path, files: &[PathBuf]) {
    println!("wrote {} files to {}:", files.len(), dir.display());
    for f in files {
        println!("  {}", f.display());
    }
    println!(
        "open {} in a browser to explore the scene",
        dir.join("viewer.html").display()
    );
}
