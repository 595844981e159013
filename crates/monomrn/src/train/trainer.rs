//! The training loop of [`train`] and the run directory it maintains.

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

use super::budget::TimeBudget;
use super::checkpoint::{Checkpoint, CheckpointHeader, load_model};
use super::evaluate::{evaluate, evaluate_depth};
use super::events::{EpochReport, EvalScores, StepReport, StopReason, TrainEvents};
use super::lock::RunLock;
use super::metrics_log::MetricsLog;
use super::run_files::{
    BEST_CHECKPOINT, LATEST_CHECKPOINT, METRICS_LOG, RUN_FILES, RunInfo, check_dataset,
    write_run_files,
};
use super::schedule::PolyLr;
use super::{TrainError, io_error};
use crate::config::{DepthSource, MonoMrnConfig, OptimizerKind};
use crate::data::{
    BadScene, BadScenes, HostBatch, Prefetcher, Split, SscDataset, add_skipped, epoch_order,
};
use crate::loss::{
    GridOccupancy, MaskTarget, SequenceLossConfig, SscTarget, monomrn_loss, predicted_depth_loss,
};
use crate::mask_report::MaskTally;
use crate::model::{ForwardOptions, MonoMrn};

/// What a run trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Objective {
    /// The scene model, by MonoMRN's losses (`monomrn train`); a depth stage in it is frozen.
    #[default]
    Scene,
    /// The depth stage alone (`depth.source = "stage"`), by the SILog loss against the samples' depth maps
    /// (`monomrn train-depth`); validated by its depth metrics, `best.ckpt` on the lowest RMS.
    Depth,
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
    /// Recompute the elementwise ops' outputs in the backward pass instead of keeping them
    /// ([`crate::compute::training_device`]): less memory, the same gradients, a little more time.
    pub recompute: bool,
    /// Caller-side facts saved in `run.json`.
    pub run_info: RunInfo,
    /// What to do with a scene whose files are incomplete or unreadable: refuse the run, or leave it out
    /// (recorded in `run.json` and the summary).
    pub bad_scenes: BadScenes,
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
    /// Scenes of the training and validation splits left out ([`BadScenes::Skip`]).
    pub skipped_scenes: Vec<BadScene>,
}

/// Every float parameter of `module` (a model, or a part of one such as its depth stage), flattened in module
/// order: what two runs are compared by (the record bytes also hold parameter ids, which differ between
/// processes).
pub fn parameter_values(module: &impl Module) -> Vec<f32> {
    struct Collect(Vec<f32>);
    impl burn::module::ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            let data = param.val().into_data().convert::<f32>();
            self.0.extend(data.iter::<f32>());
        }
    }
    let mut c = Collect(Vec::new());
    module.visit(&mut c);
    c.0
}

fn record_error(path: &Path, what: &'static str, e: impl std::fmt::Display) -> TrainError {
    super::CheckpointError::record(path, what, e).into()
}

fn build_optimizer(config: &MonoMrnConfig) -> ModuleOptimizer {
    let t = &config.train;
    match t.optimizer {
        // PyTorch's SGD: dampening 0 (Burn's default is 0.1, docs/design.md §2), L2 weight decay on the gradient.
        OptimizerKind::Sgd => SgdConfig::new()
            .with_momentum(Some(
                MomentumConfig::new()
                    .with_momentum(t.momentum())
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

/// How an epoch ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EpochEnd {
    /// Every batch ran; the epoch was validated and checkpointed.
    Complete,
    /// The [`TimeBudget`] ran out first.
    OutOfTime,
}

/// A training run: the model, its optimizer and position, the data, the metrics log and the budget.
/// [`train`] is `start` or `resume`, then [`Trainer::run_epoch`] until the run is done, then
/// [`Trainer::finish`].
pub struct Trainer<'a> {
    /// Held for the trainer's life: no other process writes into the run directory meanwhile.
    _lock: RunLock,
    config: &'a MonoMrnConfig,
    options: &'a TrainOptions,
    objective: Objective,
    train_set: Arc<SscDataset>,
    val_set: Option<Arc<SscDataset>>,
    batch_size: usize,
    batches_per_epoch: u64,
    device: Device,
    /// Always present; taken out only while the optimizer consumes it, so that it can update the weights in
    /// place.
    model: Option<MonoMrn>,
    optim: ModuleOptimizer,
    /// Where the run stands (what every checkpoint stores).
    header: CheckpointHeader,
    log: MetricsLog,
    schedule: PolyLr,
    loss_config: SequenceLossConfig,
    budget: TimeBudget,
    last_val: Option<EvalScores>,
    /// Set for a fresh start: what [`Trainer::abandon`] removes if the run fails before its first checkpoint.
    fresh: Option<FreshRun>,
    /// The scenes the datasets left out.
    skipped: Vec<BadScene>,
}

/// What a fresh start created in the run directory.
#[derive(Debug)]
struct FreshRun {
    /// The run directory itself did not exist before.
    created_dir: bool,
    /// The run files that were not there before the start (a file that was, such as a `config.toml` passed
    /// as `--config` from inside `--out`, is never removed).
    new_files: Vec<&'static str>,
}

/// What `start` and `resume` establish differently: the claim on the directory, the weights, the optimizer,
/// the position and the log.
struct RunState {
    fresh: Option<FreshRun>,
    lock: RunLock,
    model: MonoMrn,
    optim: ModuleOptimizer,
    header: CheckpointHeader,
    log: MetricsLog,
}

/// What `start` and `resume` set up alike before the run directory is touched: the budget (its clock starts
/// here), the data, the shape of the schedule and the training device.
struct RunData {
    budget: TimeBudget,
    train_set: Arc<SscDataset>,
    val_set: Option<Arc<SscDataset>>,
    batch_size: usize,
    batches_per_epoch: u64,
    total_steps: u64,
    device: Device,
    /// The scenes of both splits left out, each once.
    skipped: Vec<BadScene>,
}

impl RunData {
    /// Checks that `config` can train `objective`, then opens the training split and, unless
    /// `max_val_samples` is 0, the validation split (none when the dataset has no such folder or scenes).
    fn open(
        objective: Objective,
        config: &MonoMrnConfig,
        options: &TrainOptions,
    ) -> Result<Self, TrainError> {
        check_objective(objective, config)?;
        let budget = TimeBudget::new(options.max_minutes, options.stop_after_steps);
        let mut train_set =
            SscDataset::open_with(&options.data_root, config, Split::Train, options.bad_scenes)?;
        if let Some(n) = options.max_train_samples {
            train_set.truncate(n);
        }
        // The depth stage learns and is scored on depth alone.
        let depth_only = |set: SscDataset| match objective {
            Objective::Depth => set.without_labels(),
            Objective::Scene => set,
        };
        let train_set = depth_only(train_set);
        let val_set = match options.max_val_samples {
            Some(0) => None,
            _ => SscDataset::open_if_present(
                &options.data_root,
                config,
                Split::Val,
                options.bad_scenes,
            )?
            .map(|mut v| {
                if let Some(n) = options.max_val_samples {
                    v.truncate(n);
                }
                Arc::new(depth_only(v))
            }),
        };
        let mut skipped = train_set.skipped().to_vec();
        if let Some(v) = &val_set {
            add_skipped(&mut skipped, v.skipped());
        }
        let batch_size = config.train.batch_size.max(1);
        let batches_per_epoch = train_set.len().div_ceil(batch_size) as u64;
        Ok(Self {
            budget,
            train_set: Arc::new(train_set),
            val_set,
            batch_size,
            batches_per_epoch,
            total_steps: batches_per_epoch * config.train.epochs as u64,
            device: crate::compute::training_device(&options.device, options.recompute),
            skipped,
        })
    }
}

impl<'a> Trainer<'a> {
    /// A fresh run in `options.run_dir`, which must not hold one yet. The directory is created only once the
    /// data, the config and the pretrained weights have been read, so a bad input leaves nothing behind.
    ///
    /// # Errors
    /// [`TrainError::RunExists`], dataset, weights and I/O errors naming the file.
    pub fn start(config: &'a MonoMrnConfig, options: &'a TrainOptions) -> Result<Self, TrainError> {
        Self::start_for(Objective::Scene, config, options)
    }

    /// [`Self::start`] for `objective`. A scene run of a `depth.source = "stage"` config starts from the depth
    /// stage that `depth.stage` names.
    ///
    /// # Errors
    /// As [`Self::start`]; [`TrainError::DepthStage`].
    pub fn start_for(
        objective: Objective,
        config: &'a MonoMrnConfig,
        options: &'a TrainOptions,
    ) -> Result<Self, TrainError> {
        let data = RunData::open(objective, config, options)?;
        let latest_path = options.run_dir.join(LATEST_CHECKPOINT);
        if latest_path.exists() {
            return Err(TrainError::RunExists { path: latest_path });
        }
        let device = &data.device;
        // The weights are drawn on the CPU whatever the device, so that one seed gives one initial model on
        // every backend (a GPU's RNG draws other numbers); the device's own RNG, seeded too, drives dropout.
        // Its recompute setting is the training device's: a device on the same hardware counts as the same one
        // to `fork`, which would leave the weights with the other setting.
        let init_device = crate::compute::training_device(&Device::flex(), options.recompute);
        init_device.seed(config.train.seed);
        let mut model = MonoMrn::init(config, &init_device).fork(device);
        device.seed(config.train.seed);
        // A fresh run starts from the ImageNet encoder when the config names one (a resumed run has its
        // weights in the checkpoint).
        if let Some(report) = model.load_pretrained_encoder()? {
            tracing::info!(?report, "loaded the pretrained encoder");
        }
        if objective == Objective::Scene && config.depth.source == DepthSource::Stage {
            model.coarse.depth_stage = Some(super::depth_stage::load_stage(config, device)?);
        }
        let run_dir = &options.run_dir;
        let created_dir = !run_dir.exists();
        std::fs::create_dir_all(run_dir).map_err(io_error(run_dir))?;
        let lock = RunLock::acquire(run_dir)?;
        // Checked again under the lock: another start may have won the race for the directory.
        if latest_path.exists() {
            return Err(TrainError::RunExists { path: latest_path });
        }
        let new_files = RUN_FILES
            .into_iter()
            .filter(|name| !run_dir.join(name).exists())
            .collect();
        let config_toml = config.to_toml_string();
        write_run_files(run_dir, config, &config_toml, options, &data.skipped)?;
        let header = CheckpointHeader {
            config_toml,
            total_steps: data.total_steps,
            ..CheckpointHeader::default()
        };
        let state = RunState {
            fresh: Some(FreshRun {
                created_dir,
                new_files,
            }),
            lock,
            model,
            optim: build_optimizer(config),
            header,
            log: MetricsLog::open(run_dir.join(METRICS_LOG), None)?,
        };
        Ok(Self::new(objective, config, options, data, state))
    }

    /// Continues the run in `options.run_dir` from its `latest.ckpt`, with the same config and dataset.
    ///
    /// # Errors
    /// [`TrainError::NothingToResume`], [`TrainError::ConfigChanged`], checkpoint and I/O errors.
    pub fn resume(
        config: &'a MonoMrnConfig,
        options: &'a TrainOptions,
    ) -> Result<Self, TrainError> {
        Self::resume_for(Objective::Scene, config, options)
    }

    /// [`Self::resume`] for `objective`.
    ///
    /// # Errors
    /// As [`Self::resume`].
    pub fn resume_for(
        objective: Objective,
        config: &'a MonoMrnConfig,
        options: &'a TrainOptions,
    ) -> Result<Self, TrainError> {
        let data = RunData::open(objective, config, options)?;
        let run_dir = &options.run_dir;
        let latest_path = run_dir.join(LATEST_CHECKPOINT);
        if !run_dir.is_dir() {
            return Err(TrainError::NothingToResume { path: latest_path });
        }
        // Claimed first: a run still writing its first checkpoint is busy, not without one.
        let lock = RunLock::acquire(run_dir)?;
        if !latest_path.is_file() {
            return Err(TrainError::NothingToResume { path: latest_path });
        }
        lock.remove_stale_temporaries()?;
        check_dataset(run_dir, &options.data_root)?;
        let ckpt = Checkpoint::read(&latest_path)?;
        // Compared as configs, not as text: a checkpoint of an earlier version serialises fields that have
        // since gained defaults differently.
        let same_config =
            MonoMrnConfig::from_toml_str(&ckpt.header.config_toml).is_ok_and(|c| c == *config);
        if !same_config {
            return Err(TrainError::ConfigChanged {
                run_dir: run_dir.clone(),
                field: "config.toml",
            });
        }
        if ckpt.header.total_steps != data.total_steps {
            return Err(TrainError::ConfigChanged {
                run_dir: run_dir.clone(),
                field: "dataset size",
            });
        }
        let model = load_model(config, &ckpt, &latest_path, &data.device)?;
        let optim = build_optimizer(config)
            .from_bytes(Bytes::from_bytes_vec(ckpt.optimizer.clone()))
            .map_err(|e| record_error(&latest_path, "optimizer", e))?;
        let state = RunState {
            fresh: None,
            lock,
            model,
            optim,
            log: MetricsLog::open(run_dir.join(METRICS_LOG), Some(ckpt.header.step))?,
            header: ckpt.header,
        };
        Ok(Self::new(objective, config, options, data, state))
    }

    fn new(
        objective: Objective,
        config: &'a MonoMrnConfig,
        options: &'a TrainOptions,
        data: RunData,
        state: RunState,
    ) -> Self {
        Self {
            _lock: state.lock,
            config,
            options,
            objective,
            train_set: data.train_set,
            val_set: data.val_set,
            batch_size: data.batch_size,
            batches_per_epoch: data.batches_per_epoch,
            schedule: PolyLr::new(config.train.lr, config.train.poly_power, data.total_steps),
            loss_config: SequenceLossConfig::from_config(config),
            device: data.device,
            model: Some(match objective {
                Objective::Scene => state.model.freeze_depth_stage(),
                Objective::Depth => state.model,
            }),
            optim: state.optim,
            header: state.header,
            log: state.log,
            budget: data.budget,
            last_val: None,
            fresh: state.fresh,
            skipped: data.skipped,
        }
    }

    /// The model being trained.
    pub fn model(&self) -> &MonoMrn {
        self.model
            .as_ref()
            .expect("the model is back after every step")
    }

    /// Whether every epoch has run.
    pub fn done(&self) -> bool {
        self.header.epoch >= self.config.train.epochs as u64
    }

    /// The optimizer steps completed, every invocation together.
    pub fn step_count(&self) -> u64 {
        self.header.step
    }

    /// Runs the rest of the current epoch (a resumed run continues mid-epoch), then validates, logs and
    /// checkpoints it; or stops before a step when the budget is exhausted.
    ///
    /// # Errors
    /// Data, loss, checkpoint and I/O errors; [`TrainError::NonFiniteLoss`].
    pub fn run_epoch(&mut self, events: &mut dyn TrainEvents) -> Result<EpochEnd, TrainError> {
        let config = self.config;
        let seed = config.train.seed;
        let epoch = self.header.epoch;
        let order = epoch_order(self.train_set.len(), seed, epoch, true);
        let batches: Vec<Vec<usize>> = order
            .chunks(self.batch_size)
            .skip(self.header.batch_in_epoch as usize)
            .map(|c| c.to_vec())
            .collect();
        let eval_dims = config.grid.eval_dims();
        let mut loader = Prefetcher::new(
            self.train_set.clone(),
            batches,
            Some((seed, epoch)),
            eval_dims,
        );
        let val_batches =
            self.val_set.as_ref().map_or(0, |v| v.len()) as f64 / self.batch_size as f64;
        let mut t_batch = Instant::now();
        while self.header.batch_in_epoch < self.batches_per_epoch {
            if self.budget.exhausted(val_batches) {
                return Ok(EpochEnd::OutOfTime);
            }
            let Some(host) = loader.next() else { break };
            self.step(&host?, events)?;
            let dt = t_batch.elapsed().as_secs_f64();
            t_batch = Instant::now();
            self.budget.record_step(dt);
        }
        drop(loader);
        let (val, is_best) = self.validate(events)?;
        self.report_epoch(val.clone(), is_best, true, events)?;
        self.last_val = val.or(self.last_val.take());
        let h = &mut self.header;
        h.epoch += 1;
        h.batch_in_epoch = 0;
        h.epoch_loss_sum = 0.0;
        h.epoch_loss_count = 0;
        h.finished = h.epoch >= config.train.epochs as u64;
        self.checkpoint(is_best, events)?;
        Ok(EpochEnd::Complete)
    }

    /// One optimizer step on a batch; logs it, and writes `latest.ckpt` every
    /// `options.checkpoint_every_steps` steps.
    ///
    /// # Errors
    /// [`TrainError::Batch`], loss and I/O errors, [`TrainError::NonFiniteLoss`].
    pub fn step(
        &mut self,
        host: &HostBatch,
        events: &mut dyn TrainEvents,
    ) -> Result<(), TrainError> {
        let t_step = Instant::now();
        let input = host.to_scene_batch(&self.device);
        self.model()
            .check_batch(&input)
            .map_err(|source| TrainError::Batch {
                first_sample: host.names[0].clone(),
                source,
            })?;
        self.device
            .seed(step_seed(self.config.train.seed, self.header.step));
        let losses = match self.objective {
            Objective::Scene => self.scene_losses(host, &input)?,
            Objective::Depth => self.depth_losses(host, &input)?,
        };
        let total = losses.total;
        let loss_value = scalar(&total);
        if !loss_value.is_finite() {
            return Err(TrainError::NonFiniteLoss {
                step: self.header.step + 1,
                value: loss_value,
            });
        }
        let lr = self.schedule.lr_at(self.header.step);
        let grads = GradientsParams::from_grads(total.backward(), self.model());
        let model = self
            .model
            .take()
            .expect("the model is back after every step");
        self.model = Some(self.optim.step(lr, model, grads));

        let h = &mut self.header;
        h.step += 1;
        h.batch_in_epoch += 1;
        h.epoch_loss_sum += loss_value;
        h.epoch_loss_count += 1;
        let report = StepReport {
            epoch: h.epoch,
            step: h.step,
            batch_in_epoch: h.batch_in_epoch - 1,
            batches_per_epoch: self.batches_per_epoch,
            total_steps: h.total_steps,
            lr,
            loss: loss_value,
            loss_mssc: losses.mssc,
            loss_mask: losses.mask,
            loss_scal: losses.scal,
            loss_frustum: losses.frustum,
            loss_depth: losses.depth,
            samples_per_s: host.len() as f64 / t_step.elapsed().as_secs_f64().max(1e-9),
            mask: losses.mask_report,
        };
        let mut line = serde_json::to_value(&report).unwrap_or_default();
        line["type"] = json!("step");
        self.log.append(line)?;
        events.on_step(&report);
        let every = self.options.checkpoint_every_steps;
        let h = &self.header;
        if every > 0 && h.step.is_multiple_of(every) && h.batch_in_epoch < self.batches_per_epoch {
            self.save(LATEST_CHECKPOINT, events)?;
        }
        Ok(())
    }

    /// MonoMRN's losses of a batch (plus the depth head's SILog when it predicts the depth).
    fn scene_losses(
        &self,
        host: &HostBatch,
        input: &crate::model::SceneBatch,
    ) -> Result<StepLosses, TrainError> {
        let config = self.config;
        let classes = config.dataset.num_classes;
        let device = &self.device;
        // Logits at the model grid: the losses upsample them to the labels' grid themselves
        // (`ClassSums::of_upsampled`), without materialising evaluation-grid tensors.
        let output = self.model().forward(input, ForwardOptions::model_grid());
        let target = SscTarget::from_labels(&host.labels, host.label_dims, classes)?;
        let occupancy =
            GridOccupancy::from_labels(&host.labels, host.label_dims, config.grid.eval_upsample)?;
        let mut masks = MaskTally::new();
        masks.add_batch(&output.masks, &output.gru_steps, Some(&occupancy));
        let loss_config = &self.loss_config;
        let mask_target = (loss_config.mask_loss && !output.mask_logits.is_empty())
            .then(|| MaskTarget::from_occupancy(&occupancy, device));
        let frustum_target = match loss_config.frustum_size {
            Some(size) => host.frustum_target(size, classes, device).transpose()?,
            None => None,
        };
        let losses = monomrn_loss(
            &output,
            &target,
            mask_target.as_ref(),
            frustum_target.as_ref(),
            loss_config,
        )?;
        // The depth head trains with the scene model; a depth stage is frozen and has no loss here.
        let depth = predicted_depth_loss(&output, input.depth_m.as_ref());
        let total = match &depth {
            Some(d) => losses.total.clone() + d.clone(),
            None => losses.total.clone(),
        };
        Ok(StepLosses {
            total,
            mssc: Some(scalar(&losses.mssc)),
            mask: losses.mask.as_ref().map(scalar),
            scal: losses.scal.as_ref().map(scalar),
            frustum: losses.frustum.as_ref().map(scalar),
            depth: depth.as_ref().map(scalar),
            mask_report: masks.report(),
        })
    }

    /// The depth stage's SILog loss against the batch's depth maps.
    fn depth_losses(
        &self,
        host: &HostBatch,
        input: &crate::model::SceneBatch,
    ) -> Result<StepLosses, TrainError> {
        let gt = input
            .depth_m
            .clone()
            .ok_or_else(|| TrainError::DepthStage {
                path: self.options.data_root.clone(),
                reason: format!(
                    "the batch of {} has no depth map to train the depth stage on",
                    host.names[0]
                ),
            })?;
        let pred = self
            .model()
            .predict_depth(input)
            .expect("checked: the config has a depth stage");
        let total = crate::loss::depth_loss(pred, gt);
        Ok(StepLosses {
            depth: Some(scalar(&total)),
            total,
            mssc: None,
            mask: None,
            scal: None,
            frustum: None,
            mask_report: MaskTally::new().report(),
        })
    }

    /// Ends the run: a run stopped by its budget is scored as it stands and checkpointed (it may never reach
    /// another epoch end), then the summary.
    ///
    /// # Errors
    /// Evaluation, checkpoint and I/O errors.
    pub fn finish(
        &mut self,
        stop: StopReason,
        events: &mut dyn TrainEvents,
    ) -> Result<TrainSummary, TrainError> {
        if stop == StopReason::TimeBudget && self.budget.steps() > 0 {
            let (val, is_best) = self.validate(events)?;
            // A depth run's validation is its `depth_val`, set by `validate`.
            if val.is_some() || self.objective == Objective::Depth {
                self.report_epoch(val.clone(), is_best, false, events)?;
                self.last_val = val;
            }
            self.checkpoint(is_best, events)?;
        }
        events.on_stop(stop, self.header.step);
        Ok(TrainSummary {
            stop,
            step: self.header.step,
            total_steps: self.header.total_steps,
            last_val: self.last_val.clone(),
            best: self.header.best,
            elapsed_s: self.header.elapsed_s + self.budget.elapsed_s(),
            skipped_scenes: self.skipped.clone(),
        })
    }

    /// After a failure: a fresh run that never wrote a checkpoint cannot be resumed, so the files its start
    /// created are removed (not one that was there before), and the run directory too when the start created
    /// it (and nothing else is in it).
    /// A run with a checkpoint is left as it is, for `--resume`.
    pub fn abandon(mut self) {
        let Some(fresh) = self.fresh.take() else {
            return;
        };
        let run_dir = self.options.run_dir.clone();
        if run_dir.join(LATEST_CHECKPOINT).exists() {
            return;
        }
        for name in &fresh.new_files {
            let _ = std::fs::remove_file(run_dir.join(name));
        }
        drop(self); // releases the claim on the directory
        if fresh.created_dir {
            let _ = std::fs::remove_dir(&run_dir);
        }
    }

    /// Validation of the current model; updates the best score. Returns the scores and whether they are the
    /// best so far.
    fn validate(
        &mut self,
        events: &mut dyn TrainEvents,
    ) -> Result<(Option<EvalScores>, bool), TrainError> {
        let Some(val_set) = &self.val_set else {
            return Ok((None, false));
        };
        let t = Instant::now();
        let valid = self.model().valid();
        if self.objective == Objective::Depth {
            let depth = evaluate_depth(
                &valid,
                val_set.clone(),
                self.batch_size,
                &self.options.device,
                events,
            )?;
            self.budget.record_validation(t.elapsed().as_secs_f64());
            let Some(depth) = depth else {
                return Ok((None, false));
            };
            let is_best = self.header.best.is_none_or(|(b, _)| depth.rmse < b);
            if is_best {
                self.header.best = Some((depth.rmse, self.header.step));
            }
            self.header.depth_val = Some(depth);
            return Ok((None, is_best));
        }
        let scores = evaluate(
            &valid,
            val_set.clone(),
            self.batch_size,
            &self.options.device,
            events,
        )?;
        self.budget.record_validation(t.elapsed().as_secs_f64());
        let miou = scores.r#final.ssc.miou;
        let is_best = self.header.best.is_none_or(|(b, _)| miou > b);
        if is_best {
            self.header.best = Some((miou, self.header.step));
        }
        Ok((Some(scores), is_best))
    }

    /// `best.ckpt` when the scores are the best so far, then `latest.ckpt`, then the plot.
    fn checkpoint(
        &mut self,
        is_best: bool,
        events: &mut dyn TrainEvents,
    ) -> Result<(), TrainError> {
        if is_best {
            self.save(BEST_CHECKPOINT, events)?;
        }
        self.save(LATEST_CHECKPOINT, events)?;
        self.log.plot(&self.options.run_dir)
    }

    /// Logs an epoch line (`complete`: the epoch ended; otherwise a run stopped mid-epoch was scored) and
    /// reports it, so the metrics log and the events see the same numbers.
    fn report_epoch(
        &mut self,
        val: Option<EvalScores>,
        is_best: bool,
        complete: bool,
        events: &mut dyn TrainEvents,
    ) -> Result<(), TrainError> {
        let h = &self.header;
        let report = EpochReport {
            epoch: h.epoch,
            step: h.step,
            train_loss: h.epoch_loss_sum / h.epoch_loss_count.max(1) as f64,
            val,
            depth_val: (self.objective == Objective::Depth)
                .then_some(h.depth_val)
                .flatten(),
            is_best,
        };
        let mut line = serde_json::to_value(&report).unwrap_or_default();
        line["type"] = json!("epoch");
        line["complete"] = json!(complete);
        self.log.append(line)?;
        events.on_epoch(&report);
        Ok(())
    }

    /// Writes the model, the optimizer and the position to `run_dir/name`, atomically.
    fn save(&self, name: &str, events: &mut dyn TrainEvents) -> Result<(), TrainError> {
        // Burn keeps a BatchNorm statistic's latest update aside until something synchronises it, and a record
        // reads the synchronised value: without this, a checkpoint between validations would hold the
        // statistics of the step before the one it names. `valid()` synchronises them (the shared state, so
        // the model being trained sees the same values it would have read anyway).
        drop(self.model().valid());
        let path = self.options.run_dir.join(name);
        let mut header = self.header.clone();
        header.elapsed_s += self.budget.elapsed_s();
        let model_bytes = self
            .model()
            .clone()
            .into_record()
            .into_bytes()
            .map_err(|e| record_error(&path, "model", e))?;
        let optim_bytes = self
            .optim
            .into_bytes()
            .map_err(|e| record_error(&path, "optimizer", e))?;
        Checkpoint {
            header,
            model: model_bytes.to_vec(),
            optimizer: optim_bytes.to_vec(),
        }
        .write(&path)?;
        events.on_checkpoint(&path);
        Ok(())
    }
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
    train_for(Objective::Scene, config, options, events)
}

/// [`train`] for `objective`: `Objective::Depth` trains the depth stage of a `depth.source = "stage"` config
/// (`monomrn train-depth`); a scene run of such a config reads that stage's checkpoint (`depth.stage`), takes
/// its validation RMS as `depth.rms_error_m` (stored in the run's config) and trains on its frozen predictions.
///
/// # Errors
/// As [`train`]; [`TrainError::DepthStage`].
pub fn train_for(
    objective: Objective,
    config: &MonoMrnConfig,
    options: &TrainOptions,
    events: &mut dyn TrainEvents,
) -> Result<TrainSummary, TrainError> {
    let resolved;
    let config = if objective == Objective::Scene {
        resolved = resolve_depth_stage(config)?;
        &resolved
    } else {
        config
    };
    let mut trainer = if options.resume {
        Trainer::resume_for(objective, config, options)?
    } else {
        Trainer::start_for(objective, config, options)?
    };
    if !trainer.skipped.is_empty() {
        events.on_skipped(&trainer.skipped);
    }
    events.on_start(
        trainer.step_count(),
        trainer.header.total_steps,
        trainer.batches_per_epoch,
    );
    let mut stop = StopReason::Finished;
    let mut run = || {
        while !trainer.done() {
            if trainer.run_epoch(events)? == EpochEnd::OutOfTime {
                stop = StopReason::TimeBudget;
                break;
            }
        }
        trainer.finish(stop, events)
    };
    let outcome = run();
    if outcome.is_err() {
        trainer.abandon();
    }
    outcome
}

/// The config a scene model trains and is scored with: `config` itself, or for `depth.source = "stage"` with
/// `depth.rms_error_m` set to the validation RMS of the `depth.stage` checkpoint.
///
/// # Errors
/// [`TrainError::DepthStage`] and checkpoint errors naming the stage's file.
pub fn resolve_depth_stage(config: &MonoMrnConfig) -> Result<MonoMrnConfig, TrainError> {
    if config.depth.source == DepthSource::Stage {
        super::depth_stage::with_stage_rms(config)
    } else {
        Ok(config.clone())
    }
}

/// What one step's objective computed: the loss to minimise and its parts for the report.
struct StepLosses {
    total: Tensor<1>,
    mssc: Option<f64>,
    mask: Option<f64>,
    scal: Option<f64>,
    frustum: Option<f64>,
    depth: Option<f64>,
    mask_report: crate::mask_report::MaskReport,
}

fn scalar(t: &Tensor<1>) -> f64 {
    t.clone().into_scalar::<f32>() as f64
}

/// A depth run needs a depth stage to train.
fn check_objective(objective: Objective, config: &MonoMrnConfig) -> Result<(), TrainError> {
    if objective == Objective::Depth && config.depth.source != DepthSource::Stage {
        return Err(TrainError::Config(crate::config::ConfigError::Conflict {
            field: "depth.source",
            other: "train-depth",
            reason: "only a \"stage\" depth source has a depth network to train on its own",
        }));
    }
    Ok(())
}
