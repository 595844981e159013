//! `monomrn robustness`: MonoMRN's robustness analysis (arXiv:2507.17661 Sec. 4.5). Scores a checkpoint on
//! clean images and on images corrupted at a weak and a strong level, the coarse output (`y0`, "without the
//! MRN") and the final output (`yN`, "with the MRN") side by side, and draws the grouped bar chart of the
//! paper's robustness figure.
//!
//! The corruption ([`ssc_synth::corrupt`]) is applied to each decoded RGB image before resizing and
//! ImageNet normalisation through the dataset's [`ImageTransform`] hook, so every condition is scored by the
//! same [`evaluate`] loop as `monomrn eval` (the clean condition is exactly `eval`'s result). Each sample's
//! corruption seed is drawn from a ChaCha8 stream keyed by `(--seed, kind, sample index)`
//! ([`corruption_seed`]), so a run is reproducible and independent of batching and thread scheduling.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use image::{Rgb, RgbImage};
use monomrn::config::DatasetKind;
use monomrn::data::ImageTransform;
use monomrn::train::{EvalScores, NoEvents, evaluate};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ssc_core::metrics::MetricReport;
use ssc_export::font::{GLYPH_H, draw_text, text_width};
use ssc_synth::corrupt::{CorruptOptions, Corruption, Severity, corrupt};

use super::corrupt::LevelArgs;
use super::eval::{EvalInput, OpenedEval, SplitArg};
use crate::output::{write_atomic, write_json};

/// Default disturbances per dataset, the paper's choice (Sec. 4.5): darkness and motion blur indoors.
pub const NYU_DEFAULT_KINDS: [Corruption; 2] = [Corruption::Dark, Corruption::MotionBlur];
/// Default disturbances per dataset, the paper's choice (Sec. 4.5): intense lighting and fog outdoors.
pub const KITTI_DEFAULT_KINDS: [Corruption; 2] = [Corruption::Brightness, Corruption::Fog];

/// Flags of `monomrn robustness`.
#[derive(clap::Args)]
#[command(after_help = "Examples:
  monomrn robustness --checkpoint runs/tiny --data data/synth-nyu --plot robustness.png
  monomrn robustness --checkpoint runs/kitti --data data/kitti --kinds fog --seed 3 --json rob.json

Default --kinds: NYU dark,motion-blur; KITTI brightness,fog (the paper's indoor and outdoor disturbances).
JSON: {\"conditions\": [{\"kind\", \"level\", \"severity\", \"coarse\": <metric JSON>, \"final\": <metric JSON>}],
\"checkpoint\", \"split\", \"samples\", \"seed\", \"levels\": {\"weak\", \"strong\"}}; the clean condition has
kind \"clean\" and null level and severity.")]
pub struct Args {
    #[command(flatten)]
    pub input: EvalInput,
    /// Comma-separated corruptions (brightness, fog, motion-blur, dark); default by dataset, see below.
    #[arg(long, value_delimiter = ',', value_name = "KIND,...")]
    pub kinds: Vec<Corruption>,
    /// Seed of all corruption randomness.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub levels: LevelArgs,
    /// Write the scores as JSON to FILE.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Draw the grouped bar chart (mIoU per condition, coarse vs final) to FILE (PNG).
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
}

/// One evaluated condition: clean (`corruption = None`) or a corruption at a named level.
struct Condition {
    corruption: Option<(Corruption, &'static str, Severity)>,
    scores: EvalScores,
}

impl Condition {
    fn kind(&self) -> &'static str {
        self.corruption.map_or("clean", |(k, _, _)| k.name())
    }

    fn level(&self) -> Option<&'static str> {
        self.corruption.map(|(_, l, _)| l)
    }

    fn severity(&self) -> Option<u8> {
        self.corruption.map(|(_, _, s)| s.level())
    }

    /// Row label of the table: `clean`, `dark@weak`.
    fn label(&self) -> String {
        match self.corruption {
            None => "clean".into(),
            Some((k, l, _)) => format!("{k}@{l}"),
        }
    }
}

/// The seed of the corruption of sample `index` under `kind`: the first word of the ChaCha8 stream
/// `((kind position + 1) << 32) | index` of `seed`, so kinds and samples draw independent randomness.
pub fn corruption_seed(seed: u64, kind: Corruption, index: usize) -> u64 {
    let kind_id = Corruption::ALL.iter().position(|&k| k == kind).unwrap_or(0) as u64;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(((kind_id + 1) << 32) | index as u64);
    rng.random()
}

/// The dataset's transform that corrupts sample `i` with `kind` at `severity` (random blur angle).
fn corruption_transform(kind: Corruption, severity: Severity, seed: u64) -> ImageTransform {
    ImageTransform(Arc::new(move |index, rgb| {
        let options = CorruptOptions {
            seed: corruption_seed(seed, kind, index),
            angle_deg: None,
        };
        Ok(corrupt(&rgb, kind, severity, &options)?)
    }))
}

/// Runs `monomrn robustness`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut kinds = Vec::new();
    for &kind in &args.kinds {
        if !kinds.contains(&kind) {
            kinds.push(kind);
        }
    }
    let levels = args.levels.resolve()?;
    let OpenedEval {
        path,
        config,
        model,
        dataset,
        batch,
        device,
    } = {
        args.input
            .guard()
            .writes("--json", args.json.as_deref())
            .writes("--plot", args.plot.as_deref())
            .check()?;
        args.input.open()?
    };
    if kinds.is_empty() {
        kinds = match config.dataset.kind {
            DatasetKind::Nyu => NYU_DEFAULT_KINDS.to_vec(),
            DatasetKind::Kitti => KITTI_DEFAULT_KINDS.to_vec(),
        };
    }

    let mut plan: Vec<Option<(Corruption, &'static str, Severity)>> = vec![None];
    for &kind in &kinds {
        plan.push(Some((kind, "weak", levels.weak)));
        plan.push(Some((kind, "strong", levels.strong)));
    }
    let mut conditions = Vec::with_capacity(plan.len());
    for corruption in plan {
        let data = match corruption {
            None => dataset.clone(),
            Some((kind, _, severity)) => dataset
                .clone()
                .with_image_transform(corruption_transform(kind, severity, args.seed)),
        };
        let scores = evaluate(&model, Arc::new(data), batch, &device, &mut NoEvents)
            .with_context(|| format!("evaluating {}", path.display()))?;
        let c = Condition { corruption, scores };
        tracing::info!(condition = %c.label(), "scored");
        conditions.push(c);
    }

    let samples = conditions.first().map_or(0, |c| c.scores.samples);
    use std::io::Write;
    std::io::stdout().write_all(table(&conditions, samples, args.input.split).as_bytes())?;
    if let Some(json_path) = &args.json {
        let rows: Vec<serde_json::Value> = conditions
            .iter()
            .map(|c| {
                serde_json::json!({
                    "kind": c.kind(),
                    "level": c.level(),
                    "severity": c.severity(),
                    "coarse": c.scores.coarse,
                    "final": c.scores.r#final,
                    "mask": c.scores.mask,
                    "depth": c.scores.depth,
                })
            })
            .collect();
        let report = serde_json::json!({
            "conditions": rows,
            "checkpoint": path.display().to_string(),
            "split": format!("{:?}", args.input.split).to_lowercase(),
            "samples": samples,
            "seed": args.seed,
            "levels": {"weak": levels.weak.level(), "strong": levels.strong.level()},
            "skipped_scenes": dataset.skipped(),
        });
        write_json(json_path, &report)?;
    }
    if let Some(plot_path) = &args.plot {
        let bars: Vec<Bar> = conditions
            .iter()
            .map(|c| Bar {
                kind: c.kind().to_owned(),
                level: c.corruption.map(|(_, l, s)| format!("{l} ({})", s.level())),
                coarse_miou: c.scores.coarse.ssc.miou,
                final_miou: c.scores.r#final.ssc.miou,
            })
            .collect();
        let img = bar_chart(&bars);
        let mut bytes = Vec::new();
        img.write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .with_context(|| format!("encoding {}", plot_path.display()))?;
        write_atomic(plot_path, &bytes)?;
    }
    Ok(())
}

/// The text table: one row per condition, coarse/final SC IoU and mIoU in percent.
fn table(conditions: &[Condition], samples: usize, split: SplitArg) -> String {
    let mut out = format!("{samples} samples of {split:?}\n");
    // A model that predicts its depth sees the corruption in its depth too: its abs_rel and delta1 per row.
    let depth = conditions.iter().any(|c| c.scores.depth.is_some());
    out.push_str(&format!(
        "{:<22}{:>9}{:>11}{:>11}{:>11}{:>11}{:>10}{:>10}{:>11}",
        "condition",
        "severity",
        "SC coarse",
        "SC final",
        "mIoU crs",
        "mIoU fin",
        "m0 cov",
        "m0 IoU",
        "GRU GMAC"
    ));
    out.push_str(if depth {
        "   abs_rel    delta1\n"
    } else {
        "\n"
    });
    let pct = |r: &MetricReport| (100.0 * r.completion.iou, 100.0 * r.ssc.miou);
    for c in conditions {
        let (sc0, m0) = pct(&c.scores.coarse);
        let (sc1, m1) = pct(&c.scores.r#final);
        let sev = c
            .severity()
            .map_or_else(|| "-".to_owned(), |s| s.to_string());
        let mask = &c.scores.mask;
        out.push_str(&format!(
            "{:<22}{sev:>9}{sc0:>11.2}{sc1:>11.2}{m0:>11.2}{m1:>11.2}{:>10.2}{:>10.2}{:>11.3}",
            c.label(),
            100.0 * mask.m0.coverage,
            100.0 * mask.m0.iou.unwrap_or(0.0),
            mask.gru_macs() / 1e9,
        ));
        match &c.scores.depth {
            Some(d) => out.push_str(&format!("{:>10.4}{:>10.4}\n", d.abs_rel, d.delta1)),
            None => out.push('\n'),
        }
    }
    out
}

/// One group of the bar chart.
struct Bar {
    kind: String,
    level: Option<String>,
    coarse_miou: f64,
    final_miou: f64,
}

/// Bar colour of the coarse output (without the MRN).
const COARSE_RGB: [u8; 3] = [150, 170, 200];
/// Bar colour of the final output (with the MRN).
const FINAL_RGB: [u8; 3] = [30, 90, 180];
/// Axis and text colour.
const INK_RGB: [u8; 3] = [30, 30, 30];
/// Grid-line colour.
const GRID_RGB: [u8; 3] = [225, 225, 225];
/// Chart margins in pixels: left (y labels), right, top (title, legend), bottom (two label rows, x label).
const MARGIN_PX: [u32; 4] = [56, 16, 48, 60];
/// Width of one condition group: two bars plus the gap; wide enough for "MOTION-BLUR" at scale 1.
const GROUP_W_PX: u32 = 84;
/// Width of one bar.
const BAR_W_PX: u32 = 28;
/// Smallest image width: room for the title (27 characters at scale 2) and the legend.
const MIN_W_PX: u32 = 400;
/// Height of the plot area.
const PLOT_H_PX: u32 = 240;
/// The y axis is drawn up to the next multiple of this mIoU (10 percentage points).
const Y_STEP: f64 = 0.1;

/// Draws the grouped bar chart: one group per condition, the coarse and final mIoU (percent) side by side,
/// with the value above each bar, a y axis with ticks every 10 points, labels under the groups and a legend.
fn bar_chart(bars: &[Bar]) -> RgbImage {
    let [ml, mr, mt, mb] = MARGIN_PX;
    let n = bars.len().max(1) as u32;
    let (w, h) = (
        (ml + n * GROUP_W_PX + mr).max(MIN_W_PX),
        mt + PLOT_H_PX + mb,
    );
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let max = bars
        .iter()
        .map(|b| b.coarse_miou.max(b.final_miou))
        .fold(0.0, f64::max);
    let y_max = ((max / Y_STEP).ceil() * Y_STEP).max(Y_STEP);
    let base = mt + PLOT_H_PX;
    let y_of = |v: f64| base - ((v / y_max).clamp(0.0, 1.0) * f64::from(PLOT_H_PX)).round() as u32;

    let ticks = (y_max / Y_STEP).round() as u32;
    for t in 0..=ticks {
        let v = f64::from(t) * Y_STEP;
        let y = y_of(v);
        fill(&mut img, ml, y, w - mr - ml, 1, GRID_RGB);
        let label = format!("{}", (100.0 * v).round() as u32);
        let tx = ml.saturating_sub(6 + text_width(&label, 1));
        draw_text(
            &mut img,
            tx,
            y.saturating_sub(GLYPH_H / 2),
            &label,
            1,
            INK_RGB,
        );
    }
    fill(&mut img, ml, mt, 1, PLOT_H_PX + 1, INK_RGB);
    fill(&mut img, ml, base, w - mr - ml, 1, INK_RGB);
    draw_text(&mut img, 4, mt - 14, "MIOU (%)", 1, INK_RGB);
    let x_label = "CONDITION (SEVERITY)";
    let x_label_x = (ml + (w - mr - ml) / 2).saturating_sub(text_width(x_label, 1) / 2);
    draw_text(&mut img, x_label_x, h - GLYPH_H - 4, x_label, 1, INK_RGB);
    draw_text(&mut img, ml, 6, "ROBUSTNESS: COARSE VS FINAL", 2, INK_RGB);

    let legend_y = mt - 14;
    let mut lx = ml + 40;
    for (name, rgb) in [("COARSE (NO MRN)", COARSE_RGB), ("FINAL (MRN)", FINAL_RGB)] {
        fill(&mut img, lx, legend_y, 8, 8, rgb);
        draw_text(&mut img, lx + 12, legend_y, name, 1, INK_RGB);
        lx += 12 + text_width(name, 1) + 14;
    }

    for (i, b) in bars.iter().enumerate() {
        let gx = ml + i as u32 * GROUP_W_PX;
        let x0 = gx + (GROUP_W_PX - 2 * BAR_W_PX) / 2;
        for (j, (v, rgb)) in [(b.coarse_miou, COARSE_RGB), (b.final_miou, FINAL_RGB)]
            .into_iter()
            .enumerate()
        {
            let x = x0 + j as u32 * BAR_W_PX;
            let top = y_of(v);
            fill(&mut img, x + 1, top, BAR_W_PX - 2, base - top, rgb);
            let label = format!("{:.1}", 100.0 * v);
            let tx = x + (BAR_W_PX.saturating_sub(text_width(&label, 1))) / 2;
            draw_text(
                &mut img,
                tx,
                top.saturating_sub(GLYPH_H + 2),
                &label,
                1,
                INK_RGB,
            );
        }
        let centre = gx + GROUP_W_PX / 2;
        let rows = [Some(b.kind.as_str()), b.level.as_deref()];
        for (r, text) in rows.into_iter().flatten().enumerate() {
            let tx = centre.saturating_sub(text_width(text, 1) / 2);
            draw_text(&mut img, tx, base + 8 + r as u32 * 12, text, 1, INK_RGB);
        }
    }
    img
}

/// Fills a rectangle, clipped at the image border.
fn fill(img: &mut RgbImage, x: u32, y: u32, w: u32, h: u32, rgb: [u8; 3]) {
    for py in y..(y + h).min(img.height()) {
        for px in x..(x + w).min(img.width()) {
            img.put_pixel(px, py, Rgb(rgb));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corruption_seeds_differ_by_kind_sample_and_seed() {
        let a = corruption_seed(1, Corruption::Dark, 0);
        assert_eq!(a, corruption_seed(1, Corruption::Dark, 0));
        assert_ne!(a, corruption_seed(1, Corruption::Dark, 1));
        assert_ne!(a, corruption_seed(1, Corruption::Fog, 0));
        assert_ne!(a, corruption_seed(2, Corruption::Dark, 0));
    }

    /// A 0.25 and a 0.05 mIoU: the axis goes to 0.3, so at 240 px the final bar's top is 240 * 0.25 / 0.3 =
    /// 200 px above the base and filled with the final colour.
    #[test]
    fn bar_heights_follow_the_values() {
        let bars = [Bar {
            kind: "clean".into(),
            level: None,
            coarse_miou: 0.05,
            final_miou: 0.25,
        }];
        let img = bar_chart(&bars);
        let base = MARGIN_PX[2] + PLOT_H_PX;
        let x0 = MARGIN_PX[0] + (GROUP_W_PX - 2 * BAR_W_PX) / 2;
        let final_x = x0 + BAR_W_PX + BAR_W_PX / 2;
        assert_eq!(img.get_pixel(final_x, base - 199).0, FINAL_RGB);
        assert_ne!(img.get_pixel(final_x, base - 201).0, FINAL_RGB);
        let coarse_x = x0 + BAR_W_PX / 2;
        // 240 * 0.05 / 0.3 = 40 px.
        assert_eq!(img.get_pixel(coarse_x, base - 39).0, COARSE_RGB);
        assert_ne!(img.get_pixel(coarse_x, base - 41).0, COARSE_RGB);
    }
}
