//! What `infer` and `demo` print (and `infer --json` writes) after a run: the scores against the ground
//! truth, the predicted depth against the depth map (a model that predicts its depth), the agreement with the
//! depth map, the masks' statistics, the latency of every stage and where the
//! files are. [`Outcome::print`] prints them all in one order for both commands; `eval` shares
//! [`mask_report_text`] and [`depth_metrics_text`]. Every command that reads a dataset split reports the
//! scenes it left out with [`report_skipped`].

use std::path::{Path, PathBuf};
use std::time::Instant;

use monomrn::config::MonoMrnConfig;
use monomrn::infer::{DepthAgreement, Prediction, SensorView};
use monomrn::loss::GridOccupancy;
use monomrn::mask_stats::MaskReport;
use ssc_core::metrics::{MetricReport, SscMetrics};

/// A finished run of `infer` or `demo`, as [`Outcome::print`] reports it.
pub struct Outcome<'a> {
    /// The device's adapter.
    pub adapter: &'a str,
    /// The checkpoint's config.
    pub config: &'a MonoMrnConfig,
    /// The network's outputs.
    pub prediction: &'a Prediction,
    /// Labels on the evaluation grid to score against.
    pub ground_truth: Option<&'a [u8]>,
    /// How the outputs agree with a depth map.
    pub agreement: Option<&'a AgreementReport>,
    /// Seconds of the stages before the forward pass, by name.
    pub stages: &'a [(&'a str, f64)],
    /// Seconds spent writing the outputs.
    pub write_s: f64,
    /// When the command started.
    pub started: Instant,
    /// The output folder and the files written into it.
    pub out: &'a Path,
    /// The files written.
    pub files: &'a [PathBuf],
}

impl Outcome<'_> {
    /// Prints the scores (with ground truth), the predicted depth's metrics and the depth agreement (with a
    /// depth map), the masks, the latencies and the files; returns the scores and mask statistics for a JSON
    /// report.
    ///
    /// # Errors
    /// Ground truth of the wrong size for the config's grid.
    pub fn print(&self) -> anyhow::Result<(Option<Outputs<MetricReport>>, MaskReport)> {
        let scores = match self.ground_truth {
            Some(gt) => Some(print_scores(self.config, self.prediction, gt)?),
            None => None,
        };
        if let Some(d) = &self.prediction.depth {
            println!(
                "predicted depth vs the depth map: {}",
                depth_metrics_text(d)
            );
        }
        if let Some(margin_m) = self.config.depth.carve_margin_m {
            println!(
                "own depth: {} voxels of the final output lay more than {margin_m} m in front of the model's own depth and were read as empty (depth.carve_margin_m)",
                self.prediction.carved_by_depth
            );
        }
        if let Some(a) = self.agreement {
            print_agreement(a);
        }
        let masks = print_masks(self.config, self.prediction, self.ground_truth)?;
        print_report(
            self.adapter,
            self.stages,
            self.prediction,
            self.write_s,
            self.started,
        );
        print_files(self.out, self.files);
        Ok((scores, masks))
    }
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
    pub fn carve(&mut self, view: &SensorView, labels: &mut [u8]) {
        self.carved_voxels = view.carve(labels);
        self.carved = Some(view.agreement(labels));
    }
}

/// Prints how the outputs agree with the depth map.
fn print_agreement(a: &AgreementReport) {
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

/// SC IoU / mIoU of the coarse and final predictions against `gt` (MonoScene's protocol, 255 ignored).
fn score(config: &MonoMrnConfig, labels: &[u8], gt: &[u8]) -> anyhow::Result<MetricReport> {
    let mut m = SscMetrics::new(config.dataset.num_classes);
    m.add_batch(labels, gt)?;
    Ok(m.report(&config.dataset.kind.label_set().class_names))
}

/// Prints the masks' statistics, against `gt` (evaluation-grid labels) when given.
fn print_masks(
    config: &MonoMrnConfig,
    prediction: &Prediction,
    gt: Option<&[u8]>,
) -> anyhow::Result<MaskReport> {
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
fn print_scores(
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
fn print_report(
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
fn print_files(dir: &Path, files: &[PathBuf]) {
    println!("wrote {} files to {}:", files.len(), dir.display());
    for f in files {
        println!("  {}", f.display());
    }
    println!(
        "open {} in a browser to explore the scene",
        dir.join("viewer.html").display()
    );
}

/// Eigen et al.'s eight depth metrics on one line.
pub fn depth_metrics_text(d: &ssc_core::depth_metrics::DepthMetrics) -> String {
    format!(
        "abs_rel {:.4}, sq_rel {:.4}, RMS {:.4} m, RMS log {:.4}, log10 {:.4}, delta1 {:.4}, delta2 {:.4}, delta3 {:.4}",
        d.abs_rel, d.sq_rel, d.rmse, d.rmse_log, d.log10, d.delta1, d.delta2, d.delta3
    )
}

/// The mask statistics as text lines: each mask's coverage (and agreement with the ground truth when known),
/// then each MRN step's active set and the MACs it ran against a dense step.
pub fn mask_report_text(report: &MaskReport) -> String {
    use monomrn::mask_stats::MaskQuality;
    let quality = |name: &str, q: &MaskQuality| {
        let mut line = format!("  {name:<8} coverage {:>6.2}%", 100.0 * q.coverage);
        if let (Some(p), Some(r), Some(iou)) = (q.precision, q.recall, q.iou) {
            line.push_str(&format!(
                "  precision {:>6.2}%  recall {:>6.2}%  IoU {:>6.2}%",
                100.0 * p,
                100.0 * r,
                100.0 * iou
            ));
        }
        line + "\n"
    };
    let mut out = String::from("masks (model grid):\n");
    out.push_str(&quality("m0", &report.m0));
    for (t, s) in report.steps.iter().enumerate() {
        if t > 0 {
            out.push_str(&quality(&format!("m{t}"), &s.mask));
        }
        let fraction = 100.0 * s.dense_fraction();
        out.push_str(&format!(
            "  step {:<3} on m{t}: {:.0} active, {:.0} candidate outputs, {:.3} GMACs ({fraction:.1}% of dense)\n",
            t + 1,
            s.active,
            s.candidate_outputs,
            s.macs / 1e9,
        ));
    }
    if !report.steps.is_empty() {
        out.push_str(&quality(
            &format!("m{}", report.steps.len()),
            &report.r#final,
        ));
    }
    out
}

/// At most this many skipped scenes are named on stderr; the rest are counted.
const NAMED_SKIPPED: usize = 10;

/// Reports the scenes a dataset left out (`--skip-bad`) on stderr: one line each, the first
/// [`NAMED_SKIPPED`], then how many more.
pub fn report_skipped(scenes: &[monomrn::data::BadScene]) {
    for s in scenes.iter().take(NAMED_SKIPPED) {
        eprintln!("skipped scene {}: {s}", s.scene);
    }
    if scenes.len() > NAMED_SKIPPED {
        eprintln!("skipped {} more scenes", scenes.len() - NAMED_SKIPPED);
    }
}
