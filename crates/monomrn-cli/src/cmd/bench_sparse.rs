//! `monomrn bench sparse`: sparse 3D convolution (submanifold and regular, fast Flex kernels
//! through the Burn modules) against Burn Flex's dense `conv3d` on the same grids, in one run.
//! The measurements live in [`ssc_sparse::bench`]; this file parses flags, sets the thread pool
//! and prints / writes the report.

use std::path::PathBuf;

use anyhow::Context;
use serde::Serialize;
use ssc_sparse::bench::{Case, CaseReport, ConvTiming, MeasureOptions, measure};

use crate::output::write_json;

/// Flags of `monomrn bench sparse`.
#[derive(clap::Args)]
#[command(after_help = "Examples:\n  \
    monomrn bench sparse --threads 1,2 --json sparse.json\n  \
    monomrn bench sparse --threads 1 --cases indoor-random-20k,outdoor-surface-100k --channels 32\n  \
    monomrn bench sparse --quick\n\n\
    Cases: indoor-random-20k, indoor-surface-20k (60x36x60), outdoor-random-100k, outdoor-surface-100k\n\
    (256x256x32). Times are the minimum over --reps runs after one warm-up; quote ratios from one run.")]
pub struct Args {
    #[command(flatten)]
    pub device: super::DeviceArg,
    /// Also write the report as JSON to FILE, atomically.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Threads of the local rayon pool; a comma-separated list runs every case at each count in
    /// this one run, so that thread-scaling ratios come from one run (default: all cores).
    #[arg(long, value_delimiter = ',', value_name = "N,...", value_parser = super::parse::threads)]
    pub threads: Vec<usize>,
    /// Comma-separated cases (default: all four).
    #[arg(long, value_delimiter = ',', value_parser = parse_case, value_name = "CASE,...")]
    pub cases: Vec<Case>,
    /// Comma-separated channel counts, cin = cout (default: 32,64).
    #[arg(long, value_delimiter = ',', value_name = "C,...", value_parser = super::parse::at_least_one)]
    pub channels: Vec<usize>,
    /// Timed repetitions of each sparse measurement (minimum reported).
    #[arg(long, default_value_t = 5, value_name = "N")]
    pub reps: usize,
    /// A fast smoke run: one repetition, 32 channels, no dense forward+backward on outdoor grids.
    #[arg(long)]
    pub quick: bool,
    /// Skip the dense forward+backward (it takes minutes on the outdoor grid).
    #[arg(long)]
    pub no_dense_backward: bool,
    /// Seed of the scenes and tensors.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

fn parse_case(s: &str) -> Result<Case, String> {
    Case::from_name(s).ok_or_else(|| {
        let names: Vec<&str> = Case::ALL.iter().map(|c| c.name()).collect();
        format!("unknown case '{s}', expected one of {}", names.join(", "))
    })
}

#[derive(Serialize)]
struct Report {
    /// ssc-sparse's micro-kernel on this CPU (`avx512`, `avx2` or `portable`).
    sparse_kernel: &'static str,
    cases: Vec<CaseJson>,
}

#[derive(Serialize)]
struct CaseJson {
    name: &'static str,
    grid: [usize; 3],
    active: usize,
    cin: usize,
    cout: usize,
    threads: usize,
    subm: ConvJson,
    regular: ConvJson,
    dense: DenseJson,
    max_abs_err_vs_dense: f32,
}

#[derive(Serialize)]
struct ConvJson {
    rulebook_ms: f64,
    forward_ms: f64,
    backward_ms: f64,
    macs: u64,
    output_sites: usize,
    forward_gmacs_per_s: f64,
}

#[derive(Serialize)]
struct DenseJson {
    forward_ms: f64,
    backward_ms: Option<f64>,
    macs: u64,
    forward_gmacs_per_s: f64,
}

fn gmacs(macs: u64, ms: f64) -> f64 {
    macs as f64 / (ms * 1e6)
}

fn conv_json(t: &ConvTiming) -> ConvJson {
    ConvJson {
        rulebook_ms: t.rulebook_ms,
        forward_ms: t.forward_ms,
        backward_ms: t.backward_ms,
        macs: t.macs,
        output_sites: t.output_sites,
        forward_gmacs_per_s: gmacs(t.macs, t.forward_ms),
    }
}

fn case_json(r: &CaseReport) -> CaseJson {
    CaseJson {
        name: r.case.name(),
        grid: r.case.grid(),
        active: r.case.active(),
        cin: r.channels,
        cout: r.channels,
        threads: r.threads,
        subm: conv_json(&r.subm),
        regular: conv_json(&r.regular),
        dense: DenseJson {
            forward_ms: r.dense.forward_ms,
            backward_ms: r.dense.backward_ms,
            macs: r.dense.macs,
            forward_gmacs_per_s: gmacs(r.dense.macs, r.dense.forward_ms),
        },
        max_abs_err_vs_dense: r.max_abs_err_vs_dense,
    }
}

/// Runs `monomrn bench sparse`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let threads = if args.threads.is_empty() {
        vec![std::thread::available_parallelism().map_or(1, |n| n.get())]
    } else {
        args.threads.clone()
    };
    let cases = if args.cases.is_empty() {
        Case::ALL.to_vec()
    } else {
        args.cases.clone()
    };
    let channels = match (args.channels.is_empty(), args.quick) {
        (false, _) => args.channels.clone(),
        (true, true) => vec![32],
        (true, false) => vec![32, 64],
    };
    let reps = if args.quick { 1 } else { args.reps.max(1) };
    let pools = threads
        .iter()
        .map(|&n| rayon::ThreadPoolBuilder::new().num_threads(n).build())
        .collect::<Result<Vec<_>, _>>()
        .context("building the rayon thread pools")?;
    println!("sparse micro-kernel: {}", ssc_sparse::kernels::kernel_isa());
    println!(
        "{:<22} {:>3} {:>2} {:<7} {:>9} {:>9} {:>10} {:>7} {:>10} {:>11} {:>8} {:>9}",
        "case",
        "C",
        "th",
        "conv",
        "rb_ms",
        "fwd_ms",
        "fwdbwd_ms",
        "GMAC/s",
        "dense_fwd",
        "dense_fb",
        "x_dense",
        "max_err"
    );
    let device = args.device.device()?;
    let mut reports = Vec::new();
    for &case in &cases {
        for (&c, pool) in channels
            .iter()
            .flat_map(|c| pools.iter().map(move |p| (c, p)))
        {
            let outdoor = case.grid()[0] > 100;
            let opts = MeasureOptions {
                device: device.clone(),
                channels: c,
                reps,
                dense_reps: if outdoor || args.quick { 1 } else { 3 },
                dense_backward: !(args.no_dense_backward || args.quick && outdoor),
                seed: args.seed,
            };
            let report = pool
                .install(|| measure(case, &opts))
                .with_context(|| format!("benchmark case {}", case.name()))?;
            for (kind, t) in [("subm", &report.subm), ("regular", &report.regular)] {
                let dense_fb = report
                    .dense
                    .backward_ms
                    .map_or("-".to_string(), |v| format!("{v:.1}"));
                println!(
                    "{:<22} {:>3} {:>2} {:<7} {:>9.2} {:>9.2} {:>10.2} {:>7.1} {:>10.1} {:>11} {:>7.1}x {:>9.2e}",
                    case.name(),
                    c,
                    report.threads,
                    kind,
                    t.rulebook_ms,
                    t.forward_ms,
                    t.backward_ms,
                    gmacs(t.macs, t.forward_ms),
                    report.dense.forward_ms,
                    dense_fb,
                    report.dense.forward_ms / t.forward_ms,
                    report.max_abs_err_vs_dense
                );
            }
            reports.push(report);
        }
    }
    if let Some(path) = &args.json {
        let json = Report {
            sparse_kernel: ssc_sparse::kernels::kernel_isa(),
            cases: reports.iter().map(case_json).collect(),
        };
        write_json(path, &json)?;
    }
    Ok(())
}
