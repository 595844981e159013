//! `monomrn demo`: the whole system on a fresh machine, no downloads. Synthesizes a scene with a seed that no
//! shipped model was trained on (an NYU-style room, or with `--dataset kitti` a SemanticKITTI-style street),
//! runs the shipped checkpoint of that kind on its rendered image (both predict their own depth; the rendered
//! depth map only judges it, and feeds a model that reads depth files), writes every `monomrn infer`
//! output plus the ground truth panels, and prints SC IoU / mIoU against the scene's own ground truth
//! (MonoScene's protocol, [`ssc_core::metrics`]).
//!
//! The shipped checkpoints are `assets/demo.ckpt` (indoor) and `assets/demo-kitti.ckpt` (outdoor) of the source
//! tree (a few MB each; read from the path the binary was built from, so `cargo run --release -- demo` works
//! from any folder of the checkout). A missing one stops the demo with a one-line error naming the file; it
//! never shows an untrained result as a demo.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use image::RgbImage;
use monomrn::config::{DatasetKind, MonoMrnConfig};
use monomrn::infer::{
    CameraPlacement, PlacementSource, SceneDescription, SensorView, prepare_input, run_inference,
};
use monomrn::train::load_checkpoint;
use ssc_core::camera::Intrinsics;
use ssc_core::depth::DepthMap;
use ssc_core::grid::VoxelGrid;
use ssc_synth::dataset::{kitti_sample, nyu_sample};

use super::DatasetArg;
use crate::guard::Guard;
use crate::output_set::{INPUT_PNG, output_names, write_outputs};
use crate::report::{AgreementReport, Outcome};

/// The shipped indoor demo checkpoint, relative to the workspace root.
pub const DEMO_CHECKPOINT: &str = "assets/demo.ckpt";
/// The shipped outdoor demo checkpoint, relative to the workspace root.
pub const DEMO_KITTI_CHECKPOINT: &str = "assets/demo-kitti.ckpt";
/// The workspace root this binary was built from.
const WORKSPACE_ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");

/// Seed of the demo scene. Synthetic training sets come from `monomrn synth --seed S` (default 42; the docs'
/// examples use 1); 20261214 is neither, so the demo scene is one the shipped models have never seen (scene
/// index 0 of this seed's streams; `synth::dataset::scene_rng`).
pub const DEMO_SEED: u64 = 20_261_214;

/// What the demo shows of one dataset kind.
struct DemoKind {
    /// The shipped checkpoint, relative to the workspace root.
    checkpoint: &'static str,
    /// The default `--out`.
    default_out: &'static str,
    /// How the printed report names the scene.
    scene_name: &'static str,
}

fn demo_kind(kind: DatasetKind) -> DemoKind {
    match kind {
        DatasetKind::Nyu => DemoKind {
            checkpoint: DEMO_CHECKPOINT,
            default_out: "monomrn-demo",
            scene_name: "synthetic NYU-style room",
        },
        DatasetKind::Kitti => DemoKind {
            checkpoint: DEMO_KITTI_CHECKPOINT,
            default_out: "monomrn-demo-kitti",
            scene_name: "synthetic SemanticKITTI-style street",
        },
    }
}

/// Flags of `monomrn demo`.
#[derive(clap::Args)]
#[command(after_help = "Examples:\n  \
    monomrn demo\n  \
    monomrn demo --dataset kitti\n  \
    monomrn demo --out /tmp/demo --seed 7\n\n\
    Synthesizes an NYU-style room or, with --dataset kitti, a SemanticKITTI-style street (seed\n\
    20261214 by default, not a training seed), runs the shipped checkpoint assets/demo.ckpt or\n\
    assets/demo-kitti.ckpt on its image (and its depth map only for a checkpoint that reads one),\n\
    writes prediction.npy (and prediction.label for a street), depth.npy (the predicted depth),\n\
    scene.json, input.png, scene.ply, scene.glb, render.png (GT | prediction | difference) and\n\
    viewer.html, and prints SC IoU / mIoU and the depth's error against the scene's ground truth.")]
pub struct Args {
    #[command(flatten)]
    pub device: super::DeviceArg,
    /// Output folder [default: monomrn-demo, or monomrn-demo-kitti for a street].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Seed of the synthesized scene.
    #[arg(long, default_value_t = DEMO_SEED)]
    pub seed: u64,
    /// The scene to synthesize: an NYU-style room (assets/demo.ckpt) or a SemanticKITTI-style street
    /// (assets/demo-kitti.ckpt) [default: nyu, or the kind of the --checkpoint given].
    #[arg(long, value_enum)]
    pub dataset: Option<DatasetArg>,
    /// Use this checkpoint (file or run directory, of the --dataset's kind) instead of the shipped one.
    #[arg(long, value_name = "RUN")]
    pub checkpoint: Option<PathBuf>,
}

/// A synthesized scene as `infer` would receive it, with its ground truth on the evaluation grid.
struct DemoScene {
    rgb: RgbImage,
    depth: DepthMap,
    intrinsics: Intrinsics,
    placement: CameraPlacement,
    target: Vec<u8>,
}

impl DemoScene {
    /// Scene 0 of `seed`, rendered at the size the synthetic datasets are (NYU at the model's input width).
    fn synthesize(kind: DatasetKind, seed: u64, config: &MonoMrnConfig) -> anyhow::Result<Self> {
        match kind {
            DatasetKind::Nyu => {
                let scale =
                    config.dataset.image_size[0] as f32 / ssc_core::nyu::NYU_IMAGE_WIDTH as f32;
                let sample = nyu_sample(seed, 0, scale);
                let (target, _) = ssc_core::nyu::targets(&sample.volume)?;
                let cam_from_world = sample
                    .volume
                    .cam_from_world()
                    .context("the synthesized camera pose is singular")?
                    .map(|r| r.map(f64::from));
                let rgb = sample.view.rgb;
                let (iw, ih) = (rgb.width() as usize, rgb.height() as usize);
                Ok(Self {
                    depth: DepthMap::new(iw, ih, sample.view.depth_m)?,
                    intrinsics: ssc_core::nyu::NYU_INTRINSICS.scaled(
                        iw as f64 / ssc_core::nyu::NYU_IMAGE_WIDTH as f64,
                        ih as f64 / ssc_core::nyu::NYU_IMAGE_HEIGHT as f64,
                    ),
                    placement: CameraPlacement {
                        cam_from_world,
                        eval_grid: VoxelGrid::nyu_target(sample.volume.vox_origin_m),
                        source: PlacementSource::Scene,
                    },
                    rgb,
                    target,
                })
            }
            DatasetKind::Kitti => {
                // Full size, as `synth --kind kitti` writes it; `prepare_input` crops it like the dataset.
                let sample = kitti_sample(seed, 0, 1.0);
                let target = sample.target();
                let rgb = sample.view.rgb;
                let (iw, ih) = (rgb.width() as usize, rgb.height() as usize);
                Ok(Self {
                    depth: DepthMap::new(iw, ih, sample.view.depth_m)?,
                    intrinsics: sample.calib.intrinsics(),
                    placement: CameraPlacement {
                        cam_from_world: sample.calib.tr,
                        eval_grid: VoxelGrid::semantic_kitti(),
                        source: PlacementSource::Scene,
                    },
                    rgb,
                    target,
                })
            }
        }
    }
}

/// The shipped checkpoint of `kind`, or an error naming the missing file.
fn shipped_checkpoint(kind: DatasetKind) -> anyhow::Result<PathBuf> {
    let root =
        std::fs::canonicalize(WORKSPACE_ROOT).unwrap_or_else(|_| PathBuf::from(WORKSPACE_ROOT));
    let p = root.join(demo_kind(kind).checkpoint);
    if !p.is_file() {
        anyhow::bail!(
            "the shipped demo checkpoint {} is missing (this build has no trained demo model; pass --checkpoint RUN)",
            p.display()
        );
    }
    Ok(p)
}

/// Runs `monomrn demo`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let started = Instant::now();
    let requested = args.dataset.map(DatasetKind::from);
    let ckpt = match &args.checkpoint {
        Some(p) => p.clone(),
        None => shipped_checkpoint(requested.unwrap_or(DatasetKind::Nyu))?,
    };
    let opened = args.device.open()?;
    let device = opened.device.clone();
    let t = Instant::now();
    let (model, config, ckpt_path) = load_checkpoint(&ckpt, &device)?;
    let load_s = t.elapsed().as_secs_f64();
    let kind = requested.unwrap_or(config.dataset.kind);
    let shown = demo_kind(kind);
    if config.dataset.kind != kind {
        anyhow::bail!(
            "checkpoint {} is a {} model; the {} needs a {} model",
            ckpt_path.display(),
            config.dataset.kind,
            shown.scene_name,
            kind
        );
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(shown.default_out));
    // After loading, which writes nothing: the default folder depends on the checkpoint's kind.
    Guard::new()
        .reads_checkpoint(&ckpt)
        .writes_into("--out", &out, output_names())
        .check()?;

    let t = Instant::now();
    let scene_data = DemoScene::synthesize(kind, args.seed, &config)?;
    let synth_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let (iw, ih) = (scene_data.rgb.width(), scene_data.rgb.height());
    let name = PathBuf::from(format!("synthetic scene (seed {})", args.seed));
    let input = prepare_input(
        &config,
        &name,
        &scene_data.rgb,
        Some((&name, &scene_data.depth)),
        scene_data.intrinsics,
        scene_data.placement,
    )?;
    let prepare_s = t.elapsed().as_secs_f64();
    let [w, h] = config.dataset.image_size;
    if [iw as usize, ih as usize] != [w, h] {
        tracing::info!("rendered {iw}x{ih}, model input {w}x{h}");
    }
    let (target, depth) = (&scene_data.target, &scene_data.depth);

    let prediction = run_inference(&model, &input, &device)?;
    let title = format!("monomrn demo: {}, seed {}", shown.scene_name, args.seed);
    let scene = SceneDescription::new(
        &input.placement,
        &input.fit,
        &config.dataset.kind.label_set(),
    );
    let t = Instant::now();
    let files = write_outputs(
        &out,
        &config,
        &input,
        &scene,
        &prediction,
        Some(target),
        &title,
    )?;
    let write_s = t.elapsed().as_secs_f64();

    println!("checkpoint   {}", ckpt_path.display());
    println!(
        "scene        {}, seed {} (input image: {})",
        shown.scene_name,
        args.seed,
        out.join(INPUT_PNG).display()
    );
    let agreement = AgreementReport::new(&SensorView::new(&scene, depth), &prediction);
    Outcome {
        adapter: &opened.adapter,
        config: &config,
        prediction: &prediction,
        ground_truth: Some(target),
        agreement: Some(&agreement),
        stages: &[
            ("load checkpoint", load_s),
            ("synthesize + render scene", synth_s),
            ("prepare inputs", prepare_s),
        ],
        write_s,
        started,
        out: &out,
        files: &files,
    }
    .print()?;
    Ok(())
}
