//! `monomrn demo`: the whole system on a fresh machine, no downloads. Synthesizes an indoor (NYU-style) scene
//! with a seed that no shipped model was trained on, runs the shipped checkpoint on its rendered image and depth,
//! writes every `monomrn infer` output plus the ground truth panels, and prints SC IoU / mIoU against the
//! scene's own ground truth (MonoScene's protocol, [`ssc_core::metrics`]).
//!
//! The shipped checkpoint is `assets/demo.ckpt` of the source tree (a few MB; it is read from the path the binary
//! was built from, so `cargo run --release -- demo` works from any folder of the checkout). Until it exists the
//! demo stops with a one-line error naming the missing file; it never shows an untrained result as a demo.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use monomrn::config::DatasetKind;
use monomrn::infer::{
    CameraPlacement, PlacementSource, SceneDescription, SensorView, prepare_input, run_inference,
};
use monomrn::train::load_checkpoint;
use ssc_core::depth::DepthMap;
use ssc_core::grid::VoxelGrid;
use ssc_synth::dataset::nyu_sample;

use super::infer::{
    AgreementReport, INPUT_PNG, label_set, print_agreement, print_files, print_masks, print_report,
    print_scores, write_outputs,
};

/// The shipped demo checkpoint, relative to the workspace root.
pub const DEMO_CHECKPOINT: &str = "assets/demo.ckpt";
/// The workspace root this binary was built from.
const WORKSPACE_ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");

/// Seed of the demo scene. Synthetic training sets come from `monomrn synth --seed S` (default 42; the docs'
/// examples use 1); 20261214 is neither, so the demo scene is one the shipped model has never seen (scene
/// index 0 of this seed's streams; `synth::dataset::scene_rng`).
pub const DEMO_SEED: u64 = 20_261_214;

/// Flags of `monomrn demo`.
#[derive(clap::Args)]
#[command(after_help = "Examples:\n  \
    monomrn demo\n  \
    monomrn demo --out /tmp/demo --seed 7\n\n\
    Synthesizes an NYU-style room (seed 20261214 by default, not a training seed), runs the shipped checkpoint\n\
    assets/demo.ckpt on its image and depth, writes prediction.npy, input.png, scene.ply, scene.glb, render.png\n\
    (GT | prediction | difference) and viewer.html, and prints SC IoU / mIoU against the scene's ground truth.")]
pub struct Args {
    /// Output folder.
    #[arg(long, value_name = "DIR", default_value = "monomrn-demo")]
    pub out: PathBuf,
    /// Seed of the synthesized scene.
    #[arg(long, default_value_t = DEMO_SEED)]
    pub seed: u64,
    /// Use this checkpoint (file or run directory; an NYU-kind model) instead of the shipped one.
    #[arg(long, value_name = "RUN")]
    pub checkpoint: Option<PathBuf>,
}

/// Runs `monomrn demo`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let started = Instant::now();
    let ckpt = match &args.checkpoint {
        Some(p) => p.clone(),
        None => {
            let root = std::fs::canonicalize(WORKSPACE_ROOT)
                .unwrap_or_else(|_| PathBuf::from(WORKSPACE_ROOT));
            let p = root.join(DEMO_CHECKPOINT);
            if !p.is_file() {
                anyhow::bail!(
                    "the shipped demo checkpoint {} is missing (this build has no trained demo model; pass --checkpoint RUN)",
                    p.display()
                );
            }
            p
        }
    };
    let device = super::device();
    let t = Instant::now();
    let (model, config, ckpt_path) = load_checkpoint(&ckpt, &device)?;
    let load_s = t.elapsed().as_secs_f64();
    if config.dataset.kind != DatasetKind::Nyu {
        anyhow::bail!(
            "checkpoint {} is a {:?} model; the demo scene is indoor (NYU)",
            ckpt_path.display(),
            config.dataset.kind
        );
    }

    // Render at the model's input width (NYU intrinsics scaled with it, as the synthetic dataset does).
    let t = Instant::now();
    let [w, h] = config.dataset.image_size;
    let scale = w as f32 / ssc_core::nyu::NYU_IMAGE_WIDTH as f32;
    let sample = nyu_sample(args.seed, 0, scale);
    let synth_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let (target, _) = ssc_core::nyu::targets(&sample.volume)?;
    let cam_from_world = sample
        .volume
        .cam_from_world()
        .context("the synthesized camera pose is singular")?
        .map(|r| r.map(f64::from));
    let placement = CameraPlacement {
        cam_from_world,
        eval_grid: VoxelGrid::nyu_target(sample.volume.vox_origin_m),
        source: PlacementSource::Scene,
    };
    let rgb = &sample.view.rgb;
    let (iw, ih) = (rgb.width() as usize, rgb.height() as usize);
    let depth = DepthMap::new(iw, ih, sample.view.depth_m.clone())?;
    let intrinsics = ssc_core::nyu::NYU_INTRINSICS.scaled(
        iw as f64 / ssc_core::nyu::NYU_IMAGE_WIDTH as f64,
        ih as f64 / ssc_core::nyu::NYU_IMAGE_HEIGHT as f64,
    );
    let name = PathBuf::from(format!("synthetic scene (seed {})", args.seed));
    let input = prepare_input(
        &config,
        &name,
        rgb,
        Some((&name, &depth)),
        intrinsics,
        placement,
    )?;
    let prepare_s = t.elapsed().as_secs_f64();
    if [iw, ih] != [w, h] {
        tracing::info!("rendered {iw}x{ih}, model input {w}x{h}");
    }

    let prediction = run_inference(&model, &input, &device)?;
    let title = format!("monomrn demo: synthetic room, seed {}", args.seed);
    let scene = SceneDescription::new(&input.placement, &input.fit, &label_set(&config));
    let t = Instant::now();
    let files = write_outputs(
        &args.out,
        &config,
        &input,
        &scene,
        &prediction,
        Some(&target),
        &title,
    )?;
    let write_s = t.elapsed().as_secs_f64();

    println!("checkpoint   {}", ckpt_path.display());
    println!(
        "scene        synthetic NYU-style room, seed {} (input image: {})",
        args.seed,
        args.out.join(INPUT_PNG).display()
    );
    print_scores(&config, &prediction, &target)?;
    print_agreement(&AgreementReport::new(
        &SensorView::new(&scene, &depth),
        &prediction,
    ));
    print_masks(&config, &prediction, Some(&target))?;
    print_report(
        &[
            ("load checkpoint", load_s),
            ("synthesize + render scene", synth_s),
            ("prepare inputs", prepare_s),
        ],
        &prediction,
        write_s,
        started,
    );
    print_files(&args.out, &files);
    Ok(())
}
