//! `monomrn convert`: dataset files to the `.npy` targets the rest of the pipeline reads.
//!
//! `convert nyu-bin FILE.bin --out DIR` does MonoScene's NYU preprocessing ([`ssc_core::nyu::targets`]):
//! `target_1_4.npy` (60, 36, 60) u8, `target_1_16.npy` (15, 9, 15) u8, both [X, Z(height), Y] with labels
//! 0..11 and 255, and `meta.json` with `vox_origin` (m) and `cam_pose` (camera-to-world, row-major 4×4). The
//! input is fully decoded before anything is written, and each file is written atomically.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Serialize;
use ssc_core::grid::{NYU_CRP_DOWNSCALE, NYU_TARGET_DOWNSCALE, VoxelGrid};
use ssc_core::npy::encode_npy;
use ssc_core::nyu::{read_bin, targets};

use crate::guard::Guard;
use crate::output::write_atomic;

/// Flags of `monomrn convert`.
#[derive(clap::Args)]
#[command(after_help = "Examples:\n  \
    monomrn convert nyu-bin NYUtest/NYU0001_0000.bin --out prep/NYU0001_0000\n\n\
    Writes target_1_4.npy (60,36,60) u8, target_1_16.npy (15,9,15) u8 and meta.json (vox_origin, cam_pose).")]
pub struct Args {
    /// What to convert.
    #[command(subcommand)]
    pub what: Conversion,
}

/// The conversions.
#[derive(clap::Subcommand)]
pub enum Conversion {
    /// An NYUv2 SSCNet `.bin` label volume to MonoScene's targets (37->12 classes, 95% rule at 1:4 and 1:16).
    #[command(
        after_help = "Example:\n  monomrn convert nyu-bin NYU0001_0000.bin --out prep/NYU0001_0000"
    )]
    NyuBin {
        /// The `.bin` file (SSCNet format: origin, camera-to-world pose, run-length labels).
        file: PathBuf,
        /// Output folder (created if missing).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
}

/// `meta.json` of a converted NYU scene.
#[derive(Serialize)]
struct NyuMeta {
    /// Scene name (the file stem).
    name: String,
    /// World position (m) of the corner of voxel (0, 0, 0), world [x, y, z].
    vox_origin: [f32; 3],
    /// Camera-to-world pose, row-major 4×4 (the `.bin`'s `cam_pose`).
    cam_pose: [[f32; 4]; 4],
    /// Storage order of the target arrays.
    axes: &'static str,
    /// `target_1_4` voxel size (m).
    voxel_size_1_4_m: f32,
    /// `target_1_16` voxel size (m).
    voxel_size_1_16_m: f32,
}

/// The files `convert nyu-bin` writes: the 1:4 and 1:16 targets and the metadata.
const CONVERTED_FILES: [&str; 3] = ["target_1_4.npy", "target_1_16.npy", "meta.json"];

fn convert_nyu_bin(file: &Path, out: &Path) -> anyhow::Result<()> {
    Guard::new()
        .reads("the scene", file)
        .writes_into("--out", out, CONVERTED_FILES)
        .check()?;
    let vol = read_bin(file)?;
    let (t4, t16) = targets(&vol).with_context(|| format!("converting {}", file.display()))?;
    let full = VoxelGrid::nyu_full(vol.vox_origin_m);
    let (g4, g16) = (
        full.downsampled(NYU_TARGET_DOWNSCALE),
        full.downsampled(NYU_CRP_DOWNSCALE),
    );
    let meta = NyuMeta {
        name: file
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default(),
        vox_origin: vol.vox_origin_m,
        cam_pose: vol.world_from_cam,
        axes: "[X, Z(height), Y]",
        voxel_size_1_4_m: g4.voxel_size_m,
        voxel_size_1_16_m: g16.voxel_size_m,
    };
    let [p4, p16, pm] = CONVERTED_FILES.map(|name| out.join(name));
    let b4 = encode_npy(&p4, &g4.dims, &t4)?;
    let b16 = encode_npy(&p16, &g16.dims, &t16)?;
    let mut bm = serde_json::to_string_pretty(&meta).context("serialising meta.json")?;
    bm.push('\n');
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    write_atomic(&p4, &b4)?;
    write_atomic(&p16, &b16)?;
    write_atomic(&pm, bm.as_bytes())?;
    Ok(())
}

/// Runs `monomrn convert`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.what {
        Conversion::NyuBin { file, out } => convert_nyu_bin(&file, &out),
    }
}
