//! `monomrn train`: trains a model from a TOML config on a dataset folder, with a progress bar, validation
//! after every epoch, `metrics.jsonl`, a plot and resumable checkpoints in the run directory.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use monomrn::config::MonoMrnConfig;
use monomrn::data::BadScene;
use monomrn::train::{
    EpochReport, EvalScores, Objective, RunInfo, StepReport, StopReason, TrainEvents, TrainOptions,
    train_for,
};

use crate::guard::Guard;
use crate::output::write_json;
use crate::report::report_skipped;

/// Flags of `monomrn train`.
#[derive(clap::Args)]
#[command(after_help = "Examples:
  monomrn synth --kind nyu --scenes 240 --out data/synth-nyu
  monomrn train --config configs/synth-tiny.toml --data data/synth-nyu --out runs/tiny --max-minutes 15
  monomrn train --config configs/synth-tiny.toml --data data/synth-nyu --out runs/frustum --set train.frustum_loss=true
  monomrn train --config runs/tiny/config.toml --data data/synth-nyu --out runs/tiny --resume
  monomrn train --config configs/kitti.toml --data KITTI --out runs/kitti --recompute

The run directory receives config.toml (the resolved config), run.json (seed, git revision, Burn version,
the dataset's digest, the scenes --skip-bad left out),
metrics.jsonl (one JSON object per step and per epoch), plot.png, latest.ckpt and best.ckpt (best final mIoU).
Killing the process loses at most the steps since the last checkpoint; --resume continues exactly there.")]
pub struct Args {
    #[command(flatten)]
    pub device: super::DeviceArg,
    /// Model and training config (TOML), e.g. configs/synth-tiny.toml.
    #[arg(long)]
    pub config: PathBuf,
    /// Dataset root (NYU: holds NYUtrain/ and NYUtest/; KITTI: dataset/sequences/).
    #[arg(long)]
    pub data: PathBuf,
    /// Run directory (created if needed).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run in --out from its latest.ckpt (the config must be the run's).
    #[arg(long)]
    pub resume: bool,
    /// Stop cleanly before this many minutes of wall time, keeping time for a last validation and checkpoint.
    #[arg(long, value_parser = super::parse::minutes)]
    pub max_minutes: Option<f64>,
    /// Override train.epochs of the config.
    #[arg(long, value_parser = super::parse::epochs)]
    pub epochs: Option<usize>,
    /// Override train.seed of the config.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override any config field, e.g. --set mrn.iterations=3 --set projection.mrn=sight (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = super::parse::config_override)]
    pub overrides: Vec<String>,
    /// Write latest.ckpt every N steps as well as at every epoch end (0: epoch ends only).
    #[arg(long, default_value_t = 20)]
    pub checkpoint_every: u64,
    /// Train on the first N training scenes only.
    #[arg(long, value_parser = super::parse::at_least_one)]
    pub max_train_samples: Option<usize>,
    /// Validate on the first N validation scenes only (0: no validation).
    #[arg(long)]
    pub max_val_samples: Option<usize>,
    /// Write a JSON summary (stop reason, steps, last validation, best mIoU) to FILE.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// No progress bar and no epoch lines.
    #[arg(long, short)]
    pub quiet: bool,
    #[command(flatten)]
    pub skip_bad: super::SkipBadArg,
    #[command(flatten)]
    pub recompute: super::RecomputeArg,
}

/// Flags of `monomrn train-depth`: those of `train`.
#[derive(clap::Args)]
#[command(after_help = "Examples:
  monomrn train-depth --config configs/synth-tiny-rgb.toml --data data/depth-train --out runs/depth --epochs 6 --set train.batch_size=4 --set train.lr=1e-3
  monomrn train --config configs/synth-tiny-rgb.toml --data data/mix-scene --out runs/rgb --set depth.stage=runs/depth/latest.ckpt

scripts/demo-data.sh writes both data sets. The depth stage learns better with a smaller learning rate and larger batches than the scene model's (docs/depth.md).

Trains the depth stage of a depth.source = \"stage\" config alone, by the SILog loss against the training
split's depth maps, validated by its depth metrics (best.ckpt: the lowest RMS). A scene model trained with
depth.stage naming the result reads its frozen predictions, and takes its validation RMS as
depth.rms_error_m. Same run directory, resume and --max-minutes as train.")]
pub struct DepthArgs {
    #[command(flatten)]
    pub train: Args,
}

/// Runs `monomrn train-depth`.
pub fn run_depth(args: DepthArgs) -> anyhow::Result<()> {
    run_for(Objective::Depth, args.train)
}

/// Runs `monomrn train`.
pub fn run(args: Args) -> anyhow::Result<()> {
    run_for(Objective::Scene, args)
}

fn run_for(objective: Objective, args: Args) -> anyhow::Result<()> {
    Guard::new()
        .reads("the config", &args.config)
        .reads_dataset(&args.data)
        .owns_folder("a file of the run", &args.out)
        .writes_into(
            "--out",
            &args.out,
            // `--config RUN/config.toml --resume` reads the run's own config, which the run rewrites as it was.
            monomrn::train::RUN_FILES
                .into_iter()
                .filter(|&name| name != monomrn::train::RUN_CONFIG),
        )
        .writes("--json", args.json.as_deref())
        .check()?;
    let mut config = MonoMrnConfig::load(&args.config)?.with_overrides(&args.overrides)?;
    if let Some(e) = args.epochs {
        config.train.epochs = e;
    }
    if let Some(s) = args.seed {
        config.train.seed = s;
    }
    config
        .validate()
        .with_context(|| format!("config {} after overrides", args.config.display()))?;
    let options = TrainOptions {
        data_root: args.data.clone(),
        run_dir: args.out.clone(),
        resume: args.resume,
        max_minutes: args.max_minutes,
        checkpoint_every_steps: args.checkpoint_every,
        max_train_samples: args.max_train_samples,
        max_val_samples: args.max_val_samples,
        stop_after_steps: None,
        device: args.device.device()?,
        recompute: args.recompute.on,
        run_info: RunInfo {
            git_revision: git_revision(),
        },
        bad_scenes: args.skip_bad.policy(),
    };
    let mut progress = Progress::new(args.quiet);
    let summary = train_for(objective, &config, &options, &mut progress)
        .with_context(|| format!("training into {}", args.out.display()))?;
    progress.bar.finish_and_clear();
    if !args.quiet {
        let how = match summary.stop {
            StopReason::Finished => "finished",
            StopReason::TimeBudget => "stopped at the time budget (resume with --resume)",
        };
        eprintln!(
            "{how} after {} of {} steps; run in {}",
            summary.step,
            summary.total_steps,
            args.out.display()
        );
    }
    if let Some(path) = &args.json {
        write_json(path, &summary)?;
    }
    Ok(())
}

/// `git rev-parse HEAD` of the working directory, when git and a repository are there.
pub(crate) fn git_revision() -> Option<String> {
    let out = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// Progress bar (stderr, hidden when stderr is not a terminal or with --quiet) plus one line per epoch; `ablate`
/// shows each variant's training with it too.
pub(crate) struct Progress {
    pub(crate) bar: ProgressBar,
    quiet: bool,
    started: Instant,
    /// Whether the scenes the datasets left out are reported (`ablate` reports them once, for the study).
    pub(crate) report_skipped: bool,
}

impl Progress {
    pub(crate) fn new(quiet: bool) -> Self {
        let bar = if quiet || !std::io::stderr().is_terminal() {
            ProgressBar::hidden()
        } else {
            ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr())
        };
        bar.set_style(
            ProgressStyle::with_template(
                "{bar:30} {pos}/{len} steps  {msg}  [{elapsed_precise}<{eta_precise}]",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        Self {
            bar,
            quiet,
            started: Instant::now(),
            report_skipped: true,
        }
    }

    fn line(&self, text: String) {
        if !self.quiet {
            self.bar.suspend(|| eprintln!("{text}"));
        }
    }
}

fn scores_text(v: &EvalScores) -> String {
    format!(
        "SC IoU {:.3} / {:.3}, mIoU {:.3} / {:.3} (coarse / final)",
        v.coarse.completion.iou, v.r#final.completion.iou, v.coarse.ssc.miou, v.r#final.ssc.miou
    )
}

impl TrainEvents for Progress {
    fn on_skipped(&mut self, scenes: &[BadScene]) {
        if self.report_skipped {
            self.bar.suspend(|| report_skipped(scenes));
        }
    }

    fn on_start(&mut self, step: u64, total_steps: u64, _batches_per_epoch: u64) {
        self.bar.set_length(total_steps);
        self.bar.set_position(step);
        if step > 0 {
            self.line(format!("resuming at step {step} of {total_steps}"));
        }
    }

    fn on_step(&mut self, r: &StepReport) {
        self.bar.set_position(r.step);
        self.bar.set_message(format!(
            "epoch {} loss {:.3} lr {:.2e} {:.2} samples/s",
            r.epoch + 1,
            r.loss,
            r.lr,
            r.samples_per_s
        ));
    }

    fn on_validation_start(&mut self, samples: usize) {
        self.bar
            .set_message(format!("validating on {samples} scenes"));
    }

    fn on_epoch(&mut self, r: &EpochReport) {
        let val = match (&r.val, &r.depth_val) {
            (Some(v), _) => scores_text(v),
            (None, Some(d)) => format!(
                "depth abs_rel {:.3}, RMS {:.3} m, delta1 {:.3}",
                d.abs_rel, d.rmse, d.delta1
            ),
            (None, None) => "no validation split".to_string(),
        };
        let best = if r.is_best { " (best)" } else { "" };
        self.line(format!(
            "epoch {} step {} train loss {:.4}; {val}{best} [{:.0} s]",
            r.epoch + 1,
            r.step,
            r.train_loss,
            self.started.elapsed().as_secs_f64()
        ));
    }

    fn on_checkpoint(&mut self, path: &Path) {
        tracing::debug!(path = %path.display(), "checkpoint written");
    }
}
