//! `monomrn bench model`: whole-model inference latency and peak memory, masked-sparse against dense GRU, on the
//! same random weights and the same input, in one run.
//!
//! With random weights the predicted m0 would cover nearly the whole grid (random logits rarely make "empty"
//! 40% likely), so the MS-GRU is given a realistic mask: the ground-truth occupancy of a synthetic scene of the
//! config's dataset (what a trained model's mask approximates), through `MonoMrn::forward_at`. Inference is the
//! forward pass at the model grid plus the arg-max of the final output on the evaluation grid, as `infer` runs
//! it; `--backward` puts a mean-square loss on every model-grid output. Memory is the
//! most heap in use at once during each measurement ([`crate::heap`]: the weights, inputs and activations),
//! and for whole passes also the process's peak resident set (`VmHWM` of `/proc/self/status`, reset by
//! writing `5` to `/proc/self/clear_refs` on Linux), which adds the binary and the freed blocks the heap keeps.
//!
//! Every row and part also gets the MACs it ran ([`monomrn::model::cost`]: convolutions and linear layers, the
//! MS-GRU's rulebook MACs as its steps ran; a forward + backward counts 3x the forward's, the usual convention),
//! its GMAC/s, and that rate as a share of the best convolution rate measured in the same run: a 32 -> 32,
//! 3x3x3 convolution on NYU's 60x36x60 grid through the model's own convolution router (timed before and after
//! every config, the best kept), and, with `--twin` or `--conv-reference`, the same layer in PyTorch (oneDNN)
//! from the twin's report. That share, not the ratio to PyTorch, says how
//! far the model is from what this CPU demonstrably does. Parts without MACs (the projections' gathers, the
//! losses, the mask update's top-K) are named with their share of the pass, and what no part accounts for
//! (activations, upsampling, arg-max, layout copies) is the "rest" line.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use burn::nn::PaddingConfig3d;
use burn::nn::conv::Conv3dConfig;
use burn::prelude::*;
use burn::tensor::Distribution;
use monomrn::config::{DepthSource, GruKind, MonoMrnConfig};
use monomrn::loss::{GridOccupancy, MaskTarget, SequenceLossConfig, SscTarget, monomrn_loss};
use monomrn::model::conv::conv3d;
use monomrn::model::cost::{
    PartMacs, gru_sparse_macs, head_reads, model_cost, occupancy_from_labels, part_macs,
};
use monomrn::model::geometry::standard_geometry;
use monomrn::model::mask_updater::update_mask;
use monomrn::model::mrn::ReadoutHead;
use monomrn::model::ms_gru::StepOptions;
use monomrn::model::projection::surface_projection;
use monomrn::model::{ForwardOptions, MonoMrn, MonoMrnOutput, SceneBatch};
use monomrn::train::final_labels;
use serde::Serialize;

use super::stats::scene_labels;
use crate::guard::Guard;
use crate::heap;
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
    monomrn bench model --config configs/nyu.toml --repeat 2 --twin torch-fwd.json\n  \
    monomrn bench model --config configs/kitti.toml --repeat 1 --backward --parts --conv-reference conv-bwd.json\n  \
    monomrn bench model --config configs/kitti.toml --repeat 1 --backward --recompute\n\n\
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
    #[command(flatten)]
    pub recompute: super::RecomputeArg,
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
    /// whole_dense,whole_sparse --json FILE`, tools/torch-twin), printed beside ours as ratios. The twin
    /// mirrors configs/nyu.toml: give it with that one --config. Its conv3d is a second yardstick.
    #[arg(long, value_name = "FILE")]
    pub twin: Option<PathBuf>,
    /// A PyTorch timing of the reference convolution (`twin.py conv [--backward] --json FILE`, or any
    /// `twin.py time` report) as a second yardstick of the GMAC/s shares, for configs the twin does not mirror.
    #[arg(long, value_name = "FILE", conflicts_with = "twin")]
    pub conv_reference: Option<PathBuf>,
}

/// The part of `twin.py time --json` that the comparison reads.
#[derive(Debug, serde::Deserialize)]
struct TwinReport {
    torch: String,
    threads: usize,
    /// `forward` or `forward+backward`, as our rows' `pass`.
    pass: String,
    parts: std::collections::BTreeMap<String, TwinPart>,
    /// PyTorch's conv3d on the reference layer, timed in the same twin run (absent from older reports).
    conv3d: Option<TwinConv>,
    /// The same layer forward + backward (`time --backward` reports).
    conv3d_backward: Option<TwinConv>,
}

#[derive(Debug, serde::Deserialize)]
struct TwinConv {
    channels: usize,
    /// `forward` or `forward+backward`.
    pass: String,
    min_s: f64,
}

/// The part of `twin.py conv --json` (or of a `time` report) that `--conv-reference` reads.
#[derive(Debug, serde::Deserialize)]
struct ConvReport {
    conv3d: Option<TwinConv>,
}

impl TwinConv {
    /// PyTorch's rate of the reference layer, checked against the layer.
    fn rate(&self, path: &std::path::Path) -> anyhow::Result<ConvRate> {
        let Some(backward) = [false, true]
            .into_iter()
            .find(|&b| pass_name(b) == self.pass)
        else {
            anyhow::bail!(
                "{}: its conv3d timed an unknown pass {:?}",
                path.display(),
                self.pass
            );
        };
        if self.channels != REFERENCE_CONV_CHANNELS {
            anyhow::bail!(
                "{}: its conv3d has {} channels, the reference layer {REFERENCE_CONV_CHANNELS} (twin.py --channels)",
                path.display(),
                self.channels
            );
        }
        Ok(conv_rate("PyTorch (oneDNN)".into(), backward, self.min_s))
    }
}

/// The JSON report at `path`, which `what` wrote; the error names the file.
fn read_report<T: serde::de::DeserializeOwned>(
    path: &std::path::Path,
    what: &str,
) -> anyhow::Result<T> {
    let text =
        ssc_core::files::read_text(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not a {what} report", path.display()))
}

/// PyTorch's rates of the reference layer from `--twin` or `--conv-reference`, as many as they give.
fn pytorch_conv_rates(args: &Args, twin: Option<&TwinReport>) -> anyhow::Result<Vec<ConvRate>> {
    if let (Some(path), Some(twin)) = (&args.twin, twin) {
        return [&twin.conv3d, &twin.conv3d_backward]
            .into_iter()
            .flatten()
            .map(|c| c.rate(path))
            .collect();
    }
    let Some(path) = &args.conv_reference else {
        return Ok(Vec::new());
    };
    let report: ConvReport = read_report(path, "twin.py conv --json")?;
    let conv = report
        .conv3d
        .with_context(|| format!("{}: no conv3d timing in it", path.display()))?;
    Ok(vec![conv.rate(path)?])
}

#[derive(Debug, serde::Deserialize)]
struct TwinPart {
    median_s: f64,
}

impl TwinReport {
    fn read(path: &std::path::Path, backward: bool) -> anyhow::Result<Self> {
        let report: Self = read_report(path, "twin.py time --json")?;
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
    /// The most heap in use at once during the passes (the model, inputs and activations), MiB: what one pass
    /// needs.
    peak_heap_mib: f64,
    /// Heap in use before the passes (the weights and the input), MiB.
    start_heap_mib: f64,
    /// Peak resident set during the passes, MiB (None where /proc is unavailable): the heap's peak plus the
    /// binary, and freed blocks the heap keeps.
    peak_rss_mib: Option<f64>,
    /// Resident set before the passes, MiB.
    start_rss_mib: Option<f64>,
    /// MACs of one GRU iteration as run.
    gru_macs_per_iteration: u64,
    /// Voxels in the MS-GRU's mask.
    active_voxels: usize,
    /// MACs of the pass as run (3x the forward's for forward + backward).
    macs: u64,
    /// `macs` / `median_s`, in GMAC/s.
    gmac_per_s: f64,
    /// `gmac_per_s` over the best convolution rate of this run.
    share_of_best_conv: f64,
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
    /// Runs of the part in one pass of the whole model (with the masked-sparse GRU and a given m0).
    runs_per_pass: u64,
    /// Share of the whole masked-sparse pass's median: runs x this part's median over the whole's (for the
    /// losses, which the pass replaces by a mean-square stand-in, what a training step adds).
    share_of_pass: f64,
    /// MACs of one run (3x the forward's for forward + backward; 0 for the parts without convolutions).
    macs: u64,
    /// `macs` / `median_s`, in GMAC/s.
    gmac_per_s: f64,
    /// `gmac_per_s` over the best convolution rate of this run.
    share_of_best_conv: f64,
    /// The most heap in use at once while the part ran (the model and the inputs included), MiB.
    peak_heap_mib: f64,
    /// The PyTorch twin's median of the same part and pass (`--twin`), seconds.
    twin_median_s: Option<f64>,
}

/// One convolution layer's rate: the yardstick of every GMAC/s figure.
#[derive(Debug, Serialize)]
struct ConvRate {
    /// Who computed it: `monomrn` (the model's convolution router) or `PyTorch (oneDNN)`.
    by: String,
    /// The layer, e.g. `conv3d 32->32 3x3x3 pad 1, [1, 32, 60, 36, 60]`.
    layer: String,
    pass: &'static str,
    /// The fastest of the timed runs, seconds.
    min_s: f64,
    /// MACs of one run (3x the forward's for forward + backward).
    macs: u64,
    /// `macs` / `min_s`, in GMAC/s.
    gmac_per_s: f64,
}

#[derive(Debug, Serialize)]
struct Report {
    /// What computed: "Flex (CPU)" or the GPU adapter.
    device: String,
    threads: usize,
    /// ssc-sparse's micro-kernel on this CPU (`avx512`, `avx2` or `portable`): it decides the
    /// masked-sparse GRU's times.
    sparse_kernel: &'static str,
    /// The backward pass recomputed the elementwise ops' outputs (`--recompute`).
    recompute: bool,
    repeat: usize,
    /// The reference convolution's rates of this run; the best is the yardstick.
    conv_rates: Vec<ConvRate>,
    /// The best of `conv_rates`, GMAC/s.
    best_conv_gmac_per_s: f64,
    rows: Vec<Row>,
    parts: Vec<PartRow>,
}

/// Median and minimum of `repeat` timed runs of `run` after one warm-up.
fn timed_runs(repeat: u32, mut run: impl FnMut()) -> (f64, f64) {
    let mut times = Vec::new();
    for i in 0..=repeat {
        let t0 = Instant::now();
        run();
        if i > 0 {
            times.push(t0.elapsed().as_secs_f64());
        }
    }
    median_and_min(times)
}

/// Median and minimum of `repeat` timed runs of `f` after one warm-up, and the most heap it held at once (MiB,
/// its inputs and the model included); with `backward`, `f`'s outputs get a mean-square loss and its backward
/// pass. A part without differentiable outputs (the top-K) returns none and runs on the host.
fn time_part(repeat: u32, backward: bool, f: impl Fn() -> Vec<Tensor<5>>) -> (f64, f64, f64) {
    heap::reset_peak();
    let (median_s, min_s) = timed_runs(repeat, || {
        let outputs = f();
        let loss = outputs
            .into_iter()
            .map(|o| o.powf_scalar(2.0).mean())
            .reduce(|a, b| a + b);
        match loss {
            Some(loss) if backward => {
                let device = loss.device();
                let _grads = loss.backward();
                ssc_sparse::bench::wait(&device);
            }
            Some(loss) => {
                let _ = loss.into_scalar::<f32>();
            }
            None => {}
        }
    });
    (median_s, min_s, heap::peak_mib())
}

/// The reference layer of every GMAC/s share: the twin's `conv` layer (`twin.py conv`).
const REFERENCE_CONV_CHANNELS: usize = 32;
const REFERENCE_CONV_DIMS: [usize; 3] = [60, 36, 60];

fn reference_conv_layer() -> String {
    let c = REFERENCE_CONV_CHANNELS;
    let [x, y, z] = REFERENCE_CONV_DIMS;
    format!("conv3d {c}->{c} 3x3x3 pad 1, [1, {c}, {x}, {y}, {z}]")
}

fn reference_conv_macs(backward: bool) -> u64 {
    let c = REFERENCE_CONV_CHANNELS;
    let voxels: usize = REFERENCE_CONV_DIMS.iter().product();
    (c * c * 27 * voxels) as u64 * pass_factor(backward)
}

/// The reference layer's rate through the model's convolution router, best of `repeat.max(5)` (as the twin
/// reports oneDNN's); forward + backward puts a sum on the output, as the twin does.
fn time_reference_conv(device: &Device, backward: bool, repeat: u32) -> ConvRate {
    let c = REFERENCE_CONV_CHANNELS;
    let [x, y, z] = REFERENCE_CONV_DIMS;
    let layer = Conv3dConfig::new([c, c], [3, 3, 3])
        .with_padding(PaddingConfig3d::Explicit(1, 1, 1))
        .with_bias(false)
        .init(device);
    let input = part_input(
        Tensor::<5>::random([1, c, x, y, z], Distribution::Normal(0.0, 1.0), device),
        backward,
    );
    let (_, min_s) = timed_runs(repeat.max(5), || {
        let out = conv3d(&layer, input.clone());
        if backward {
            let _grads = out.sum().backward();
        } else {
            drop(out);
        }
        ssc_sparse::bench::wait(device);
    });
    conv_rate("monomrn".into(), backward, min_s)
}

/// The reference layer's rate from its fastest time.
fn conv_rate(by: String, backward: bool, min_s: f64) -> ConvRate {
    let macs = reference_conv_macs(backward);
    ConvRate {
        by,
        layer: reference_conv_layer(),
        pass: pass_name(backward),
        min_s,
        macs,
        gmac_per_s: gmac_per_s(macs, min_s),
    }
}

fn gmac_per_s(macs: u64, seconds: f64) -> f64 {
    macs as f64 / 1e9 / seconds
}

/// MACs counted for a pass per forward MAC: a backward computes two products (input and weight gradients) of
/// the forward's size.
fn pass_factor(backward: bool) -> u64 {
    if backward { 3 } else { 1 }
}

/// A part's input: differentiable with `backward`, as the whole model's intermediate tensors are.
fn part_input<const D: usize>(t: Tensor<D>, backward: bool) -> Tensor<D> {
    if backward { t.require_grad() } else { t }
}

/// The part that the whole pass replaces by a mean-square stand-in.
const LOSSES: &str = "losses";

/// One part's forward pass on its fixed inputs.
type PartFn<'a> = Box<dyn Fn() -> Vec<Tensor<5>> + 'a>;

/// A part to time: its name, its runs in one pass of the whole model, its forward MACs per run, and its pass.
struct Part<'a> {
    name: &'static str,
    runs_per_pass: u64,
    forward_macs: u64,
    run: PartFn<'a>,
}

impl<'a> Part<'a> {
    fn new(name: &'static str, runs_per_pass: u64, forward_macs: u64, run: PartFn<'a>) -> Self {
        Self {
            name,
            runs_per_pass,
            forward_macs,
            run,
        }
    }
}

/// Every part of `model` alone, on random inputs of the shapes the whole model feeds it (the MS-GRU steps on
/// the benchmark's `mask`, the projections on its depth map and geometry, the losses on its `labels`).
fn bench_parts(
    path: &std::path::Path,
    config: &MonoMrnConfig,
    model: &MonoMrn,
    batch: &SceneBatch,
    (labels, model_occupancy, mask): (&[u8], &[bool], &Tensor<5, Bool>),
    args: &Args,
) -> anyhow::Result<Vec<PartRow>> {
    let once: PartMacs = part_macs(model);
    let (coarse_head_reads, mrn_head_reads) = head_reads(model);
    let iterations = config.mrn.iterations as u64;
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
    // Only the shapes were wanted. Dropping the outputs is not enough on the autodiff device: its graph keeps
    // the pass's activations until the next backward frees the nodes no tensor reaches, which would land in the
    // first part's memory figure. An empty backward frees them now.
    drop(shapes);
    if args.backward {
        let _ = Tensor::<1>::zeros([1], &device)
            .require_grad()
            .sum()
            .backward();
    }
    let mut parts: Vec<Part<'_>> = vec![
        Part::new(
            "encoder",
            1,
            once.encoder,
            Box::new(|| vec![model.coarse.encoder.forward(image.clone()).unsqueeze_dim(4)]),
        ),
        Part::new(
            "coarse",
            1,
            once.coarse,
            Box::new(|| vec![model.coarse.net.forward(features.clone())]),
        ),
        Part::new(
            "head",
            coarse_head_reads,
            once.head,
            Box::new(|| vec![model.coarse.head.forward(hidden.clone())]),
        ),
        // A training step runs the losses once, inference never; the benchmark's pass has a mean-square
        // stand-in, so the losses' share is what a training step adds to it.
        Part::new(
            LOSSES,
            u64::from(args.backward),
            0,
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
        parts.push(Part::new(
            "projection",
            1,
            0,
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
        parts.push(Part::new(
            "input_aic",
            1,
            once.input_aic,
            Box::new(|| vec![mrn.input.forward(features.clone())]),
        ));
        let sparse_step_macs = gru_sparse_macs(model, model_occupancy)?.0;
        // The whole pass with the masked-sparse GRU runs sparse steps only.
        for (part, gru, runs, macs) in [
            ("gru_step_dense", GruKind::Dense, 0, once.gru_step_dense),
            (
                "gru_step_sparse",
                GruKind::MaskedSparse,
                iterations,
                sparse_step_macs,
            ),
        ] {
            let options = StepOptions {
                gru,
                conv: mrn.settings.mrn.conv(),
                grow: mrn.settings.mrn.grow(),
            };
            let (input, h_state, mask) = (&input, &h_state, mask);
            parts.push(Part::new(
                part,
                runs,
                macs,
                Box::new(move || {
                    vec![
                        mrn.grus[0]
                            .forward(input.clone(), h_state.clone(), mask.clone(), options)
                            .0,
                    ]
                }),
            ));
        }
        if let Some(ReadoutHead::Own(h) | ReadoutHead::Corrected(h)) = &mrn.head {
            parts.push(Part::new(
                "mrn_head",
                mrn_head_reads,
                once.head,
                Box::new(|| vec![h.forward(hidden.clone())]),
            ));
        }
        if let Some(updater) = &mrn.mask_updater {
            // m0 is given, so the updater runs once after every step.
            parts.push(Part::new(
                "mask_updater",
                iterations,
                once.mask_updater,
                Box::new(|| vec![updater.forward(logits.clone())]),
            ));
            let k = config.mask.top_k().resolve(gx * gy * gz);
            let mask_logits =
                Tensor::<5>::random([1, 2, gx, gy, gz], Distribution::Normal(0.0, 1.0), &device);
            parts.push(Part::new(
                "top_k",
                if config.mask.update { iterations } else { 0 },
                0,
                Box::new(move || {
                    let _ = update_mask(mask.clone(), mask_logits.clone(), k);
                    Vec::new()
                }),
            ));
        }
    }
    Ok(parts
        .into_iter()
        .map(|part| {
            let (median_s, min_s, peak_heap_mib) = time_part(args.repeat, args.backward, part.run);
            eprintln!("timed {} part {}", path.display(), part.name);
            let macs = part.forward_macs * pass_factor(args.backward);
            PartRow {
                config: path.display().to_string(),
                part: part.name,
                pass: pass_name(args.backward),
                median_s,
                min_s,
                runs_per_pass: part.runs_per_pass,
                share_of_pass: 0.0,
                macs,
                gmac_per_s: gmac_per_s(macs, median_s),
                share_of_best_conv: 0.0,
                peak_heap_mib,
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
    let mask = Tensor::<5, Bool>::from_data(
        TensorData::new(occupancy.clone(), [1, 1, gx, gy, gz]),
        device,
    );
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
    let cost = model_cost(&sparse_model, None)?;
    // The forward MACs without the GRU steps, to which each row adds its steps' MACs as they ran.
    let macs_without_gru =
        cost.total_dense_macs - cost.gru.dense_macs_per_iteration * config.mrn.iterations as u64;
    let mut rows = Vec::new();
    for gru in [GruKind::MaskedSparse, GruKind::Dense] {
        let mut model = sparse_model.clone();
        model.set_gru(gru);
        let start_rss = reset_peak_rss().then(|| status_kib("VmRSS:")).flatten();
        heap::reset_peak();
        let start_heap_mib = heap::in_use_mib();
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
                let _labels = final_labels(&out, &batch.geometry, model.config());
            }
            if i > 0 {
                times.push(t0.elapsed().as_secs_f64());
                gru_times.push(stats.iter().map(|s| s.elapsed.as_secs_f64()).sum());
            }
            last = Some(stats);
        }
        let stats = last.unwrap_or_default();
        let (median_s, min_s) = median_and_min(times);
        let macs = (macs_without_gru + stats.iter().map(|s| s.macs).sum::<u64>())
            * pass_factor(args.backward);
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
            peak_heap_mib: heap::peak_mib(),
            start_heap_mib,
            peak_rss_mib: crate::output::peak_rss_mib(),
            start_rss_mib: start_rss.map(|k| k / 1024.0),
            gru_macs_per_iteration: stats.first().map_or(0, |s| s.macs),
            active_voxels: stats.first().map_or(0, |s| s.active),
            macs,
            gmac_per_s: gmac_per_s(macs, median_s),
            share_of_best_conv: 0.0,
            twin_median_s: None,
        });
        eprintln!(
            "timed {} with the {} GRU",
            path.display(),
            rows.last().map_or("", |r| r.gru)
        );
    }
    let parts = if args.parts {
        let scene = (labels.as_slice(), occupancy.as_slice(), &mask);
        bench_parts(path, &config, &sparse_model, &batch, scene, args)?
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
        .reads_opt(
            "the conv3d timing --conv-reference",
            args.conv_reference.as_deref(),
        )
        .writes("--json", args.json.as_deref())
        .check()?;
    if args.recompute.on && !args.backward {
        anyhow::bail!("--recompute changes the backward pass: give it with --backward");
    }
    if args.twin.is_some() && configs.len() != 1 {
        anyhow::bail!(
            "--twin mirrors one model (configs/nyu.toml): give it with exactly one --config, not {}",
            configs.len()
        );
    }
    let opened = args.device.open()?;
    let device = if args.backward {
        monomrn::compute::training_device(&opened.device, args.recompute.on)
    } else {
        opened.device.clone()
    };
    let twin = match &args.twin {
        Some(p) => Some(TwinReport::read(p, args.backward)?),
        None => None,
    };
    let pytorch_conv = pytorch_conv_rates(&args, twin.as_ref())?;
    // Our rates of the reference layer (forward, and forward + backward with --backward) are timed before and
    // after every config, and the best of each kept: a single measurement caught in a slow moment of a
    // shared machine would inflate every share. The yardstick is the best rate of any pass, as a training
    // step's 3x MACs are counted against the forward rate.
    let time_ours = || {
        let forward = time_reference_conv(&opened.device, false, args.repeat);
        let backward = args
            .backward
            .then(|| time_reference_conv(&device, true, args.repeat));
        std::iter::once(forward).chain(backward).collect::<Vec<_>>()
    };
    let mut ours = time_ours();
    let (mut rows, mut parts) = (Vec::new(), Vec::new());
    for path in &configs {
        let (r, p) = bench_config(path, &args, &device)?;
        rows.extend(r);
        parts.extend(p);
        for (best, again) in ours.iter_mut().zip(time_ours()) {
            if again.min_s < best.min_s {
                *best = again;
            }
        }
    }
    let conv_rates: Vec<ConvRate> = ours.into_iter().chain(pytorch_conv).collect();
    let best_conv = conv_rates.iter().map(|r| r.gmac_per_s).fold(0.0, f64::max);
    for r in &mut rows {
        r.share_of_best_conv = r.gmac_per_s / best_conv;
    }
    for p in &mut parts {
        p.share_of_best_conv = p.gmac_per_s / best_conv;
        let whole = rows
            .iter()
            .find(|r| r.config == p.config && r.gru == "masked-sparse")
            .map_or(f64::NAN, |r| r.median_s);
        p.share_of_pass = p.runs_per_pass as f64 * p.median_s / whole;
    }
    println!(
        "{}, {} threads, sparse micro-kernel {}{}",
        opened.adapter,
        rayon::current_num_threads(),
        ssc_sparse::kernels::kernel_isa(),
        if args.recompute.on {
            ", elementwise outputs recomputed in the backward (--recompute)"
        } else {
            ""
        }
    );
    for r in &conv_rates {
        println!(
            "reference: {} by {}, {}: best {:.4} s, {:.1} GMAC/s",
            r.layer, r.by, r.pass, r.min_s, r.gmac_per_s
        );
    }
    println!(
        "{:<22} {:<14} {:<17} {:>5} {:>9} {:>9} {:>8} {:>11} {:>8} {:>8} {:>7} {:>8} {:>8} {:>8}",
        "config",
        "gru",
        "pass",
        "iters",
        "median s",
        "min s",
        "GRU s",
        "GRU GMAC/it",
        "|A|",
        "GMAC",
        "GMAC/s",
        "of conv",
        "heap MiB",
        "RSS MiB"
    );
    let mib = |m: Option<f64>| m.map_or("n/a".to_string(), |m| format!("{m:.0}"));
    for r in &rows {
        println!(
            "{:<22} {:<14} {:<17} {:>5} {:>9.3} {:>9.3} {:>8.3} {:>11.2} {:>8} {:>8.1} {:>7.1} {:>7.1}% {:>8.0} {:>8}",
            r.config,
            r.gru,
            r.pass,
            r.iterations,
            r.median_s,
            r.min_s,
            r.gru_median_s,
            r.gru_macs_per_iteration as f64 / 1e9,
            r.active_voxels,
            r.macs as f64 / 1e9,
            r.gmac_per_s,
            100.0 * r.share_of_best_conv,
            r.peak_heap_mib,
            mib(r.peak_rss_mib)
        );
    }
    if !parts.is_empty() {
        println!(
            "parts alone (random inputs of their shapes; runs and share of the masked-sparse pass; MACs per run):"
        );
        for p in &parts {
            let rate = if p.macs == 0 {
                "no convolutions".to_string()
            } else {
                format!(
                    "{:>7.2} GMAC {:>6.1} GMAC/s {:>5.1}% of conv",
                    p.macs as f64 / 1e9,
                    p.gmac_per_s,
                    100.0 * p.share_of_best_conv
                )
            };
            println!(
                "  {:<22} {:<16} {:<17} median {:>8.3} s  min {:>8.3} s  x{} = {:>5.1}% of the pass  {rate}  heap {:.0} MiB",
                p.config,
                p.part,
                p.pass,
                p.median_s,
                p.min_s,
                p.runs_per_pass,
                100.0 * p.share_of_pass,
                p.peak_heap_mib
            );
        }
        for r in rows.iter().filter(|r| r.gru == "masked-sparse") {
            let named: f64 = parts
                .iter()
                .filter(|p| p.config == r.config && p.part != LOSSES)
                .map(|p| p.share_of_pass)
                .sum();
            println!(
                "  {:<22} {:<16} {:<17} {:>5.1}% of the pass in no part (activations, upsampling, arg-max, copies)",
                r.config,
                "rest",
                r.pass,
                100.0 * (1.0 - named)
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
                recompute: args.recompute.on,
                repeat: args.repeat as usize,
                conv_rates,
                best_conv_gmac_per_s: best_conv,
                rows,
                parts,
            },
        )?;
    }
    Ok(())
}
