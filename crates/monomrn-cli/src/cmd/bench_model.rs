//! `monomrn bench model`: whole-model inference latency and peak memory, masked-sparse against dense GRU, on the
//! same random weights and the same input, in one run.
//!
//! With random weights the predicted m0 would cover nearly the whole grid (random logits rarely make "empty"
//! 40% likely), so the MS-GRU is given a realistic mask: the ground-truth occupancy of a synthetic scene of the
//! config's dataset (what a trained model's mask approximates), through `MonoMrn::forward_at`. Inference is the
//! forward pass at the model grid plus the arg-max of the final output on the evaluation grid, as `infer` runs
//! it; `--backward` puts a mean-square loss on every model-grid output. Memory is the
//! process's peak resident set (`VmHWM` of `/proc/self/status`), reset before each measurement by writing `5`
//! to `/proc/self/clear_refs` (Linux); the figure includes the weights and everything else resident.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use burn::prelude::*;
use burn::tensor::Distribution;
use monomrn::config::{DepthSource, GruKind, MonoMrnConfig};
use monomrn::loss::{GridOccupancy, MaskTarget, SequenceLossConfig, SscTarget, monomrn_loss};
use monomrn::model::cost::occupancy_from_labels;
use monomrn::model::geometry::standard_geometry;
use monomrn::model::ms_gru::StepOptions;
use monomrn::model::projection::surface_projection;
use monomrn::model::{ForwardOptions, MonoMrn, MonoMrnOutput, SceneBatch};
use monomrn::train::argmax_labels;
use serde::Serialize;

use super::stats::scene_labels;
use crate::guard::Guard;
use crate::output::write_json;

/// Depth of the synthetic input's wall, metres from the camera, per dataset scale: a plausible mid-range
/// surface so that the distance attention has all of its branches populated.
const WALL_DEPTH_FRACTION_OF_MAX: f32 = 0.3;

/// Flags of `monomrn bench model`.
#[derive(clap::Args)]
#[command(after_help = "Examples:\n  \
    monomrn bench model\n  \
    monomrn bench model --config configs/nyu.toml --repeat 3 --json bench-nyu.json\n  \
    monomrn bench model --config configs/kitti.toml --repeat 1 --iterations 2\n  \
    monomrn bench model --config configs/nyu.toml --repeat 2 --twin torch-fwd.json\n\n\
    Times one sample's forward pass (inference, no autodiff) on Flex with the masked-sparse and the dense GRU,\n\
    same weights and input; the MS-GRU mask is a synthetic scene's ground-truth occupancy.")]
pub struct Args {
    #[command(flatten)]
    pub device: super::DeviceArg,
    /// Model configs to time (repeatable). Default: configs/nyu.toml and configs/kitti.toml.
    #[arg(long, value_name = "FILE")]
    pub config: Vec<PathBuf>,
    /// Timed forward passes per configuration (after one warm-up pass).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..))]
    pub repeat: u32,
    /// Override mrn.iterations.
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Time forward + backward (autodiff device, a mean-square loss on every model-grid output) instead of
    /// inference.
    #[arg(long)]
    pub backward: bool,
    /// Seed of the weights, the input and the synthetic scene.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Also write the results as JSON to FILE (atomically).
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Also time the model's parts alone (encoder, projections, coarse 3D network, input AIC, one dense and one
    /// masked-sparse GRU step, MSSC head, mask updater, and the training losses on a synthetic scene's labels)
    /// on random inputs of their shapes, as the twin's `--parts` does; with --backward, forward + backward. With
    /// --twin, each part the twin timed gets its ratio.
    #[arg(long)]
    pub parts: bool,
    /// The PyTorch twin's timings of the same pass (`twin.py time [--backward] --parts
    /// whole_dense,whole_sparse --json FILE`, tools/torch-twin), printed beside ours as ratios.
    #[arg(long, value_name = "FILE")]
    pub twin: Option<PathBuf>,
}

/// The part of `twin.py time --json` that the comparison reads.
#[derive(Debug, serde::Deserialize)]
struct TwinReport {
    torch: String,
    threads: usize,
    /// `forward` or `forward+backward`, as our rows' `pass`.
    pass: String,
    parts: std::collections::BTreeMap<String, TwinPart>,
}

#[derive(Debug, serde::Deserialize)]
struct TwinPart {
    median_s: f64,
}

impl TwinReport {
    fn read(path: &std::path::Path, backward: bool) -> anyhow::Result<Self> {
        let text = ssc_core::files::read_text(path)
            .with_context(|| format!("reading {}", path.display()))?;
        let report: Self = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a twin.py time --json report", path.display()))?;
        let ours = pass_name(backward);
        if report.pass != ours {
            anyhow::bail!(
                "{}: the twin timed {}, this run times {ours} (pass --backward to both or neither)",
                path.display(),
                report.pass
            );
        }
        Ok(report)
    }

    /// The twin's part for one of our GRU kinds.
    fn median_s(&self, gru: &str) -> Option<f64> {
        let part = if gru == "dense" {
            "whole_dense"
        } else {
            "whole_sparse"
        };
        self.parts.get(part).map(|p| p.median_s)
    }
}

fn pass_name(backward: bool) -> &'static str {
    if backward {
        "forward+backward"
    } else {
        "forward"
    }
}

/// One timed configuration.
#[derive(Debug, Serialize)]
struct Row {
    config: String,
    gru: &'static str,
    /// `forward` (inference) or `forward+backward`.
    pass: &'static str,
    iterations: usize,
    /// Median forward latency, seconds.
    median_s: f64,
    /// Fastest forward, seconds.
    min_s: f64,
    /// Median time of the MRN's GRU steps alone, seconds.
    gru_median_s: f64,
    /// Peak resident set during the passes, MiB (None where /proc is unavailable).
    peak_rss_mib: Option<f64>,
    /// Resident set before the passes, MiB.
    start_rss_mib: Option<f64>,
    /// MACs of one GRU iteration as run.
    gru_macs_per_iteration: u64,
    /// Voxels in the MS-GRU's mask.
    active_voxels: usize,
    /// The PyTorch twin's median of the same pass and GRU kind (`--twin`), seconds.
    twin_median_s: Option<f64>,
}

/// One part of the model timed alone (`--parts`).
#[derive(Debug, Serialize)]
struct PartRow {
    config: String,
    /// `encoder`, `projection`, `coarse`, `input_aic`, `gru_step_dense`, `gru_step_sparse`, `head` or
    /// `mask_updater` (the twin's part names), or `losses` (ours only: the twin trains on a mean-square stand-in).
    part: &'static str,
    pass: &'static str,
    median_s: f64,
    min_s: f64,
    /// The PyTorch twin's median of the same part and pass (`--twin`), seconds.
    twin_median_s: Option<f64>,
}

#[derive(Debug, Serialize)]
struct Report {
    /// What computed: "Flex (CPU)" or the GPU adapter.
    device: String,
    threads: usize,
    /// ssc-sparse's micro-kernel on this CPU (`avx512`, `avx2` or `portable`): it decides the
    /// masked-sparse GRU's times.
    sparse_kernel: &'static str,
    repeat: usize,
    rows: Vec<Row>,
    parts: Vec<PartRow>,
}

/// Median and minimum of `repeat` timed runs of `f` after one warm-up; with `backward`, `f`'s outputs get a
/// mean-square loss and its backward pass.
fn time_part(repeat: u32, backward: bool, f: impl Fn() -> Vec<Tensor<5>>) -> (f64, f64) {
    let mut times = Vec::new();
    for i in 0..=repeat {
        let t0 = Instant::now();
        let outputs = f();
        let loss = outputs
            .into_iter()
            .map(|o| o.powf_scalar(2.0).mean())
            .reduce(|a, b| a + b)
            .expect("every part has an output");
        if backward {
            let device = loss.device();
            let _grads = loss.backward();
            ssc_sparse::bench::wait(&device);
        } else {
            let _ = loss.into_scalar::<f32>();
        }
        if i > 0 {
            times.push(t0.elapsed().as_secs_f64());
        }
    }
    median_and_min(times)
}

/// A part's input: differentiable with `backward`, as the whole model's intermediate tensors are.
fn part_input<const D: usize>(t: Tensor<D>, backward: bool) -> Tensor<D> {
    if backward { t.require_grad() } else { t }
}

/// One part's forward pass on its fixed inputs.
type PartFn<'a> = Box<dyn Fn() -> Vec<Tensor<5>> + 'a>;

/// Every part of `model` alone, on random inputs of the shapes the whole model feeds it (the MS-GRU steps on
/// the benchmark's `mask`, the projections on its depth map and geometry, the losses on its `labels`).
fn bench_parts(
    path: &std::path::Path,
    config: &MonoMrnConfig,
    model: &MonoMrn,
    batch: &SceneBatch,
    (labels, mask): (&[u8], &Tensor<5, Bool>),
    args: &Args,
) -> anyhow::Result<Vec<PartRow>> {
    let image = &batch.image;
    let device = image.device();
    let [gx, gy, gz] = config.grid.dims;
    let input_of = |t| part_input(t, args.backward);
    let random = |channels: usize| {
        input_of(Tensor::<5>::random(
            [1, channels, gx, gy, gz],
            Distribution::Normal(0.0, 1.0),
            &device,
        ))
    };
    let features = random(config.encoder.feature_channels);
    let hidden = random(config.mrn.hidden_channels);
    let logits = random(config.dataset.num_classes);
    let input = random(config.mrn.input_channels);
    // The image features at the encoder's output size, and h in tanh's range as the coarse stage gives it.
    let [b, c, fh, fw] = model.coarse.encoder.forward(image.clone()).dims();
    let image_features = part_input(
        Tensor::<4>::random([b, c, fh, fw], Distribution::Normal(0.0, 1.0), &device),
        args.backward,
    );
    let stride = model.coarse.encoder.output_stride();
    let depth = batch
        .depth_m
        .clone()
        .expect("the benchmark batch has depth");
    let h_state = input_of(Tensor::<5>::random(
        [1, config.mrn.hidden_channels, gx, gy, gz],
        Distribution::Uniform(-1.0, 1.0),
        &device,
    ));
    // The training objective (Eq. 10) on logits of the shapes the model returns, against the scene's labels.
    let classes = config.dataset.num_classes;
    let [ex, ey, ez] = config.grid.eval_dims();
    let label_dims = [1, ex, ey, ez];
    let target = SscTarget::from_labels(labels, label_dims, classes)?;
    let occupancy = GridOccupancy::from_labels(labels, label_dims, config.grid.eval_upsample)?;
    let mask_target = MaskTarget::from_occupancy(&occupancy, &device);
    let loss_config = SequenceLossConfig::from_config(config);
    // Random logits of the shapes one forward pass returns (however many outputs and mask runs the config has).
    let like = |t: &Tensor<5>| {
        input_of(Tensor::<5>::random(
            t.dims(),
            Distribution::Normal(0.0, 1.0),
            &device,
        ))
    };
    let shapes = model.forward(
        batch,
        ForwardOptions::model_grid().with_initial_mask(Some(mask.clone())),
    );
    let loss_inputs = MonoMrnOutput {
        logits: shapes.logits.iter().map(like).collect(),
        mask_logits: shapes.mask_logits.iter().map(like).collect(),
        masks: Vec::new(),
        depth_m: depth.clone(),
        depth_source: DepthSource::File,
        gru_steps: Vec::new(),
    };
    let mut parts: Vec<(&'static str, PartFn<'_>)> = vec![
        (
            "encoder",
            Box::new(|| vec![model.coarse.encoder.forward(image.clone()).unsqueeze_dim(4)]),
        ),
        (
            "coarse",
            Box::new(|| vec![model.coarse.net.forward(features.clone())]),
        ),
        (
            "head",
            Box::new(|| vec![model.coarse.head.forward(hidden.clone())]),
        ),
        (
            "losses",
            Box::new(|| {
                let losses = monomrn_loss(
                    &loss_inputs,
                    &target,
                    Some(&mask_target),
                    None,
                    &loss_config,
                )
                .expect("the class weights match the config's classes");
                vec![losses.total.reshape([1, 1, 1, 1, 1])]
            }),
        ),
    ];
    if let Some(mrn) = &model.mrn {
        let geometry = &batch.geometry;
        parts.push((
            "projection",
            Box::new(|| {
                vec![
                    surface_projection(image_features.clone(), stride, &depth, geometry),
                    mrn.settings.distance_attention.forward(
                        image_features.clone(),
                        stride,
                        depth.clone(),
                        geometry,
                    ),
                ]
            }),
        ));
        parts.push((
            "input_aic",
            Box::new(|| vec![mrn.input.forward(features.clone())]),
        ));
        for (part, gru) in [
            ("gru_step_dense", GruKind::Dense),
            ("gru_step_sparse", GruKind::MaskedSparse),
        ] {
            let options = StepOptions {
                gru,
                conv: mrn.settings.mrn.conv(),
                grow: mrn.settings.mrn.grow(),
            };
            let (input, h_state, mask) = (&input, &h_state, mask);
            parts.push((
                part,
                Box::new(move || {
                    vec![
                        mrn.grus[0]
                            .forward(input.clone(), h_state.clone(), mask.clone(), options)
                            .0,
                    ]
                }),
            ));
        }
        if let Some(updater) = &mrn.mask_updater {
            parts.push((
                "mask_updater",
                Box::new(|| vec![updater.forward(logits.clone())]),
            ));
        }
    }
    Ok(parts
        .into_iter()
        .map(|(part, f)| {
            let (median_s, min_s) = time_part(args.repeat, args.backward, f);
            eprintln!("timed {} part {part}", path.display());
            PartRow {
                config: path.display().to_string(),
                part,
                pass: pass_name(args.backward),
                median_s,
                min_s,
                twin_median_s: None,
            }
        })
        .collect())
}

fn status_kib(key: &str) -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with(key))?;
    line.split_whitespace().nth(1)?.parse::<f64>().ok()
}

fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn median_and_min(v: Vec<f64>) -> (f64, f64) {
    let min = v.iter().copied().fold(f64::INFINITY, f64::min);
    (median(v), min)
}

fn bench_config(
    path: &std::path::Path,
    args: &Args,
    device: &Device,
) -> anyhow::Result<(Vec<Row>, Vec<PartRow>)> {
    let mut config = MonoMrnConfig::load(path)?;
    if let Some(n) = args.iterations {
        config.mrn.iterations = n;
        config
            .validate()
            .with_context(|| format!("{} with --iterations {n}", path.display()))?;
    }
    let labels = scene_labels(&config, None, args.seed)?;
    let occupancy = occupancy_from_labels(&labels, config.grid.dims, config.grid.eval_upsample);
    let [gx, gy, gz] = config.grid.dims;
    let mask = Tensor::<5, Bool>::from_data(TensorData::new(occupancy, [1, 1, gx, gy, gz]), device);
    let geometry = standard_geometry(&config)?;
    let [w, h] = config.dataset.image_size;
    device.seed(args.seed);
    let wall_m = config.depth.max_depth_m * WALL_DEPTH_FRACTION_OF_MAX;
    let batch = SceneBatch {
        image: Tensor::<4>::random([1, 3, h, w], Distribution::Normal(0.0, 1.0), device),
        depth_m: Some(Tensor::<3>::random(
            [1, h, w],
            Distribution::Uniform(0.8 * wall_m as f64, 1.2 * wall_m as f64),
            device,
        )),
        geometry: vec![geometry],
    };
    let sparse_model = MonoMrn::init(&config, device);
    let mut rows = Vec::new();
    for gru in [GruKind::MaskedSparse, GruKind::Dense] {
        let mut model = sparse_model.clone();
        model.set_gru(gru);
        let start_rss = reset_peak_rss().then(|| status_kib("VmRSS:")).flatten();
        let mut times = Vec::new();
        let mut gru_times = Vec::new();
        let mut last = None;
        for i in 0..=args.repeat {
            let t0 = Instant::now();
            // The logits stay at the model grid, as in training and inference: both upsample as they read.
            let options = ForwardOptions::model_grid().with_initial_mask(Some(mask.clone()));
            let out = model.forward(&batch, options);
            let stats = out.gru_steps.clone();
            if args.backward {
                let loss = out
                    .logits
                    .iter()
                    .chain(&out.mask_logits)
                    .map(|l| l.clone().powf_scalar(2.0).mean());
                let loss = loss.reduce(|a, b| a + b).expect("y0 always exists");
                let _grads = loss.backward();
                ssc_sparse::bench::wait(device);
            } else {
                let _labels = argmax_labels(out.final_logits().clone(), config.grid.eval_upsample);
            }
            if i > 0 {
                times.push(t0.elapsed().as_secs_f64());
                gru_times.push(stats.iter().map(|s| s.elapsed.as_secs_f64()).sum());
            }
            last = Some(stats);
        }
        let stats = last.unwrap_or_default();
        let peak = status_kib("VmHWM:");
        let (median_s, min_s) = median_and_min(times);
        rows.push(Row {
            config: path.display().to_string(),
            gru: match gru {
                GruKind::MaskedSparse => "masked-sparse",
                GruKind::Dense => "dense",
                GruKind::Standard => "standard",
            },
            pass: pass_name(args.backward),
            iterations: config.mrn.iterations,
            median_s,
            min_s,
            gru_median_s: median(gru_times),
            peak_rss_mib: peak.map(|k| k / 1024.0),
            start_rss_mib: start_rss.map(|k| k / 1024.0),
            gru_macs_per_iteration: stats.first().map_or(0, |s| s.macs),
            active_voxels: stats.first().map_or(0, |s| s.active),
            twin_median_s: None,
        });
        eprintln!(
            "timed {} with the {} GRU",
            path.display(),
            rows.last().map_or("", |r| r.gru)
        );
    }
    let parts = if args.parts {
        bench_parts(path, &config, &sparse_model, &batch, (&labels, &mask), args)?
    } else {
        Vec::new()
    };
    Ok((rows, parts))
}

/// Runs `monomrn bench model`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let configs = if args.config.is_empty() {
        vec![
            PathBuf::from("configs/nyu.toml"),
            PathBuf::from("configs/kitti.toml"),
        ]
    } else {
        args.config.clone()
    };
    configs
        .iter()
        .fold(Guard::new(), |g, c| g.reads("the config", c))
        .reads_opt("the twin's timings --twin", args.twin.as_deref())
        .writes("--json", args.json.as_deref())
        .check()?;
    let opened = args.device.open()?;
    let device = if args.backward {
        opened.device.clone().autodiff()
    } else {
        opened.device.clone()
    };
    let twin = match &args.twin {
        Some(p) => Some(TwinReport::read(p, args.backward)?),
        None => None,
    };
    let (mut rows, mut parts) = (Vec::new(), Vec::new());
    for path in &configs {
        let (r, p) = bench_config(path, &args, &device)?;
        rows.extend(r);
        parts.extend(p);
    }
    println!(
        "{}, {} threads, sparse micro-kernel {}",
        opened.adapter,
        rayon::current_num_threads(),
        ssc_sparse::kernels::kernel_isa()
    );
    println!(
        "{:<22} {:<14} {:<17} {:>5} {:>10} {:>10} {:>10} {:>11} {:>10} {:>9}",
        "config",
        "gru",
        "pass",
        "iters",
        "median s",
        "min s",
        "GRU s",
        "GRU GMAC/it",
        "|A|",
        "peak MiB"
    );
    for r in &rows {
        println!(
            "{:<22} {:<14} {:<17} {:>5} {:>10.3} {:>10.3} {:>10.3} {:>11.2} {:>10} {:>9}",
            r.config,
            r.gru,
            r.pass,
            r.iterations,
            r.median_s,
            r.min_s,
            r.gru_median_s,
            r.gru_macs_per_iteration as f64 / 1e9,
            r.active_voxels,
            r.peak_rss_mib
                .map_or("n/a".to_string(), |m| format!("{m:.0}"))
        );
    }
    if !parts.is_empty() {
        println!("parts alone (random inputs of their shapes):");
        for p in &parts {
            println!(
                "  {:<22} {:<16} {:<17} median {:>8.3} s  min {:>8.3} s",
                p.config, p.part, p.pass, p.median_s, p.min_s
            );
        }
    }
    if let Some(twin) = &twin {
        println!(
            "against the PyTorch twin ({}, torch {}, {} threads; this run {} threads):",
            args.twin
                .as_deref()
                .map_or(String::new(), |p| p.display().to_string()),
            twin.torch,
            twin.threads,
            rayon::current_num_threads()
        );
        let ratio = |config: &str, what: &str, pass: &str, ours: f64, theirs: f64| {
            println!(
                "  {config:<22} {what:<16} {pass:<17} monomrn {ours:>8.3} s  PyTorch {theirs:>8.3} s  \
                 ratio {:.2}x",
                ours / theirs
            );
        };
        for p in &mut parts {
            p.twin_median_s = twin.parts.get(p.part).map(|t| t.median_s);
            if let Some(t) = p.twin_median_s {
                ratio(&p.config, p.part, p.pass, p.median_s, t);
            }
        }
        for r in &mut rows {
            r.twin_median_s = twin.median_s(r.gru);
            if let Some(t) = r.twin_median_s {
                ratio(&r.config, r.gru, r.pass, r.median_s, t);
            }
        }
    }
    if let Some(path) = &args.json {
        let threads = rayon::current_num_threads();
        write_json(
            path,
            &Report {
                device: opened.adapter.clone(),
                threads,
                sparse_kernel: ssc_sparse::kernels::kernel_isa(),
                repeat: args.repeat as usize,
                rows,
                parts,
            },
        )?;
    }
    Ok(())
}
