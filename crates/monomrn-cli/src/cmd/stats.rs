//! `monomrn stats`: trainable parameters and MACs per module of a config's model, and the MS-GRU's dense and
//! actual sparse MACs per iteration on a scene ([`monomrn::model::cost`]).
//!
//! The sparse MACs need a mask: the model grid's ground-truth occupancy of a scene (what a trained model's mask
//! approximates). `--scene` takes an NYU `.bin`, a SemanticKITTI `.label` or a label `.npy` at the evaluation
//! resolution; without it a synthetic scene of the config's dataset kind is generated (`--seed`).

use std::fmt::Write as _;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use monomrn::config::{DatasetKind, MonoMrnConfig};
use monomrn::model::MonoMrn;
use monomrn::model::cost::{ModelCost, model_cost, occupancy_from_labels};

use crate::guard::Guard;
use crate::output::write_json;

/// Flags of `monomrn stats`.
#[derive(clap::Args)]
#[command(after_help = "Examples:\n  \
    monomrn stats --config configs/nyu.toml\n  \
    monomrn stats --config configs/nyu.toml --scene fixtures/nyu/NYU0001_0000.bin --json nyu-stats.json\n  \
    monomrn stats --config configs/kitti.toml --seed 3\n\n\
    MACs are per sample and forward pass (convolutions and linear layers). The GRU's sparse MACs are rulebook\n\
    pairs x channels on the scene's occupancy at the model grid (NYU .bin, KITTI .label or an eval-grid .npy).")]
pub struct Args {
    /// Model config (TOML).
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Scene whose occupancy is the MS-GRU mask: NYU .bin, SemanticKITTI .label, or a label .npy of the
    /// evaluation grid. Default: a synthetic scene of the config's dataset.
    #[arg(long, value_name = "FILE")]
    pub scene: Option<PathBuf>,
    /// Seed of the synthetic scene used without --scene.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Also write the report as JSON to FILE (atomically).
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

/// Labels of a scene at `config`'s evaluation grid (C order), from a file or a synthetic scene.
///
/// # Errors
/// A file that cannot be read or whose grid does not match the config.
pub fn scene_labels(
    config: &MonoMrnConfig,
    scene: Option<&Path>,
    seed: u64,
) -> anyhow::Result<Vec<u8>> {
    let eval_dims = config.grid.eval_dims();
    let eval_voxels: usize = eval_dims.iter().product();
    let labels = match scene {
        Some(path) => match path.extension().and_then(|e| e.to_str()) {
            Some("bin") => {
                let vol = ssc_core::nyu::read_bin(path)?;
                ssc_core::nyu::targets(&vol)
                    .with_context(|| format!("downsampling {}", path.display()))?
                    .0
            }
            Some("label") => ssc_core::kitti::read_target(path)?,
            Some("npy") => {
                let a = ssc_core::npy::read_labels(path)?;
                if a.shape != eval_dims {
                    bail!(
                        "{}: label grid {:?}, the config's evaluation grid is {eval_dims:?}",
                        path.display(),
                        a.shape
                    );
                }
                a.labels
            }
            _ => bail!(
                "{}: unknown scene format (expected .bin, .label or .npy)",
                path.display()
            ),
        },
        None => match config.dataset.kind {
            DatasetKind::Nyu => {
                // Scale 0.1: only the label volume is used, so render a tiny image.
                let s = ssc_synth::dataset::nyu_sample(seed, 0, 0.1);
                ssc_core::nyu::targets(&s.volume)
                    .context("downsampling the synthetic NYU scene")?
                    .0
            }
            DatasetKind::Kitti => {
                let s = ssc_synth::dataset::kitti_sample(seed, 0, 0.1);
                let lut = ssc_core::labels::kitti_remap_lut();
                ssc_core::labels::kitti_remap(&s.labels, &lut)
            }
        },
    };
    if labels.len() != eval_voxels {
        let what = scene.map_or("the synthetic scene".to_string(), |p| {
            p.display().to_string()
        });
        bail!(
            "{what}: {} voxels, the config's evaluation grid {eval_dims:?} has {eval_voxels}",
            labels.len()
        );
    }
    Ok(labels)
}

fn giga(v: u64) -> f64 {
    v as f64 / 1e9
}

fn mega(v: usize) -> f64 {
    v as f64 / 1e6
}

/// The human-readable table.
pub fn table(s: &ModelCost) -> String {
    let mut t = String::new();
    let _ = writeln!(
        t,
        "{:<18} {:>12} {:>14}",
        "module", "params (M)", "dense GMACs"
    );
    for m in &s.modules {
        let _ = writeln!(
            t,
            "{:<18} {:>12.3} {:>14.2}",
            m.name,
            mega(m.params),
            giga(m.macs)
        );
    }
    let _ = writeln!(
        t,
        "{:<18} {:>12.3} {:>14.2}",
        "total",
        mega(s.total_params),
        giga(s.total_dense_macs)
    );
    let g = &s.gru;
    let _ = writeln!(t);
    let _ = writeln!(
        t,
        "MS-GRU: {:.2} M parameters, {} iteration(s)",
        mega(g.params),
        g.iterations
    );
    let _ = writeln!(
        t,
        "  dense  GMACs per iteration: {:.2}",
        giga(g.dense_macs_per_iteration)
    );
    if let (Some(sp), Some(a), Some(d)) = (
        g.sparse_macs_per_iteration,
        g.active_voxels,
        g.candidate_voxels,
    ) {
        let _ = writeln!(
            t,
            "  sparse GMACs per iteration: {:.2} ({:.1}% of dense; |A| = {a}, candidate outputs = {d}, grid = {})",
            giga(sp),
            100.0 * sp as f64 / g.dense_macs_per_iteration.max(1) as f64,
            g.grid_voxels
        );
    }
    if let Some(total) = s.total_sparse_macs {
        let _ = writeln!(
            t,
            "total GMACs with the MS-GRU on this scene: {:.2}",
            giga(total)
        );
    }
    t
}

/// Runs `monomrn stats`.
pub fn run(args: Args) -> anyhow::Result<()> {
    Guard::new()
        .reads("the config", &args.config)
        .reads_opt("the scene", args.scene.as_deref())
        .writes("--json", args.json.as_deref())
        .check()?;
    let config = MonoMrnConfig::load(&args.config)?;
    let labels = scene_labels(&config, args.scene.as_deref(), args.seed)?;
    let occupancy = occupancy_from_labels(&labels, config.grid.dims, config.grid.eval_upsample);
    let device = burn::prelude::Device::flex();
    let model = MonoMrn::init(&config, &device);
    let stats = model_cost(&model, Some(&occupancy)).context("building the MS-GRU rulebooks")?;
    let mut out = std::io::stdout().lock();
    out.write_all(table(&stats).as_bytes())?;
    if let Some(path) = &args.json {
        write_json(path, &stats)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo(p: &str) -> PathBuf {
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")).join(p)
    }

    /// The real NYU0001 scene gives the 60x36x60 target; its occupancy drives the GRU's sparse MACs, which
    /// are a fraction of the dense 171.99 G; the JSON has the documented keys.
    #[test]
    fn nyu_fixture_scene_and_json_schema() {
        let config = MonoMrnConfig::load(&repo("configs/nyu.toml")).unwrap();
        let labels =
            scene_labels(&config, Some(&repo("fixtures/nyu/NYU0001_0000.bin")), 0).unwrap();
        assert_eq!(labels.len(), 60 * 36 * 60);
        let occ = occupancy_from_labels(&labels, config.grid.dims, 1);
        let model = MonoMrn::init(&config, &burn::prelude::Device::flex());
        let stats = model_cost(&model, Some(&occ)).unwrap();
        let sparse = stats.gru.sparse_macs_per_iteration.unwrap();
        assert!(sparse > 0 && sparse < stats.gru.dense_macs_per_iteration / 2);
        let json = serde_json::to_value(&stats).unwrap();
        for key in ["total_params", "modules", "gru"] {
            assert!(json.get(key).is_some(), "{key}");
        }
        for key in [
            "params",
            "dense_macs_per_iteration",
            "sparse_macs_per_iteration",
        ] {
            assert!(json["gru"].get(key).is_some(), "gru.{key}");
        }
        assert!(table(&stats).contains("171.99"));
    }

    /// Unknown scene formats and wrong grids are one-line errors naming the file.
    #[test]
    fn bad_scenes_are_reported() {
        let config = MonoMrnConfig::load(&repo("configs/kitti.toml")).unwrap();
        let e = scene_labels(&config, Some(Path::new("scene.txt")), 0)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("scene.txt") && e.contains("unknown scene format"),
            "{e}"
        );
        let e = scene_labels(&config, Some(&repo("fixtures/nyu/NYU0001_0000.bin")), 0)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("NYU0001_0000.bin") && e.contains("[256, 256, 32]"),
            "{e}"
        );
    }
}
