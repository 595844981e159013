//! `monomrn score`: SSC metrics of predicted label grids against ground truth, MonoScene's protocol
//! ([`ssc_core::metrics`]).
//!
//! `--pred` and `--gt` are both files or both folders. Folders pair their `.npy` / `.label` files by stem
//! (`000000.label` ↔ `000000.npy`); every prediction needs a ground truth and vice versa. `.npy` files may hold
//! any bool/integer/float dtype whose values are labels; `.label` files are SemanticKITTI raw ids (u16) of the
//! 256×256×32 grid, remapped with the learning map, and a ground-truth `.label` honours the `.invalid` file
//! beside it. Files are scored in parallel (rayon), each thread accumulating its own confusion counts, merged
//! at the end; the first bad file in sorted order is the one reported.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use monomrn::config::DatasetKind;
use rayon::prelude::*;
use ssc_core::grid::KITTI_DIMS;
use ssc_core::kitti::{KITTI_VOXELS, read_label, read_target};
use ssc_core::labels::{kitti_remap, kitti_remap_lut};
use ssc_core::metrics::{MetricReport, SscMetrics};
use ssc_core::npy::{files_with_extensions, read_labels};

use super::DatasetArg;
use crate::guard::Guard;
use crate::output::write_json;

/// Flags of `monomrn score`.
#[derive(clap::Args)]
#[command(after_help = "Examples:\n  \
    monomrn score --dataset nyu --pred pred/NYU0001_0000.npy --gt gt/NYU0001_0000.npy\n  \
    monomrn score --dataset kitti --pred preds/08 --gt dataset/sequences/08/voxels --json val.json\n\n\
    Folders pair files by name (stem); .npy (any integer/float dtype holding labels) or SemanticKITTI .label.\n\
    Only ground-truth voxels other than 255 count; counts accumulate over all files (MonoScene's SSCMetrics).")]
pub struct Args {
    /// Label set: nyu (12 classes) or kitti (SemanticKITTI, 20 classes).
    #[arg(long, value_enum)]
    pub dataset: DatasetArg,
    /// Predicted labels: one .npy/.label file or a folder of them.
    #[arg(long, value_name = "PATH")]
    pub pred: PathBuf,
    /// Ground-truth labels (255 = ignore): one file or a folder, like --pred.
    #[arg(long, value_name = "PATH")]
    pub gt: PathBuf,
    /// Also write the metric JSON (docs/design.md §5) to FILE, atomically.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

/// One prediction and its ground truth.
struct Pair {
    pred: PathBuf,
    gt: PathBuf,
}

/// Whether a role is prediction or ground truth (only `.label` ground truth reads `.invalid`).
#[derive(Clone, Copy)]
enum Role {
    Pred,
    Gt,
}

/// The `.npy`/`.label` files of `dir` keyed by stem, sorted; two files with one stem are an error.
fn label_files(dir: &Path) -> anyhow::Result<Vec<(String, PathBuf)>> {
    let out = files_with_extensions(dir, &["npy", "label"])
        .with_context(|| format!("reading folder {}", dir.display()))?;
    if let Some(w) = out.windows(2).find(|w| w[0].0 == w[1].0) {
        bail!(
            "{} and {} have the same name; keep one",
            w[0].1.display(),
            w[1].1.display()
        );
    }
    Ok(out)
}

/// Pairs `--pred` with `--gt` (file with file, or folder with folder by stem).
fn pair_up(pred: &Path, gt: &Path) -> anyhow::Result<Vec<Pair>> {
    for p in [pred, gt] {
        if !p.exists() {
            bail!("{}: no such file or folder", p.display());
        }
    }
    match (pred.is_dir(), gt.is_dir()) {
        (false, false) => Ok(vec![Pair {
            pred: pred.into(),
            gt: gt.into(),
        }]),
        (true, true) => {
            let preds = label_files(pred)?;
            let gts = label_files(gt)?;
            if preds.is_empty() {
                bail!("{}: no .npy or .label files", pred.display());
            }
            let mut gts: std::collections::BTreeMap<String, PathBuf> = gts.into_iter().collect();
            let mut pairs = Vec::with_capacity(preds.len());
            for (stem, p) in preds {
                let Some(g) = gts.remove(&stem) else {
                    bail!(
                        "{}: no ground truth named {stem}.npy or {stem}.label in {}",
                        p.display(),
                        gt.display()
                    );
                };
                pairs.push(Pair { pred: p, gt: g });
            }
            if let Some(g) = gts.values().next() {
                bail!(
                    "{}: ground truth has no prediction in {}",
                    g.display(),
                    pred.display()
                );
            }
            Ok(pairs)
        }
        (true, false) => bail!(
            "--pred {} is a folder but --gt {} is a file",
            pred.display(),
            gt.display()
        ),
        (false, true) => bail!(
            "--pred {} is a file but --gt {} is a folder",
            pred.display(),
            gt.display()
        ),
    }
}

/// Reads one label grid: shape and flat labels.
fn load(path: &Path, role: Role, dataset: DatasetArg) -> anyhow::Result<(Vec<usize>, Vec<u8>)> {
    match path.extension().and_then(|e| e.to_str()) {
        Some("label") => {
            if dataset != DatasetArg::Kitti {
                bail!(
                    "{}: .label files are SemanticKITTI's format; use --dataset kitti",
                    path.display()
                );
            }
            let labels = match role {
                Role::Gt => read_target(path)?,
                Role::Pred => kitti_remap(&read_label(path, KITTI_VOXELS)?, &kitti_remap_lut()),
            };
            Ok((KITTI_DIMS.to_vec(), labels))
        }
        _ => {
            let a = read_labels(path)?;
            Ok((a.shape, a.labels))
        }
    }
}

/// Scores one pair into `acc`.
fn score_pair(acc: &mut SscMetrics, pair: &Pair, dataset: DatasetArg) -> anyhow::Result<()> {
    let (pred_shape, pred) = load(&pair.pred, Role::Pred, dataset)?;
    let (gt_shape, gt) = load(&pair.gt, Role::Gt, dataset)?;
    if pred_shape != gt_shape {
        bail!(
            "{}: shape {pred_shape:?} does not match ground truth {} shape {gt_shape:?}",
            pair.pred.display(),
            pair.gt.display()
        );
    }
    acc.add_batch(&pred, &gt).map_err(|e| match e {
        ssc_core::metrics::MetricsError::GtLabel { .. } => {
            anyhow::anyhow!("{}: {e}", pair.gt.display())
        }
        _ => anyhow::anyhow!("{}: {e}", pair.pred.display()),
    })
}

/// A thread's accumulator: its counts and the lowest-index failure it saw (so the reported error does not
/// depend on scheduling).
struct Partial {
    metrics: SscMetrics,
    error: Option<(usize, anyhow::Error)>,
}

impl Partial {
    fn merge(mut self, other: Partial) -> Partial {
        if let Err(e) = self.metrics.merge(&other.metrics) {
            self.error = Some((0, e.into()));
        }
        self.error = match (self.error, other.error) {
            (Some(a), Some(b)) => Some(if a.0 <= b.0 { a } else { b }),
            (a, b) => a.or(b),
        };
        self
    }
}

/// Scores every pair in parallel; the metrics, or the error of the first failing pair.
fn score_all(
    pairs: &[Pair],
    dataset: DatasetArg,
    num_classes: usize,
) -> anyhow::Result<SscMetrics> {
    let empty = || Partial {
        metrics: SscMetrics::new(num_classes),
        error: None,
    };
    let total = pairs
        .par_iter()
        .enumerate()
        .fold(empty, |mut acc, (i, pair)| {
            if acc.error.is_none()
                && let Err(e) = score_pair(&mut acc.metrics, pair, dataset)
            {
                acc.error = Some((i, e));
            }
            acc
        })
        .reduce(empty, Partial::merge);
    match total.error {
        Some((_, e)) => Err(e),
        None => Ok(total.metrics),
    }
}

/// Prints the per-class table and the summary lines (percentages).
fn print_table(out: &mut impl Write, report: &MetricReport, files: usize) -> std::io::Result<()> {
    let c = &report.counts;
    writeln!(
        out,
        "{:<16} {:>8} {:>12} {:>12} {:>12}",
        "class", "IoU %", "tp", "fp", "fn"
    )?;
    for (k, name) in report.classes.iter().enumerate() {
        let iou = 100.0 * report.ssc.iou[k];
        writeln!(
            out,
            "{name:<16} {iou:>8.2} {:>12} {:>12} {:>12}",
            c.tp[k], c.fp[k], c.r#fn[k]
        )?;
    }
    let n = report.classes.len();
    writeln!(
        out,
        "mIoU (classes 1..{}): {:.2} %",
        n.saturating_sub(1),
        100.0 * report.ssc.miou
    )?;
    let s = &report.completion;
    writeln!(
        out,
        "completion: precision {:.2} %, recall {:.2} %, IoU {:.2} %",
        100.0 * s.precision,
        100.0 * s.recall,
        100.0 * s.iou
    )?;
    writeln!(
        out,
        "{files} file(s), {} voxels counted (ground truth != 255)",
        c.voxels
    )
}

/// Runs `monomrn score`.
pub fn run(args: Args) -> anyhow::Result<()> {
    Guard::new()
        .reads_all("--pred", &args.pred)
        .reads_all("--gt", &args.gt)
        .writes("--json", args.json.as_deref())
        .check()?;
    let labels = DatasetKind::from(args.dataset).label_set();
    let pairs = pair_up(&args.pred, &args.gt)?;
    let metrics = score_all(&pairs, args.dataset, labels.num_classes())?;
    let report = metrics.report(&labels.class_names);
    print_table(&mut std::io::stdout().lock(), &report, pairs.len())?;
    if let Some(path) = &args.json {
        write_json(path, &report)?;
    }
    Ok(())
}
