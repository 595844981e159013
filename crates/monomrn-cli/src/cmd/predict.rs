//! `monomrn predict`: a checkpoint over a whole dataset split, every frame's prediction written in the layout
//! its benchmark expects ([`monomrn::predict`]), with a progress bar.

use std::io::IsTerminal;
use std::path::PathBuf;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use monomrn::predict::{PredictionSource, file_digest, predict};

use super::eval::{EvalInput, OpenedEval};
use crate::output::write_json;

/// Flags of `monomrn predict`.
#[derive(clap::Args)]
#[command(after_help = "Examples:
  monomrn predict --checkpoint runs/kitti --data data/kitti --split benchmark --out submission
  monomrn predict --checkpoint runs/nyu --data data/nyu --split test --out preds/nyu

SemanticKITTI: OUT/sequences/XX/predictions/NNNNNN.label (uint16 raw ids, 256x256x32, the submission layout;
--split benchmark is sequences 11-21, every frame with an image) and OUT/sequences/XX/scenes/NNNNNN.json.
NYUv2: OUT/NYUxxxx_0000.npy (uint8 60x36x60) and OUT/NYUxxxx_0000.scene.json (see infer's scene.json).
Files are written atomically. OUT/predict.json and every scene file record the checkpoint's digest and the
split; a rerun skips a frame only when its scene file records the same and its labels check out (size and
header), predicts the others again, and refuses a folder of another checkpoint or split. A frame that cannot
be read is reported by name and the others go on; the exit status is 1 when any failed.")]
pub struct Args {
    #[command(flatten)]
    pub input: EvalInput,
    /// Output folder (created; one process at a time).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Write the summary (frames written, already there, failed with their errors, and the scenes --skip-bad
    /// left out) as JSON to FILE.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
}

/// Runs `monomrn predict`.
pub fn run(args: Args) -> anyhow::Result<()> {
    args.input
        .guard()
        .writes("--json", args.json.as_deref())
        .writes_folder("--out", &args.out)
        .check()?;
    let opened: OpenedEval = args.input.open()?;
    let dataset = &opened.dataset;
    let source = PredictionSource {
        checkpoint_digest: file_digest(&opened.path)
            .with_context(|| format!("reading checkpoint {}", opened.path.display()))?,
        split: format!("{:?}", args.input.split).to_lowercase(),
        uncarved: args.input.uncarved.uncarved,
    };
    let bar = if args.quiet || !std::io::stderr().is_terminal() {
        ProgressBar::hidden()
    } else {
        ProgressBar::with_draw_target(Some(dataset.len() as u64), ProgressDrawTarget::stderr())
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:30} {pos}/{len} frames  [{elapsed_precise}<{eta_precise}]",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let summary = predict(
        &opened.model,
        dataset,
        &source,
        &args.out,
        opened.batch,
        &opened.device,
        &mut |done, _| bar.set_position(done as u64),
    )?;
    bar.finish_and_clear();
    if let Some(json) = &args.json {
        let mut record = serde_json::to_value(&summary).context("serialising the summary")?;
        record["skipped_scenes"] = serde_json::json!(dataset.skipped());
        write_json(json, &record)?;
    }
    for f in &summary.failed {
        eprintln!("error: {}: {}", f.name, f.error);
    }
    println!(
        "{}: {} frames written, {} already there, {} failed; predictions in {}",
        opened.path.display(),
        summary.written,
        summary.skipped,
        summary.failed.len(),
        args.out.display()
    );
    if !summary.failed.is_empty() {
        anyhow::bail!(
            "{} of {} frames failed (listed above)",
            summary.failed.len(),
            dataset.len()
        );
    }
    Ok(())
}
