//! One module per subcommand: each has an `Args` (its flags, with `--help` text) and a `run`.

pub mod ablate;
pub mod bench;
pub mod bench_model;
pub mod bench_sparse;
pub mod convert;
pub mod corrupt;
pub mod demo;
pub mod eval;
pub mod infer;
pub mod predict;
pub mod robustness;
pub mod score;
pub mod stats;
pub mod synth;
pub mod train;

use monomrn::compute::{Compute, OpenDevice};
use monomrn::config::DatasetKind;

/// A dataset convention named on the command line (`synth --kind`, `score --dataset`, `demo --dataset`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum DatasetArg {
    /// NYUv2: indoor, 12 classes.
    Nyu,
    /// SemanticKITTI: outdoor, 20 classes.
    Kitti,
}

impl From<DatasetArg> for DatasetKind {
    fn from(d: DatasetArg) -> Self {
        match d {
            DatasetArg::Nyu => DatasetKind::Nyu,
            DatasetArg::Kitti => DatasetKind::Kitti,
        }
    }
}

/// Value parsers shared by the subcommands' flags, so that clap refuses a bad value (exit 2) before anything
/// is loaded.
pub mod parse {
    /// A count of at least 1 (`--threads`, `--channels`, `--max-train-samples`, ...).
    pub fn at_least_one(s: &str) -> Result<usize, String> {
        match s.parse::<usize>() {
            Ok(n) if n >= 1 => Ok(n),
            _ => Err(format!("expected a whole number of at least 1, got {s}")),
        }
    }

    /// A count of 1 to `max` `unit`s.
    fn one_to(s: &str, max: usize, unit: &str) -> Result<usize, String> {
        match at_least_one(s) {
            Ok(n) if n <= max => Ok(n),
            _ => Err(format!("expected 1 to {max} {unit}, got {s}")),
        }
    }

    /// A thread count: 1 to 1024 (more would spend seconds creating threads before failing).
    pub fn threads(s: &str) -> Result<usize, String> {
        one_to(s, 1024, "threads")
    }

    /// An epoch count: 1 to [`monomrn::config::MAX_EPOCHS`].
    pub fn epochs(s: &str) -> Result<usize, String> {
        one_to(s, monomrn::config::MAX_EPOCHS, "epochs")
    }

    /// A positive, finite number of minutes.
    pub fn minutes(s: &str) -> Result<f64, String> {
        match s.parse::<f64>() {
            Ok(m) if m.is_finite() && m > 0.0 => Ok(m),
            _ => Err(format!("expected a positive number of minutes, got {s}")),
        }
    }

    /// A `--set KEY=VALUE` override whose key is a field of the config schema and whose value has the field's
    /// type. The schema is the same for every config, so this is checked on the embedded preset; whether the
    /// overrides make sense together is the config validation's to say, once they are applied.
    pub fn config_override(s: &str) -> Result<String, String> {
        monomrn::config::MonoMrnConfig::synth_tiny()
            .with_override(s)
            .map(|_| s.to_string())
            .map_err(|e| e.to_string())
    }

    /// Exactly `N` comma-separated numbers (spaces around each allowed), or `None`: the shape of
    /// `--intrinsics` and `--hfov-deg`, whose parsers check the values.
    pub fn numbers<const N: usize>(s: &str) -> Option<[f64; N]> {
        let v: Vec<f64> = s
            .split(',')
            .map(|x| x.trim().parse().ok())
            .collect::<Option<_>>()?;
        v.try_into().ok()
    }

    /// A finite angle in degrees.
    pub fn degrees(s: &str) -> Result<f64, String> {
        match s.parse::<f64>() {
            Ok(a) if a.is_finite() => Ok(a),
            _ => Err(format!("expected a finite angle in degrees, got {s}")),
        }
    }
}

/// `--skip-bad`, for every command that reads a dataset split.
#[derive(clap::Args, Clone, Copy, Debug)]
pub struct SkipBadArg {
    /// Leave out the scenes whose files are missing or unreadable (a FIFO, a device, a folder or a link to
    /// one), reporting each, instead of refusing the dataset; the JSON outputs list them.
    #[arg(long)]
    pub skip_bad: bool,
}

impl SkipBadArg {
    /// What the dataset does with such a scene.
    pub fn policy(self) -> monomrn::data::BadScenes {
        if self.skip_bad {
            monomrn::data::BadScenes::Skip
        } else {
            monomrn::data::BadScenes::Refuse
        }
    }
}

/// `--uncarved`, for every command that runs a checkpoint on images.
#[derive(clap::Args, Clone, Copy, Debug)]
pub struct UncarvedArg {
    /// Read the network's arg-max as it is: leave filled the voxels that the model's own depth sees through,
    /// which a checkpoint with depth.carve_margin_m reads as empty.
    #[arg(long)]
    pub uncarved: bool,
}

impl UncarvedArg {
    /// Turns the checkpoint's carving off in the loaded model and its config, when asked.
    pub fn apply(
        self,
        model: &mut monomrn::model::MonoMrn,
        config: &mut monomrn::config::MonoMrnConfig,
    ) {
        if self.uncarved {
            model.settings.depth.carve_margin_m = None;
            config.depth.carve_margin_m = None;
        }
    }
}

/// A backend named on the command line (`--device`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum DeviceChoice {
    /// Burn's Flex CPU backend, threads and SIMD on (always built).
    Flex,
    /// Burn's wgpu backend: a GPU through Vulkan, Metal or DX12, or Mesa's lavapipe on the CPU (cargo feature
    /// `wgpu`).
    Wgpu,
    /// Burn's CUDA backend (cargo feature `cuda`; it cannot be built offline).
    Cuda,
}

/// `--device`, for every subcommand that computes. The one place where a backend is chosen.
#[derive(clap::Args, Clone, Copy, Debug)]
pub struct DeviceArg {
    /// Backend to compute on.
    #[arg(long = "device", value_enum, default_value_t = DeviceChoice::Flex)]
    pub choice: DeviceChoice,
}

/// `--recompute`, shared by the commands that train.
#[derive(clap::Args, Clone, Copy)]
pub struct RecomputeArg {
    /// Recompute the elementwise ops' outputs in the backward pass instead of keeping them (Burn's gradient
    /// checkpointing): about a quarter less memory per training step (kitti.toml: 5.1 -> 3.7 GiB of heap),
    /// the same gradients, 2-16 % more time.
    #[arg(long = "recompute")]
    pub on: bool,
}

impl DeviceArg {
    /// The library's backend for the flag.
    pub fn compute(self) -> Compute {
        match self.choice {
            DeviceChoice::Flex => Compute::Flex,
            DeviceChoice::Wgpu => Compute::Wgpu,
            DeviceChoice::Cuda => Compute::Cuda,
        }
    }

    /// Opens the device; a GPU backend's adapter is logged, so that a run says what it ran on.
    ///
    /// # Errors
    /// The backend is not built in, or has no adapter (one line naming what was looked for).
    pub fn open(self) -> anyhow::Result<OpenDevice> {
        let opened = self.compute().open()?;
        if self.choice != DeviceChoice::Flex {
            eprintln!("device: {}", opened.adapter);
        }
        Ok(opened)
    }

    /// [`Self::open`]'s device alone.
    ///
    /// # Errors
    /// As [`Self::open`].
    pub fn device(self) -> anyhow::Result<burn::prelude::Device> {
        self.open().map(|o| o.device)
    }
}
