//! The `monomrn` command line: parses arguments, runs one subcommand, maps the outcome to an exit code.
//!
//! Exit codes: 0 success, 1 a runtime or input failure (printed as one line `error: ...` naming the file and
//! the problem), 2 bad arguments (clap's own). A closed stdout (`monomrn demo | head`) ends the process quietly,
//! as it ends any Unix tool, instead of a panic in the next `println!`.

mod cmd;
mod guard;
mod heap;
mod output;
mod output_set;
mod report;

use std::process::ExitCode;

use clap::{CommandFactory, Parser, Subcommand};

#[global_allocator]
static HEAP: heap::CountedSystem = heap::CountedSystem;

/// Monocular semantic scene completion (MonoMRN, ICCV 2025) in Rust.
#[derive(Parser)]
#[command(
    name = "monomrn",
    version,
    about = "Monocular semantic scene completion (MonoMRN, ICCV 2025) in Rust: one RGB image and its camera in, a semantic voxel grid out.",
    propagate_version = true
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Score predicted label grids against ground truth (MonoScene's protocol).
    Score(cmd::score::Args),
    /// Convert dataset files (an NYUv2 SSCNet `.bin`) to `.npy` targets.
    Convert(cmd::convert::Args),
    /// Synthesize a dataset of rendered scenes in the real NYUv2 / SemanticKITTI file formats.
    Synth(cmd::synth::Args),
    /// Apply an image corruption (brightness, fog, motion blur, darkness) at a given severity.
    Corrupt(cmd::corrupt::Args),
    /// Evaluate a checkpoint under every image corruption, with and without the MRN.
    Robustness(cmd::robustness::Args),
    /// Parameters and MACs per module of a model config, dense and sparse.
    Stats(cmd::stats::Args),
    /// Train a model from a TOML config; resumable, with checkpoints and a metrics log.
    Train(cmd::train::Args),
    /// Train the depth stage of a `depth.source = "stage"` config alone (SILog); resumable like train.
    TrainDepth(cmd::train::DepthArgs),
    /// Evaluate a checkpoint on a dataset split (MonoScene's protocol), coarse and final outputs.
    Eval(cmd::eval::Args),
    /// Run the paper's ablation study (Tables 3-6): train and score every variant, write the tables.
    Ablate(cmd::ablate::Args),
    /// Run a checkpoint on your own image and camera; write the label grid, meshes, renders and a viewer.
    Infer(cmd::infer::Args),
    /// Run a checkpoint over a whole split; keep the predictions (SemanticKITTI's submission layout).
    Predict(cmd::predict::Args),
    /// The embedded default: synthesize a scene, run the shipped model, write outputs, print metrics.
    Demo(cmd::demo::Args),
    /// Run the performance suite and print machine-readable timings.
    Bench(cmd::bench::Args),
}

impl Command {
    /// A flag combination that clap's attributes cannot express, reported as clap reports its own.
    fn usage_error(&self) -> Option<String> {
        match self {
            Command::Corrupt(args) => args.usage_error(),
            Command::Eval(args) => args.input.split.scoring_error(),
            Command::Robustness(args) => args.input.split.scoring_error(),
            Command::Synth(args) => args.usage_error(),
            _ => None,
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Score(args) => cmd::score::run(args),
        Command::Convert(args) => cmd::convert::run(args),
        Command::Synth(args) => cmd::synth::run(args),
        Command::Corrupt(args) => cmd::corrupt::run(args),
        Command::Robustness(args) => cmd::robustness::run(args),
        Command::Stats(args) => cmd::stats::run(args),
        Command::Train(args) => cmd::train::run(args),
        Command::TrainDepth(args) => cmd::train::run_depth(args),
        Command::Eval(args) => cmd::eval::run(args),
        Command::Ablate(args) => cmd::ablate::run(args),
        Command::Infer(args) => cmd::infer::run(args),
        Command::Predict(args) => cmd::predict::run(args),
        Command::Demo(args) => cmd::demo::run(args),
        Command::Bench(args) => cmd::bench::run(args),
    }
}

fn main() -> ExitCode {
    restore_default_sigpipe();
    keep_large_blocks_in_the_heap();
    let cli = Cli::parse();
    if let Some(message) = cli.command.usage_error() {
        Cli::command()
            .error(clap::error::ErrorKind::ArgumentConflict, message)
            .exit();
    }
    output::init_logging();
    match on_a_pool_worker(|| run(cli)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) if output::is_broken_pipe(&err) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::from(1)
        }
    }
}

/// glibc's malloc gives every block above 32 MiB its own `mmap` and unmaps it when freed, so each of the
/// model's large activations (a 192-channel feature of the 60x36x60 grid is 100 MB) comes back as fresh pages
/// that the kernel faults in and zeroes, on every pass. Served from the heap and kept there when freed, they
/// are reused: `bench model` on nyu.toml took 3.8 M page faults and 10 s of system time with the default, 0.27 M
/// and 1.4 s this way, for a peak RSS about 8 % higher (949 against 882 MB). Every thread allocates from the
/// main heap: the commands run on a pool worker ([`on_a_pool_worker`]), and a thread's own arena is at most
/// 64 MiB, beyond which glibc maps blocks again whatever `M_MMAP_MAX` says (2.6 M page faults on the same
/// benchmark).
fn keep_large_blocks_in_the_heap() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: called in `main` before any allocation of a tensor; all three are valid mallopt parameters.
    unsafe {
        libc::mallopt(libc::M_MMAP_MAX, 0);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
        libc::mallopt(libc::M_ARENA_MAX, 1);
    }
}

/// Runs `command` on a worker thread of rayon's global pool rather than on the main thread.
///
/// Every parallel op (Flex's and our kernels') started from outside the pool queues its job, wakes a worker
/// and sleeps on a lock until it is done; started from a worker, it splits in place. A training step starts
/// thousands of them: on the main thread, synth-tiny spent 5 % of its samples in the kernel's futex
/// wake-ups and context switches alone. The workers get the main thread's 8 MiB stack instead of the
/// default 2 MiB, so the commands keep the stack they had.
fn on_a_pool_worker<T: Send>(command: impl FnOnce() -> T + Send) -> T {
    const MAIN_THREAD_STACK: usize = 8 << 20;
    // Only fails if the global pool already exists, which is then used as it is.
    let _ = rayon::ThreadPoolBuilder::new()
        .stack_size(MAIN_THREAD_STACK)
        .build_global();
    rayon::scope(|_| command())
}

/// Rust ignores SIGPIPE, so a write to a closed pipe returns an error, and `println!` panics on it. The default
/// action ends the process quietly instead, as for other command-line tools.
fn restore_default_sigpipe() {
    #[cfg(unix)]
    // SAFETY: called first in `main`, before any other thread exists; SIG_DFL is a valid handler.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}
