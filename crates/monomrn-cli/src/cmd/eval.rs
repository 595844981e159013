//! `monomrn eval`: scores a checkpoint on a dataset split with MonoScene's protocol, coarse (`y0`) and final
//! (`yN`) outputs side by side.

use std::path::PathBuf;

use anyhow::Context;
use monomrn::config::MonoMrnConfig;
use monomrn::data::{Split, SscDataset};
use monomrn::model::MonoMrn;
use monomrn::train::{InitialMask, NoEvents, evaluate_with, load_checkpoint};

use crate::guard::Guard;
use crate::output::write_json;
use crate::report::{depth_metrics_text, mask_report_text, report_skipped};

/// Dataset split to evaluate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SplitArg {
    /// Training scenes.
    Train,
    /// Validation scenes (NYU: the test scenes, as in MonoScene; KITTI: sequence 08).
    Val,
    /// Test scenes (NYU: NYUtest; KITTI: sequence 08, the official test sequences have no labels).
    Test,
    /// `predict` only: what a benchmark server scores (KITTI: sequences 11-21, labels withheld; NYU: NYUtest).
    Benchmark,
}

impl SplitArg {
    /// The refusal of `--split benchmark` by a command that scores (its labels are withheld).
    pub fn scoring_error(self) -> Option<String> {
        (self == SplitArg::Benchmark).then(|| {
            "--split benchmark has no labels to score (its predictions are for the benchmark's server: \
             monomrn predict)"
                .to_string()
        })
    }
}

/// Flags of `monomrn eval`.
#[derive(clap::Args)]
#[command(after_help = "Examples:
  monomrn eval --checkpoint runs/tiny --data data/synth-nyu --split test
  monomrn eval --checkpoint runs/tiny/latest.ckpt --data data/synth-nyu --json scores.json

A run directory means its best.ckpt (best validation mIoU), or latest.ckpt when there is no best.ckpt.
JSON: {\"coarse\": <metric JSON>, \"final\": <metric JSON>, \"mask\": {\"m0\": {\"coverage\", \"precision\",
\"recall\", \"iou\"}, \"steps\": [{... of the mask step t ran on, \"active\", \"candidate_outputs\", \"macs\",
\"dense_macs\"}], \"final\": {...}}, \"initial_mask\", \"fps\", \"samples\", \"checkpoint\", \"split\",
\"skipped_scenes\": [{\"scene\", \"file\", \"problem\"}] (those --skip-bad left out)}.
Mask counts pool over the split; step costs are means per sample.")]
pub struct Args {
    #[command(flatten)]
    pub input: EvalInput,
    /// Write the scores as JSON to FILE.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Run the MRN from the ground-truth occupancy instead of the predicted m0: the MRN's upper bound.
    #[arg(long)]
    pub oracle_mask: bool,
}

/// What `eval`, `robustness` and `predict` run: a checkpoint on one split of a dataset.
#[derive(clap::Args)]
pub struct EvalInput {
    #[command(flatten)]
    pub device: super::DeviceArg,
    /// A run directory or a .ckpt file.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Dataset root.
    #[arg(long)]
    pub data: PathBuf,
    /// Split to run on.
    #[arg(long, value_enum, default_value_t = SplitArg::Test)]
    pub split: SplitArg,
    /// Samples per forward pass (default: the config's train.batch_size).
    #[arg(long, value_parser = super::parse::at_least_one)]
    pub batch_size: Option<usize>,
    /// Use only the first N scenes of the split.
    #[arg(long, value_parser = super::parse::at_least_one)]
    pub max_samples: Option<usize>,
    #[command(flatten)]
    pub skip_bad: super::SkipBadArg,
    #[command(flatten)]
    pub uncarved: super::UncarvedArg,
}

/// An opened [`EvalInput`]: the model, its config and the split's samples.
pub struct OpenedEval {
    /// The checkpoint file that was loaded.
    pub path: PathBuf,
    /// The config stored in the checkpoint.
    pub config: MonoMrnConfig,
    /// The trained model.
    pub model: MonoMrn,
    /// The split's samples (truncated by `--max-samples`).
    pub dataset: SscDataset,
    /// Samples per forward pass.
    pub batch: usize,
    /// The device the model is on.
    pub device: burn::prelude::Device,
}

impl EvalInput {
    /// The output guard with what this input reads: the checkpoint (a run folder's files and the checkpoint it
    /// resolves to) and every file of the dataset. The command adds its outputs and checks it.
    pub fn guard(&self) -> Guard {
        Guard::new()
            .reads_checkpoint(&self.checkpoint)
            .reads_dataset(&self.data)
    }

    /// Loads the checkpoint and opens the split, so that `eval`, `robustness` and `predict` read them the same
    /// way; the scenes `--skip-bad` leaves out are reported.
    pub fn open(&self) -> anyhow::Result<OpenedEval> {
        let device = self.device.device()?;
        let (mut model, mut config, path) = load_checkpoint(&self.checkpoint, &device)?;
        self.uncarved.apply(&mut model, &mut config);
        let split = split_of(self.split);
        let mut dataset =
            SscDataset::open_with(&self.data, &config, split, self.skip_bad.policy())?;
        report_skipped(dataset.skipped());
        if let Some(n) = self.max_samples {
            dataset.truncate(n);
        }
        let batch = self.batch_size.unwrap_or(config.train.batch_size).max(1);
        Ok(OpenedEval {
            path,
            config,
            model,
            dataset,
            batch,
            device,
        })
    }
}

/// The library's split for a `--split` flag.
pub(crate) fn split_of(arg: SplitArg) -> Split {
    match arg {
        SplitArg::Train => Split::Train,
        SplitArg::Val => Split::Val,
        SplitArg::Test => Split::Test,
        SplitArg::Benchmark => Split::Benchmark,
    }
}

/// Runs `monomrn eval`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let OpenedEval {
        path,
        model,
        dataset,
        batch,
        device,
        ..
    } = {
        args.input
            .guard()
            .writes("--json", args.json.as_deref())
            .check()?;
        args.input.open()?
    };
    let skipped = dataset.skipped().to_vec();
    let initial_mask = if args.oracle_mask {
        InitialMask::Oracle
    } else {
        InitialMask::Predicted
    };
    let scores = evaluate_with(
        &model,
        std::sync::Arc::new(dataset),
        batch,
        &device,
        &mut NoEvents,
        initial_mask,
    )
    .with_context(|| format!("evaluating {}", path.display()))?;

    let (c, f) = (&scores.coarse, &scores.r#final);
    let mut out = String::new();
    out.push_str(&format!(
        "{} samples of {:?}, {:.2} samples/s\n",
        scores.samples, args.input.split, scores.fps
    ));
    out.push_str(&format!("{:<14}{:>10}{:>10}\n", "", "coarse", "final"));
    for (name, a, b) in [
        (
            "SC precision",
            c.completion.precision,
            f.completion.precision,
        ),
        ("SC recall", c.completion.recall, f.completion.recall),
        ("SC IoU", c.completion.iou, f.completion.iou),
    ] {
        out.push_str(&format!("{name:<14}{:>10.4}{:>10.4}\n", a, b));
    }
    for (i, name) in c.classes.iter().enumerate() {
        out.push_str(&format!(
            "{name:<14}{:>10.4}{:>10.4}\n",
            c.ssc.iou[i], f.ssc.iou[i]
        ));
    }
    out.push_str(&format!(
        "{:<14}{:>10.4}{:>10.4}\n",
        "mIoU", c.ssc.miou, f.ssc.miou
    ));
    out.push_str(&mask_report_text(&scores.mask));
    if let Some(d) = &scores.depth {
        out.push_str(&format!("predicted depth: {}\n", depth_metrics_text(d)));
    }
    use std::io::Write;
    std::io::stdout().write_all(out.as_bytes())?;
    if let Some(json_path) = &args.json {
        let mut report = serde_json::json!({
            "coarse": scores.coarse,
            "final": scores.r#final,
            "fps": scores.fps,
            "samples": scores.samples,
            "mask": scores.mask,
            "initial_mask": if args.oracle_mask { "oracle" } else { "predicted" },
            "checkpoint": path.display().to_string(),
            "split": format!("{:?}", args.input.split).to_lowercase(),
            "skipped_scenes": skipped,
        });
        if let Some(d) = &scores.depth {
            report["depth"] = serde_json::json!(d);
        }
        write_json(json_path, &report)?;
    }
    Ok(())
}
