//! The training loop of [`train`] and the run directory it maintains.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::optim::momentum::MomentumConfig;
use burn::optim::{
    AdamWConfig, GradientsParams, ModuleOptimizer, SgdConfig, decay::WeightDecayConfig,
};
use burn::prelude::*;
use burn::tensor::Bytes;
use serde_json::json;

use super::TrainError;
use super::checkpoint::{Checkpoint, CheckpointHeader, load_model};
use super::evaluate::evaluate;
use super::events::{EpochReport, EvalScores, StepReport, StopReason, TrainEvents};
use super::plot::{ValPoint, write_plot};
use super::schedule::PolyLr;
use crate::config::{MonoMrnConfig, OptimizerKind};
use crate::data::{DataError, Prefetcher, Split, SscDataset, epoch_order};
use crate::loss::{GridOccupancy, MaskTarget, SequenceLossConfig, SscTarget, monomrn_loss};
use crate::mask_stats::MaskStats;
use crate::model::MonoMrn;

/// The latest state of a run (continued by `--resume`).
pub const LATEST_CHECKPOINT: &str = "latest.ckpt";
/// The state with the best validation mIoU of the final output.
pub const BEST_CHECKPOINT: &str = "best.ckpt";
/// One JSON object per line: `{"type": "step" | "epoch", ...}`.
pub const METRICS_LOG: &str = "metrics.jsonl";
/// Loss and metric curves.
pub const PLOT_FILE: &str = "plot.png";
/// The resolved config.
pub const RUN_CONFIG: &str = "config.toml";
/// Seed, git revision, versions.
pub const RUN_INFO: &str = "run.json";
/// The Burn version this crate is pinned to (`burn = "=0.22.1"` in the workspace `Cargo.toml`).
pub const BURN_VERSION: &str = "0.22.1";

/// Facts about the run that only the caller knows.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunInfo {
    /// `git rev-parse HEAD` of the source tree, when known.
    pub git_revision: Option<String>,
}

/// How to run [`train`].
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Dataset root (NYU: holds `NYUtrain/`, `NYUtest/`; KITTI: `dataset/sequences/`).
    pub data_root: PathBuf,
    /// Run directory (created if needed).
    pub run_dir: PathBuf,
    /// Continue the run in `run_dir` from its `latest.ckpt`.
    pub resume: bool,
    /// Stop cleanly (checkpoint written) once this much wall time would be exceeded.
    pub max_minutes: Option<f64>,
    /// Write `latest.ckpt` every this many steps as well as at epoch ends (0 = only at epoch ends and stops).
    pub checkpoint_every_steps: u64,
    /// Use only the first N training samples.
    pub max_train_samples: Option<usize>,
    /// Use only the first N validation samples (`Some(0)`: no validation, no `best.ckpt`).
    pub max_val_samples: Option<usize>,
    /// Stop (like `max_minutes`) after this many steps of this invocation; for tests of resuming.
    pub stop_after_steps: Option<u64>,
    /// Compute device without autodiff (e.g. `Device::flex()`); training adds autodiff.
    pub device: Device,
    /// Caller-side facts saved in `run.json`.
    pub run_info: RunInfo,
}

/// The outcome of [`train`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrainSummary {
    /// Why it stopped.
    pub stop: StopReason,
    /// Steps completed in total.
    pub step: u64,
    /// Steps of the full run.
    pub total_steps: u64,
    /// Scores of the last validation.
    pub last_val: Option<EvalScores>,
    /// Best final mIoU and its step.
    pub best: Option<(f64, u64)>,
    /// Wall time of the run so far, every invocation together (validation and checkpoints included).
    pub elapsed_s: f64,
}

/// Every float parameter of `model`, flattened in module order: what two runs are compared by (the record
/// bytes also hold parameter ids, which differ between processes).
pub fn parameter_values(model: &MonoMrn) -> Vec<f32> {
    struct Collect(Vec<f32>);
    impl burn::module::ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            let data = param.val().into_data().convert::<f32>();
            self.0.extend(data.iter::<f32>());
        }
    }
    let mut c = Collect(Vec::new());
    model.visit(&mut c);
    c.0
}

fn record_error(path: &Path, what: &'static str, e: impl std::fmt::Display) -> TrainError {
    super::CheckpointError::Record {
        path: path.to_path_buf(),
        what,
        message: e.to_string(),
    }
    .into()
}

fn build_optimizer(config: &MonoMrnConfig) -> ModuleOptimizer {
    let t = &config.train;
    match t.optimizer {
        // PyTorch's SGD: dampening 0 (Burn's default is 0.1, docs/design.md §2), L2 weight decay on the gradient.
        OptimizerKind::Sgd => SgdConfig::new()
            .with_momentum(Some(
                MomentumConfig::new()
                    .with_momentum(t.momentum)
                    .with_dampening(0.0),
            ))
            .with_weight_decay(Some(WeightDecayConfig::new(t.weight_decay as f32)))
            .init(),
        OptimizerKind::Adamw => AdamWConfig::new()
            .with_weight_decay(t.weight_decay as f32)
            .init(),
    }
}

/// The device seed of step `k`: the same seed before each step's forward pass makes dropout (the mask
/// updater's) reproducible across a resume. SplitMix64's finaliser mixes `(seed, k)`.
fn step_seed(seed: u64, step: u64) -> u64 {
    let mut z = seed ^ step.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Appends JSON lines to `metrics.jsonl` and keeps what the plot needs.
struct MetricsLog {
    path: PathBuf,
    losses: Vec<(u64, f64)>,
    val: Vec<ValPoint>,
}

impl MetricsLog {
    /// A fresh log, or (on resume) the existing one cut back to the lines up to `step`, so that the steps
    /// redone after a crash are not logged twice.
    fn open(path: PathBuf, resume_step: Option<u64>) -> Result<Self, TrainError> {
        let mut log = Self {
            path,
            losses: Vec::new(),
            val: Vec::new(),
        };
        let mut kept = String::new();
        if let Some(limit) = resume_step
            && let Ok(text) = std::fs::read_to_string(&log.path)
        {
            for line in text.lines() {
                let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
                    continue;
                };
                if v["step"].as_u64().is_none_or(|s| s > limit) {
                    continue;
                }
                log.remember(&v);
                kept.push_str(line);
                kept.push('\n');
            }
        }
        std::fs::write(&log.path, kept).map_err(io_error(&log.path))?;
        Ok(log)
    }

    fn remember(&mut self, v: &serde_json::Value) {
        let step = v["step"].as_u64().unwrap_or(0);
        match v["type"].as_str() {
            Some("step") => self
                .losses
                .push((step, v["loss"].as_f64().unwrap_or(f64::NAN))),
            Some("epoch") if v["val"].is_object() => {
                let s = |out: &str, key: &str| {
                    let node = &v["val"][out];
                    match key {
                        "iou" => node["completion"]["iou"].as_f64(),
                        _ => node["ssc"]["miou"].as_f64(),
                    }
                    .unwrap_or(0.0)
                };
                self.val.push((
                    step,
                    s("coarse", "iou"),
                    s("coarse", "miou"),
                    s("final", "iou"),
                    s("final", "miou"),
                ));
            }
            _ => {}
        }
    }

    fn append(&mut self, v: serde_json::Value) -> Result<(), TrainError> {
        self.remember(&v);
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&self.path)
            .map_err(io_error(&self.path))?;
        writeln!(f, "{v}").map_err(io_error(&self.path))
    }
}

/// Mutable position of the run (what the checkpoint header stores).
struct Position {
    header: CheckpointHeader,
}

/// Trains a model as configured, in `options.run_dir` (see the module docs of [`crate::train`]).
///
/// # Errors
/// Dataset, checkpoint and I/O errors naming the file; [`TrainError::RunExists`] for a fresh start in a used
/// run directory; [`TrainError::ConfigChanged`] when resuming with another config;
/// [`TrainError::NonFiniteLoss`].
pub fn train(
    config: &MonoMrnConfig,
    options: &TrainOptions,
    events: &mut dyn TrainEvents,
) -> Result<TrainSummary, TrainError> {
    let start = Instant::now();
    let run_dir = &options.run_dir;
    let latest_path = run_dir.join(LATEST_CHECKPOINT);
    let best_path = run_dir.join(BEST_CHECKPOINT);
    let config_toml = config.to_toml_string();
    let seed = config.train.seed;
    let classes = config.dataset.num_classes;
    let eval_dims = config.grid.dims.map(|d| d * config.grid.eval_upsample);

    let mut train_set = SscDataset::open(&options.data_root, config, Split::Train)?;
    if let Some(n) = options.max_train_samples {
        train_set.truncate(n);
    }
    let train_set = Arc::new(train_set);
    let val_set = match SscDataset::open(&options.data_root, config, Split::Val) {
        Ok(_) if options.max_val_samples == Some(0) => None,
        Ok(mut v) => {
            if let Some(n) = options.max_val_samples {
                v.truncate(n);
            }
            Some(Arc::new(v))
        }
        Err(DataError::Empty { .. } | DataError::Layout { .. }) => None,
        Err(e) => return Err(e.into()),
    };
    let batch_size = config.train.batch_size.max(1);
    let batches_per_epoch = train_set.len().div_ceil(batch_size) as u64;
    let total_steps = batches_per_epoch * config.train.epochs as u64;

    let device = options.device.clone().autodiff();
    let valid_device = options.device.clone();
    let (mut model, mut optim, mut pos) = if options.resume {
        if !latest_path.is_file() {
            return Err(TrainError::NothingToResume { path: latest_path });
        }
        let ckpt = Checkpoint::read(&latest_path)?;
        if ckpt.header.config_toml != config_toml {
            return Err(TrainError::ConfigChanged {
                run_dir: run_dir.clone(),
                field: "config.toml",
            });
        }
        if ckpt.header.total_steps != total_steps {
            return Err(TrainError::ConfigChanged {
                run_dir: run_dir.clone(),
                field: "dataset size",
            });
        }
        let model = load_model(config, &ckpt, &latest_path, &device)?;
        let optim = build_optimizer(config)
            .from_bytes(Bytes::from_bytes_vec(ckpt.optimizer.clone()))
            .map_err(|e| record_error(&latest_path, "optimizer", e))?;
        (
            model,
            optim,
            Position {
                header: ckpt.header,
            },
        )
    } else {
        if latest_path.exists() {
            return Err(TrainError::RunExists { path: latest_path });
        }
        device.seed(seed);
        let mut model = MonoMrn::init(config, &device);
        // A fresh run starts from the ImageNet encoder when the config names one (a resumed run has its
        // weights in the checkpoint).
        if let Some(report) = model.load_pretrained_encoder()? {
            tracing::info!(?report, "loaded the pretrained encoder");
        }
        // Created only now, so that a bad dataset, config or weights file leaves no empty run directory behind.
        std::fs::create_dir_all(run_dir).map_err(io_error(run_dir))?;
        write_run_files(run_dir, config, &config_toml, options)?;
        let header = CheckpointHeader {
            config_toml: config_toml.clone(),
            step: 0,
            epoch: 0,
            batch_in_epoch: 0,
            total_steps,
            epoch_loss_sum: 0.0,
            epoch_loss_count: 0,
            best: None,
            elapsed_s: 0.0,
            finished: false,
        };
        (model, build_optimizer(config), Position { header })
    };
    let mut log = MetricsLog::open(
        run_dir.join(METRICS_LOG),
        options.resume.then_some(pos.header.step),
    )?;
    let schedule = PolyLr::new(config.train.lr, config.train.poly_power, total_steps);
    let loss_config = SequenceLossConfig::from_config(config);
    let budget_s = options.max_minutes.map(|m| m * 60.0);
    let mut step_time_s: Option<f64> = None;
    let mut val_time_s: Option<f64> = None;
    let mut steps_this_run = 0u64;
    let mut last_val = None;
    let mut stop = StopReason::Finished;
    events.on_start(pos.header.step, total_steps, batches_per_epoch);

    'epochs: while pos.header.epoch < config.train.epochs as u64 {
        let epoch = pos.header.epoch;
        let order = epoch_order(train_set.len(), seed, epoch, true);
        let batches: Vec<Vec<usize>> = order
            .chunks(batch_size)
            .skip(pos.header.batch_in_epoch as usize)
            .map(|c| c.to_vec())
            .collect();
        let mut loader =
            Prefetcher::new(train_set.clone(), batches, Some((seed, epoch)), eval_dims);
        let mut t_batch = Instant::now();
        while pos.header.batch_in_epoch < batches_per_epoch {
            let elapsed = start.elapsed().as_secs_f64();
            let reserve = step_time_s.unwrap_or(0.0)
                + val_time_s.unwrap_or_else(|| {
                    let n_val = val_set.as_ref().map_or(0, |v| v.len()) as f64;
                    step_time_s.unwrap_or(0.0) * n_val / batch_size as f64 / 2.0
                });
            let over_budget = budget_s.is_some_and(|b| elapsed + reserve > b);
            let stop_requested = options
                .stop_after_steps
                .is_some_and(|n| steps_this_run >= n);
            if over_budget || stop_requested {
                stop = StopReason::TimeBudget;
                break 'epochs;
            }
            let Some(host) = loader.next() else { break };
            let host = host?;
            let input = host.to_scene_batch(&device);
            model
                .check_batch(&input)
                .map_err(|source| TrainError::Batch {
                    first_sample: host.names[0].clone(),
                    source,
                })?;
            device.seed(step_seed(seed, pos.header.step));
            let (output, gru) = model.forward_with_stats(&input);
            let target = SscTarget::from_labels(&host.labels, host.label_dims, classes, &device)?;
            let occupancy = GridOccupancy::from_labels(
                &host.labels,
                host.label_dims,
                config.grid.eval_upsample,
            )?;
            let mut mask_stats = MaskStats::new();
            mask_stats.add_batch(&output.masks, &gru, Some(&occupancy));
            let mask_target = (loss_config.mask_loss && !output.mask_logits.is_empty())
                .then(|| MaskTarget::from_occupancy(&occupancy, &device));
            let frustum_target = match loss_config.frustum_size {
                Some(size) => host.frustum_target(size, classes, &device).transpose()?,
                None => None,
            };
            let losses = monomrn_loss(
                &output,
                &target,
                mask_target.as_ref(),
                frustum_target.as_ref(),
                &loss_config,
            )?;
            let depth = match (&input.depth_m, output.depth_predicted) {
                (Some(gt), true) => Some(crate::model::depth::depth_loss(
                    output.depth_m.clone(),
                    gt.clone(),
                )),
                _ => None,
            };
            let total = match &depth {
                Some(d) => losses.total.clone() + d.clone(),
                None => losses.total.clone(),
            };
            let scalar = |t: &Tensor<1>| t.clone().into_scalar::<f32>() as f64;
            let loss_value = scalar(&total);
            if !loss_value.is_finite() {
                return Err(TrainError::NonFiniteLoss {
                    step: pos.header.step + 1,
                    value: loss_value,
                });
            }
            let lr = schedule.lr_at(pos.header.step);
            let grads = GradientsParams::from_grads(total.backward(), &model);
            model = optim.step(lr, model, grads);

            pos.header.step += 1;
            pos.header.batch_in_epoch += 1;
            pos.header.epoch_loss_sum += loss_value;
            pos.header.epoch_loss_count += 1;
            steps_this_run += 1;
            let dt = t_batch.elapsed().as_secs_f64();
            t_batch = Instant::now();
            step_time_s = Some(step_time_s.map_or(dt, |s| 0.8 * s + 0.2 * dt));
            let report = StepReport {
                epoch,
                step: pos.header.step,
                batch_in_epoch: pos.header.batch_in_epoch - 1,
                batches_per_epoch,
                total_steps,
                lr,
                loss: loss_value,
                loss_mssc: scalar(&losses.mssc),
                loss_mask: losses.mask.as_ref().map(scalar),
                loss_scal: losses.scal.as_ref().map(scalar),
                loss_frustum: losses.frustum.as_ref().map(scalar),
                loss_depth: depth.as_ref().map(scalar),
                samples_per_s: host.len() as f64 / dt.max(1e-9),
                mask: mask_stats.report(),
            };
            let mut line = serde_json::to_value(&report).unwrap_or_default();
            line["type"] = json!("step");
            log.append(line)?;
            events.on_step(&report);
            let every = options.checkpoint_every_steps;
            if every > 0
                && pos.header.step % every == 0
                && pos.header.batch_in_epoch < batches_per_epoch
            {
                save(&latest_path, &model, &optim, &mut pos, start, events)?;
            }
        }
        drop(loader);
        // End of the epoch: validate, log, checkpoint.
        let (val, is_best, dt_val) = validate(
            &model,
            val_set.as_ref(),
            batch_size,
            &valid_device,
            &mut pos,
            events,
        )?;
        val_time_s = dt_val.or(val_time_s);
        report_epoch(&pos, val.clone(), is_best, true, &mut log, events)?;
        last_val = val.or(last_val);
        pos.header.epoch += 1;
        pos.header.batch_in_epoch = 0;
        pos.header.epoch_loss_sum = 0.0;
        pos.header.epoch_loss_count = 0;
        pos.header.finished = pos.header.epoch >= config.train.epochs as u64;
        if is_best {
            save(&best_path, &model, &optim, &mut pos, start, events)?;
        }
        save(&latest_path, &model, &optim, &mut pos, start, events)?;
        plot(run_dir, &log)?;
    }

    if stop == StopReason::TimeBudget && steps_this_run > 0 {
        // Score the model as it stands (the run may never reach another epoch end), then save the position.
        let (val, is_best, _) = validate(
            &model,
            val_set.as_ref(),
            batch_size,
            &valid_device,
            &mut pos,
            events,
        )?;
        if val.is_some() {
            report_epoch(&pos, val.clone(), is_best, false, &mut log, events)?;
            last_val = val;
        }
        if is_best {
            save(&best_path, &model, &optim, &mut pos, start, events)?;
        }
        save(&latest_path, &model, &optim, &mut pos, start, events)?;
        plot(run_dir, &log)?;
    }
    events.on_stop(stop, pos.header.step);
    Ok(TrainSummary {
        stop,
        step: pos.header.step,
        total_steps,
        last_val,
        best: pos.header.best,
        elapsed_s: pos.header.elapsed_s + start.elapsed().as_secs_f64(),
    })
}

/// Validation of the current model; updates the best score. Returns the scores, whether they are the best so
/// far, and the time taken.
/// Logs an epoch line (`complete`: the epoch ended; otherwise a run stopped mid-epoch was scored) and reports
/// it, so the metrics log and the events see the same numbers.
fn report_epoch(
    pos: &Position,
    val: Option<EvalScores>,
    is_best: bool,
    complete: bool,
    log: &mut MetricsLog,
    events: &mut dyn TrainEvents,
) -> Result<(), TrainError> {
    let report = EpochReport {
        epoch: pos.header.epoch,
        step: pos.header.step,
        train_loss: pos.header.epoch_loss_sum / pos.header.epoch_loss_count.max(1) as f64,
        val,
        is_best,
    };
    let mut line = serde_json::to_value(&report).unwrap_or_default();
    line["type"] = json!("epoch");
    line["complete"] = json!(complete);
    log.append(line)?;
    events.on_epoch(&report);
    Ok(())
}

fn validate(
    model: &MonoMrn,
    val_set: Option<&Arc<SscDataset>>,
    batch_size: usize,
    device: &Device,
    pos: &mut Position,
    events: &mut dyn TrainEvents,
) -> Result<(Option<EvalScores>, bool, Option<f64>), TrainError> {
    let Some(val_set) = val_set else {
        return Ok((None, false, None));
    };
    let t = Instant::now();
    let scores = evaluate(&model.valid(), val_set.clone(), batch_size, device, events)?;
    let miou = scores.r#final.ssc.miou;
    let is_best = pos.header.best.is_none_or(|(b, _)| miou > b);
    if is_best {
        pos.header.best = Some((miou, pos.header.step));
    }
    Ok((Some(scores), is_best, Some(t.elapsed().as_secs_f64())))
}

fn save(
    path: &Path,
    model: &MonoMrn,
    optim: &ModuleOptimizer,
    pos: &mut Position,
    start: Instant,
    events: &mut dyn TrainEvents,
) -> Result<(), TrainError> {
    let mut header = pos.header.clone();
    header.elapsed_s += start.elapsed().as_secs_f64();
    let model_bytes = model
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| record_error(path, "model", e))?;
    let optim_bytes = optim
        .into_bytes()
        .map_err(|e| record_error(path, "optimizer", e))?;
    Checkpoint {
        header,
        model: model_bytes.to_vec(),
        optimizer: optim_bytes.to_vec(),
    }
    .write(path)?;
    events.on_checkpoint(path);
    Ok(())
}

fn plot(run_dir: &Path, log: &MetricsLog) -> Result<(), TrainError> {
    let path = run_dir.join(PLOT_FILE);
    write_plot(&path, &log.losses, &log.val).map_err(|source| TrainError::Plot { path, source })
}

/// `config.toml` and `run.json` of a fresh run.
fn write_run_files(
    run_dir: &Path,
    config: &MonoMrnConfig,
    config_toml: &str,
    options: &TrainOptions,
) -> Result<(), TrainError> {
    let config_path = run_dir.join(RUN_CONFIG);
    std::fs::write(&config_path, config_toml).map_err(io_error(&config_path))?;
    let info = json!({
        "seed": config.train.seed,
        "git_revision": options.run_info.git_revision,
        "burn_version": BURN_VERSION,
        "monomrn_version": env!("CARGO_PKG_VERSION"),
        "data_root": options.data_root,
        "config": RUN_CONFIG,
    });
    let info_path = run_dir.join(RUN_INFO);
    let text = serde_json::to_string_pretty(&info).unwrap_or_default();
    std::fs::write(&info_path, text + "\n").map_err(io_error(&info_path))
}
