//! The paper's ablation study (MonoMRN arXiv:2507.17661, Tables 3-5 and supplementary Table 6) as data: each
//! row of those tables is a [`Variant`], the base config with a few `KEY=VALUE` overrides, trained and scored
//! with the same budget. [`run_variant`] trains one (or picks up where a killed run stopped) and scores its
//! final weights; [`markdown_tables`] lays the results out as the paper's tables.
//!
//! Choices where the paper is silent:
//! - Table 3's "+ MS-GRU" row (the MRN before the distance attention and mask updating exist) uses the sight
//!   projection, MonoScene's FLoSP, for the MRN input, with the mask fixed at `m0`.
//! - Without the mask updating module there is nothing for the mask loss to supervise, so that row turns the
//!   mask loss off too (the config refuses the combination otherwise).
//! - Supplementary Table 6 prints its row labels swapped against its own text ("with" scores below "without"
//!   yet the text says each part helps); here each row says which part is removed.
//! - Every variant is scored on its final weights, not on the best validation checkpoint: NYU's validation
//!   split is its test split (as in MonoScene), so picking the best epoch on it would select on the test set.
//!
//! Protocol. Every result records the split that scored it and the split on which the base config's choices
//! were selected ([`Setup::scored_on`], [`Setup::selected_on`]). Both datasets validate on their test scenes
//! (NYU `NYUtest`; KITTI sequence 08), so choices are selected on [`StudySplit::Holdout`], the training scenes
//! that the study's runs do not train on, and the test split scores the chosen model once.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::MonoMrnConfig;
use crate::data::{BadScene, BadScenes, DataError, Split, SscDataset, add_skipped};
use crate::mask_report::MaskReport;
use crate::model::cost::{model_cost, trainable_params};
use crate::train::{
    Checkpoint, InitialMask, LATEST_CHECKPOINT, NoEvents, RunInfo, TrainError, TrainEvents,
    TrainOptions, evaluate, evaluate_with, load_model, resolve_depth_stage, train,
};

/// One trained configuration of the study.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Variant {
    /// Short name, also the run directory's name.
    pub id: &'static str,
    /// What differs from the full model, in words.
    pub summary: &'static str,
    /// Config overrides ([`MonoMrnConfig::with_override`]) on top of the base config.
    pub overrides: &'static [&'static str],
}

/// The full model: the base config as it is.
pub const FULL: &str = "full";
/// The paper's every printed choice on the base config's sizes.
pub const PAPER_AS_PRINTED: &str = "paper-as-printed";

/// Every variant the tables need, each trained once (several tables share `full` and `no-mask-update`).
pub const VARIANTS: &[Variant] = &[
    Variant {
        id: FULL,
        summary: "full model (the base config)",
        overrides: &[],
    },
    Variant {
        id: "coarse-only",
        summary: "no MRN: the coarse MSSC stage alone",
        overrides: &[
            "mrn.iterations=0",
            "mrn.conv=",
            "mrn.grow=",
            "projection.dap_front=",
            "mask.init_probability=",
            "mask.top_k=",
            "mask.detach_input=",
            "train.gamma_mask=",
            "train.mask_loss_steps=",
        ],
    },
    Variant {
        id: PAPER_AS_PRINTED,
        summary: "every choice as the paper prints it (configs/nyu-paper.toml's model on the base's sizes)",
        overrides: &[
            "mrn.head=shared",
            "mrn.coarse_gradient=flows",
            "train.sequence_weighting=as-printed",
            "train.mask_loss_steps=as-printed",
            "train.scal_outputs=final",
            "projection.dap_front=as-printed",
            "mask.detach_input=false",
            "depth.carve_margin_m=",
        ],
    },
    Variant {
        id: "sight-fixed-mask",
        summary: "MS-GRU on the sight projection, mask fixed at m0",
        overrides: &[
            "projection.mrn=sight",
            "projection.dap_front=",
            "mask.update=false",
            "mask.top_k=",
            "mask.loss=false",
            "mask.detach_input=",
            "train.gamma_mask=",
            "train.mask_loss_steps=",
        ],
    },
    Variant {
        id: "no-mask-update",
        summary: "no mask updating module (mask fixed at m0, so no mask loss)",
        overrides: &[
            "mask.update=false",
            "mask.top_k=",
            "mask.loss=false",
            "mask.detach_input=",
            "train.gamma_mask=",
            "train.mask_loss_steps=",
        ],
    },
    Variant {
        id: "surface",
        summary: "surface projection for the MRN input",
        overrides: &["projection.mrn=surface", "projection.dap_front="],
    },
    Variant {
        id: "sight",
        summary: "sight projection for the MRN input",
        overrides: &["projection.mrn=sight", "projection.dap_front="],
    },
    Variant {
        id: "standard-gru",
        summary: "the standard conv-GRU: dense and unmasked, so no mask to update or supervise",
        overrides: &[
            "mrn.gru=standard",
            "mrn.conv=",
            "mrn.grow=",
            "mask.update=false",
            "mask.top_k=",
            "mask.loss=false",
            "mask.detach_input=",
            "train.gamma_mask=",
            "train.mask_loss_steps=",
        ],
    },
    Variant {
        id: "dense-gru",
        summary: "Eqs. 1-4 with dense convolutions at every voxel, the inputs still masked",
        overrides: &["mrn.gru=dense", "mrn.conv=", "mrn.grow="],
    },
    Variant {
        id: "submanifold",
        summary: "submanifold convolutions only (the active set never grows)",
        overrides: &["mrn.conv=submanifold-only", "mrn.grow="],
    },
    Variant {
        id: "untied",
        summary: "one GRU per iteration",
        overrides: &["mrn.weights=untied"],
    },
    Variant {
        id: "iterations-1",
        summary: "1 iteration",
        overrides: &["mrn.iterations=1"],
    },
    Variant {
        id: "iterations-3",
        summary: "3 iterations",
        overrides: &["mrn.iterations=3"],
    },
    Variant {
        id: "iterations-4",
        summary: "4 iterations",
        overrides: &["mrn.iterations=4"],
    },
    Variant {
        id: "no-mask-init",
        summary: "no mask initialisation (m0 from the mask updater)",
        overrides: &["mask.init=false", "mask.init_probability="],
    },
    Variant {
        id: "no-mask-loss",
        summary: "no mask loss",
        overrides: &[
            "mask.loss=false",
            "mask.detach_input=",
            "train.gamma_mask=",
            "train.mask_loss_steps=",
        ],
    },
    Variant {
        id: "grow-keep",
        summary: "voxels newly reached in D(A) \\ A keep h_{t-1} instead of taking h'",
        overrides: &["mrn.grow=keep"],
    },
    Variant {
        id: "mask-input-attached",
        summary: "the mask updater reads y_t with its gradient (the mask loss also trains the MSSC head)",
        overrides: &["mask.detach_input=false"],
    },
    Variant {
        id: "dap-as-printed",
        summary: "Eq. 6 read literally: w_d = 0.5 for every voxel in front of the surface",
        overrides: &["projection.dap_front=as-printed"],
    },
    Variant {
        id: "scal-final-only",
        summary: "L_scal on the final prediction only (MonoScene's placement)",
        overrides: &["train.scal_outputs=final"],
    },
    Variant {
        id: "mrn-own-head",
        summary: "y_1..y_N through an MSSC head of the MRN's own instead of the coarse stage's plus a correction \
                  (no shared head reads h_t, so the MRN's losses stop at h0 as with mrn-only)",
        overrides: &["mrn.head=own", "mrn.coarse_gradient=stopped"],
    },
    Variant {
        id: "shared-head",
        summary: "y_1..y_N through the coarse stage's head alone, without the MRN's correction head",
        overrides: &["mrn.head=shared"],
    },
    Variant {
        id: "coarse-gradient-stopped",
        summary: "the MRN's losses also train the shared head (h0, the image features and the depth still enter the MRN detached)",
        overrides: &["mrn.coarse_gradient=stopped"],
    },
    Variant {
        id: "shared-head-flows",
        summary: "the defaults before the correction head: y_1..y_N through the shared head, and the MRN's losses train it and the coarse stage",
        overrides: &["mrn.head=shared", "mrn.coarse_gradient=flows"],
    },
    Variant {
        id: "init-prior-corrected",
        summary: "m0 thresholds the softmax of y0 with the CE class weights divided out",
        overrides: &["mask.init_probability=prior-corrected"],
    },
];

/// One of the paper's ablation tables: labelled rows, each naming a variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AblationTable {
    /// The paper's table.
    pub title: &'static str,
    /// `(row label, variant id)`, in the paper's order; groups of rows are separated by a `""` label.
    pub rows: &'static [(&'static str, &'static str)],
}

/// The paper's four ablation tables.
pub const TABLES: &[AblationTable] = &[
    AblationTable {
        title: "Table 3: core components",
        rows: &[
            ("Baseline (coarse MSSC)", "coarse-only"),
            ("+ MS-GRU", "sight-fixed-mask"),
            ("+ Distance Attention Projection", "no-mask-update"),
            ("+ Mask Updating", FULL),
            ("", ""),
            ("The paper as printed", PAPER_AS_PRINTED),
        ],
    },
    AblationTable {
        title: "Table 4: projection of the MRN input",
        rows: &[
            ("Surface Projection", "surface"),
            ("Sight Projection", "sight"),
            ("Distance Attention Projection", FULL),
        ],
    },
    AblationTable {
        title: "Table 5: design choices of the MS-GRU",
        rows: &[
            ("GRU (standard: dense, unmasked)", "standard-gru"),
            ("Dense GRU, masked inputs", "dense-gru"),
            ("MS-GRU", FULL),
            ("", ""),
            ("Submanifold Conv", "submanifold"),
            ("Sparse Conv (mixed)", FULL),
            ("", ""),
            ("Untied Weights", "untied"),
            ("Tied Weights", FULL),
            ("", ""),
            ("1x Iteration", "iterations-1"),
            ("2x Iteration", FULL),
            ("3x Iteration", "iterations-3"),
            ("4x Iteration", "iterations-4"),
        ],
    },
    AblationTable {
        title: "Table 6 (supplementary): mask updating",
        rows: &[
            ("Without Mask Updating Module", "no-mask-update"),
            ("Without Mask Initialization", "no-mask-init"),
            ("Without Mask Loss", "no-mask-loss"),
            ("Full model", FULL),
        ],
    },
    AblationTable {
        title: "Choices where the paper is silent",
        rows: &[
            ("L_scal on y_N only", "scal-final-only"),
            (
                "m0 with the class weights divided out",
                "init-prior-corrected",
            ),
            ("Updater input with gradient", "mask-input-attached"),
            ("D(A) \\ A keeps h_{t-1}", "grow-keep"),
            ("Eq. 6 front weight as printed", "dap-as-printed"),
            ("The MRN's own MSSC head", "mrn-own-head"),
            ("Shared head, no correction", "shared-head"),
            (
                "MRN losses also train the shared head",
                "coarse-gradient-stopped",
            ),
            (
                "Shared head, MRN losses train everything",
                "shared-head-flows",
            ),
            ("Full model", FULL),
        ],
    },
];

/// The variant called `id`.
pub fn variant(id: &str) -> Option<&'static Variant> {
    VARIANTS.iter().find(|v| v.id == id)
}

/// Errors of the ablation study.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AblationError {
    /// A variant's overrides do not make a valid config.
    #[error("variant {id}")]
    Config {
        /// The variant.
        id: &'static str,
        /// What is wrong.
        #[source]
        source: crate::config::ConfigError,
    },
    /// Training or scoring a variant failed.
    #[error("variant {id}")]
    Train {
        /// The variant.
        id: &'static str,
        /// What failed.
        #[source]
        source: TrainError,
    },
    /// The GRU's rulebook MACs could not be counted.
    #[error("variant {id}: counting MACs")]
    Stats {
        /// The variant.
        id: &'static str,
        /// What failed.
        #[source]
        source: ssc_sparse::SparseError,
    },
    /// The dataset cannot be opened for the study (a bad scene, no training split).
    #[error(transparent)]
    Data(#[from] DataError),
    /// The held-out split is empty: every training scene is trained on.
    #[error(
        "the holdout split is empty: the runs train on the first {trained_on} training scenes and none is left \
         (give --max-train-samples below the training split's size)"
    )]
    NoHoldout {
        /// Training scenes the runs use.
        trained_on: usize,
    },
    /// A result file could not be written.
    #[error("writing {path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}

/// The config of `variant`: `base` with the variant's overrides, validated.
///
/// # Errors
/// [`AblationError::Config`] naming the variant.
pub fn variant_config(
    base: &MonoMrnConfig,
    variant: &Variant,
) -> Result<MonoMrnConfig, AblationError> {
    let config_error = |source| AblationError::Config {
        id: variant.id,
        source,
    };
    let config = base
        .with_overrides(variant.overrides)
        .map_err(config_error)?;
    config.validate().map_err(config_error)?;
    Ok(config)
}

/// The split a study scores on, or selected its choices on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StudySplit {
    /// The training scenes after the first `max_train_samples`, on which no variant trains: the only split
    /// that shares no scene with the test split.
    Holdout,
    /// [`Split::Val`] (NYU: the test scenes, as in MonoScene; KITTI: sequence 08, also the test sequence).
    Val,
    /// [`Split::Test`].
    Test,
}

impl StudySplit {
    /// Its name in results and tables.
    pub fn name(self) -> &'static str {
        match self {
            Self::Holdout => "holdout",
            Self::Val => "val",
            Self::Test => "test",
        }
    }

    /// Whether it holds test scenes (NYU and KITTI validate on their test scenes).
    pub fn has_test_scenes(self) -> bool {
        self != Self::Holdout
    }
}

/// Whether scores on `scored_on` flatter choices made on `selected_on`: the two splits share scenes.
pub fn selection_flatters(selected_on: StudySplit, scored_on: StudySplit) -> bool {
    selected_on == scored_on || (selected_on.has_test_scenes() && scored_on.has_test_scenes())
}

/// How [`run_variant`] trains and scores.
#[derive(Debug, Clone)]
pub struct AblationOptions {
    /// Dataset root.
    pub data_root: PathBuf,
    /// Study directory: one run directory per variant, named by its id.
    pub out_dir: PathBuf,
    /// Use only the first N training scenes.
    pub max_train_samples: Option<usize>,
    /// Validate after each epoch on the first N validation scenes (`Some(0)`: no validation).
    pub max_val_samples: Option<usize>,
    /// Split the final weights are scored on.
    pub scored_on: StudySplit,
    /// Split the base config's choices were selected on (recorded with every result).
    pub selected_on: StudySplit,
    /// Score only its first N scenes.
    pub max_eval_samples: Option<usize>,
    /// Compute device (without autodiff).
    pub device: Device,
    /// Train with [`TrainOptions::recompute`].
    pub recompute: bool,
    /// Caller-side facts for each run's `run.json`.
    pub run_info: RunInfo,
    /// What to do with a scene whose files are incomplete or unreadable (left out: recorded with every result).
    pub bad_scenes: BadScenes,
}

/// Headline scores of one output.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    /// Scene completion IoU.
    pub sc_iou: f64,
    /// Semantic scene completion mIoU.
    pub ssc_miou: f64,
}

/// What a result depends on besides the config: a result is reused only for the same config and setup.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Setup {
    /// Dataset root (canonical when it exists).
    pub data_root: PathBuf,
    /// Training scenes used (`None`: all).
    pub max_train_samples: Option<usize>,
    /// Split scored.
    #[serde(alias = "split")]
    pub scored_on: String,
    /// Split on which the base config's choices were selected (`"unrecorded"` in results of earlier
    /// versions).
    #[serde(default = "unrecorded")]
    pub selected_on: String,
    /// Scenes scored (`None`: all).
    pub max_eval_samples: Option<usize>,
    /// [`crate::data::dataset_digest`] of the dataset (empty in results of earlier versions).
    #[serde(default)]
    pub dataset_digest: String,
}

impl Setup {
    fn of(options: &AblationOptions) -> Self {
        Self {
            data_root: std::fs::canonicalize(&options.data_root)
                .unwrap_or_else(|_| options.data_root.clone()),
            max_train_samples: options.max_train_samples,
            scored_on: options.scored_on.name().to_string(),
            selected_on: options.selected_on.name().to_string(),
            max_eval_samples: options.max_eval_samples,
            dataset_digest: crate::data::dataset_digest(&options.data_root).unwrap_or_default(),
        }
    }
}

fn unrecorded() -> String {
    "unrecorded".to_string()
}

/// What one variant gave.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VariantResult {
    /// The variant's id.
    pub id: String,
    /// Its overrides.
    pub overrides: Vec<String>,
    /// The resolved config.
    pub config_toml: String,
    /// Data and scoring of the run.
    pub setup: Setup,
    /// Optimizer steps trained.
    pub steps: u64,
    /// Wall time of training, every invocation together (validation and checkpoints included).
    pub train_seconds: f64,
    /// Trainable parameters of the whole model.
    pub params: usize,
    /// Trainable parameters of the GRU cells.
    pub gru_params: usize,
    /// MACs the GRU ran over all iterations, per scored scene, on the masks it predicted (dense: the whole
    /// grid; masked-sparse: the rulebooks of each step's mask).
    pub gru_macs: u64,
    /// The masks' coverage and quality, and each step's cost, over the scored scenes.
    #[serde(default)]
    pub mask: MaskReport,
    /// Scenes scored.
    pub samples: usize,
    /// Scores of the coarse output `y0`.
    pub coarse: Scores,
    /// Scores of the final output `yN`.
    pub r#final: Scores,
    /// Scores of `yN` with the MRN started from the ground-truth occupancy (variants that run the MRN).
    #[serde(default)]
    pub oracle: Option<Scores>,
    /// Scenes per second of the scoring forward passes.
    pub fps: f64,
    /// The predicted depth against the split's depth maps, for a model that predicts its depth.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<ssc_core::depth_metrics::DepthMetrics>,
    /// Scenes left out of training or scoring ([`BadScenes::Skip`]): what the scores were not computed on.
    #[serde(default)]
    pub skipped_scenes: Vec<BadScene>,
}

/// The result file in each variant's run directory.
pub const RESULT_FILE: &str = "ablation-result.json";

/// The result `out_dir/<id>` already holds for this variant, config and setup, if any (so that studies split
/// over several processes with `--only` fill one set of tables).
///
/// # Errors
/// [`AblationError::Config`] when the variant's config is invalid.
pub fn finished_result(
    base: &MonoMrnConfig,
    variant: &Variant,
    options: &AblationOptions,
) -> Result<Option<VariantResult>, AblationError> {
    let config_toml = variant_config(base, variant)?.to_toml_string();
    Ok(stored_result(
        &options.out_dir.join(variant.id),
        &config_toml,
        &Setup::of(options),
    ))
}

/// The result in `run_dir` if it was made with this config and setup.
fn stored_result(run_dir: &Path, config_toml: &str, setup: &Setup) -> Option<VariantResult> {
    std::fs::read(run_dir.join(RESULT_FILE))
        .ok()
        .and_then(|b| serde_json::from_slice::<VariantResult>(&b).ok())
        .filter(|r| r.config_toml == config_toml && &r.setup == setup)
}

/// Trains `variant` (from `base`) into `out_dir/<id>` and scores its final weights on the split. A
/// [`finished_result`] is returned as it is (`reused = true`); a run killed mid-way resumes from its
/// `latest.ckpt`, so rerunning the study after a kill loses only the unfinished steps.
///
/// # Errors
/// [`AblationError`] naming the variant.
pub fn run_variant(
    base: &MonoMrnConfig,
    variant: &'static Variant,
    options: &AblationOptions,
    events: &mut dyn TrainEvents,
) -> Result<(VariantResult, bool), AblationError> {
    let config = variant_config(base, variant)?;
    let config_toml = config.to_toml_string();
    let setup = Setup::of(options);
    let run_dir = options.out_dir.join(variant.id);
    if let Some(done) = stored_result(&run_dir, &config_toml, &setup) {
        return Ok((done, true));
    }
    let train_error = |source| AblationError::Train {
        id: variant.id,
        source,
    };
    // A depth stage's measured RMS is the δ the variant trains and is scored with.
    let config = resolve_depth_stage(&config).map_err(train_error)?;
    let train_options = TrainOptions {
        data_root: options.data_root.clone(),
        run_dir: run_dir.clone(),
        resume: run_dir.join(LATEST_CHECKPOINT).is_file(),
        max_minutes: None,
        checkpoint_every_steps: 20,
        max_train_samples: options.max_train_samples,
        max_val_samples: options.max_val_samples,
        stop_after_steps: None,
        device: options.device.clone(),
        recompute: options.recompute,
        run_info: options.run_info.clone(),
        bad_scenes: options.bad_scenes,
    };
    let summary = train(&config, &train_options, events).map_err(train_error)?;

    let latest = run_dir.join(LATEST_CHECKPOINT);
    let checkpoint = Checkpoint::read(&latest).map_err(|e| train_error(e.into()))?;
    let model = load_model(&config, &checkpoint, &latest, &options.device)
        .map_err(|e| train_error(e.into()))?;
    let mut dataset = scoring_dataset(&config, options).map_err(train_error)?;
    if dataset.is_empty() {
        return Err(AblationError::NoHoldout {
            trained_on: options.max_train_samples.unwrap_or(0),
        });
    }
    if let Some(n) = options.max_eval_samples {
        dataset.truncate(n.max(1));
    }
    let mut skipped_scenes = summary.skipped_scenes.clone();
    add_skipped(&mut skipped_scenes, dataset.skipped());
    let dataset = Arc::new(dataset);
    let scores = evaluate(
        &model,
        dataset.clone(),
        config.train.batch_size,
        &options.device,
        &mut NoEvents,
    )
    .map_err(train_error)?;
    let oracle = if config.mrn.iterations > 0 {
        let s = evaluate_with(
            &model,
            dataset,
            config.train.batch_size,
            &options.device,
            &mut NoEvents,
            InitialMask::Oracle,
        )
        .map_err(train_error)?;
        Some(s.r#final)
    } else {
        None
    };

    let stats = model_cost(&model, None).map_err(|source| AblationError::Stats {
        id: variant.id,
        source,
    })?;
    let headline = |r: &ssc_core::metrics::MetricReport| Scores {
        sc_iou: r.completion.iou,
        ssc_miou: r.ssc.miou,
    };
    let result = VariantResult {
        id: variant.id.to_string(),
        overrides: variant.overrides.iter().map(|o| o.to_string()).collect(),
        config_toml,
        setup,
        steps: summary.step,
        train_seconds: summary.elapsed_s,
        params: trainable_params(&model),
        gru_params: stats.gru.params,
        gru_macs: scores.mask.gru_macs().round() as u64,
        mask: scores.mask.clone(),
        samples: scores.samples,
        coarse: headline(&scores.coarse),
        r#final: headline(&scores.r#final),
        oracle: oracle.as_ref().map(headline),
        fps: scores.fps,
        depth: scores.depth,
        skipped_scenes,
    };
    write_json_atomically(&run_dir.join(RESULT_FILE), &result)?;
    Ok((result, false))
}

/// The split a study scores on.
fn scored_split(options: &AblationOptions) -> Split {
    match options.scored_on {
        StudySplit::Holdout => Split::Train,
        StudySplit::Val => Split::Val,
        StudySplit::Test => Split::Test,
    }
}

/// The scenes a study of `config` on `options` leaves out, found by opening every split its variants will
/// open (training, validation unless `max_val_samples` is 0, and the scored split) as they will open them:
/// a bad scene is refused ([`BadScenes::Refuse`]) before any variant trains or any result is reused.
///
/// # Errors
/// [`AblationError::Data`]: a bad scene, or a training split that cannot be opened.
pub fn skipped_scenes(
    config: &MonoMrnConfig,
    options: &AblationOptions,
) -> Result<Vec<BadScene>, AblationError> {
    let (root, bad) = (&options.data_root, options.bad_scenes);
    let mut skipped = SscDataset::open_with(root, config, Split::Train, bad)?
        .skipped()
        .to_vec();
    let mut others = vec![scored_split(options)];
    if options.max_val_samples != Some(0) {
        others.push(Split::Val);
    }
    for split in others {
        // An empty or absent split is the variant's to report, as it always was.
        if let Some(dataset) = SscDataset::open_if_present(root, config, split, bad)? {
            add_skipped(&mut skipped, dataset.skipped());
        }
    }
    Ok(skipped)
}

/// The scenes a study scores: the split, or for [`StudySplit::Holdout`] the training scenes it does not train on.
fn scoring_dataset(
    config: &MonoMrnConfig,
    options: &AblationOptions,
) -> Result<SscDataset, TrainError> {
    let split = scored_split(options);
    let mut dataset = SscDataset::open_with(&options.data_root, config, split, options.bad_scenes)?;
    if options.scored_on == StudySplit::Holdout {
        dataset.skip(options.max_train_samples.unwrap_or(dataset.len()));
    }
    Ok(dataset)
}

/// Writes `value` as JSON through a temporary file and a rename, so a kill never leaves half a result.
fn write_json_atomically(path: &Path, value: &impl Serialize) -> Result<(), AblationError> {
    let io = |source| AblationError::Io {
        path: path.to_path_buf(),
        source,
    };
    // A path that is not UTF-8 has no JSON string; it is an error, not a panic.
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| io(std::io::Error::new(std::io::ErrorKind::InvalidData, e)))?;
    ssc_core::atomic::write_atomic(path, text.as_bytes()).map_err(io)
}

/// Mean and sample standard deviation (0 for a single value).
fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len().max(1) as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = if values.len() > 1 {
        values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (mean, var.sqrt())
}

/// The paper's tables filled with `results` (percentages; `Δ` against the full model's final scores), one
/// Markdown table per paper table. A variant with results of several seeds shows `mean ± std` (sample
/// standard deviation) and its Δ is between means. Rows whose variant has no result are left out; a table
/// with none is too. A last table compares the final scores from the predicted `m0` with those from the
/// oracle `m0` (ground-truth occupancy, same weights) for the variants that have both.
pub fn markdown_tables(results: &[VariantResult]) -> String {
    let of = |id: &str| -> Vec<&VariantResult> { results.iter().filter(|r| r.id == id).collect() };
    let stat = |rs: &[&VariantResult], f: fn(&VariantResult) -> f64| {
        mean_std(&rs.iter().map(|r| f(r)).collect::<Vec<_>>())
    };
    let cell = |(mean, std): (f64, f64), n: usize| {
        if n > 1 {
            format!("{:.2} ± {:.2}", 100.0 * mean, 100.0 * std)
        } else {
            format!("{:.2}", 100.0 * mean)
        }
    };
    let full = of(FULL);
    let full_mean = |f: fn(&VariantResult) -> f64| (!full.is_empty()).then(|| stat(&full, f).0);
    let delta = |v: f64, base: Option<f64>| match base {
        Some(b) => format!("{:+.2}", 100.0 * (v - b)),
        None => "".to_string(),
    };
    let sc: fn(&VariantResult) -> f64 = |r| r.r#final.sc_iou;
    let miou: fn(&VariantResult) -> f64 = |r| r.r#final.ssc_miou;
    let mut out = String::new();
    for table in TABLES {
        let rows: Vec<String> = table
            .rows
            .iter()
            .filter_map(|&(label, id)| {
                if id.is_empty() {
                    return Some(String::new());
                }
                let rs = of(id);
                if rs.is_empty() {
                    return None;
                }
                let n = rs.len();
                let (iou, mi) = (stat(&rs, sc), stat(&rs, miou));
                Some(format!(
                    "| {label} | `{id}` | {n} | {} | {} | {} | {} | {} | {} | {} / {} | {:.3} | {:.2} | {:.0} | {:.1} |",
                    cell(iou, n),
                    delta(iou.0, full_mean(sc)),
                    cell(mi, n),
                    delta(mi.0, full_mean(miou)),
                    cell(stat(&rs, |r| r.coarse.ssc_miou), n),
                    cell(stat(&rs, |r| r.mask.m0.coverage), 1),
                    cell(stat(&rs, |r| r.mask.m0.precision.unwrap_or(0.0)), 1),
                    cell(stat(&rs, |r| r.mask.m0.recall.unwrap_or(0.0)), 1),
                    rs[0].params as f64 / 1e6,
                    stat(&rs, |r| r.gru_macs as f64).0 / 1e9,
                    stat(&rs, |r| r.steps as f64).0,
                    stat(&rs, |r| r.train_seconds).0 / 60.0,
                ))
            })
            .collect();
        // Group separators only between rows that are there.
        let mut body: Vec<&str> = Vec::new();
        for row in &rows {
            if row.is_empty() {
                if body.last().is_some_and(|l| !l.is_empty()) {
                    body.push("");
                }
            } else {
                body.push(row);
            }
        }
        while body.last().is_some_and(|l| l.is_empty()) {
            body.pop();
        }
        if body.is_empty() {
            continue;
        }
        out.push_str(&format!("**{}**\n\n", table.title));
        out.push_str(
            "| Row | Variant | Seeds | SC IoU (%) | Δ | SSC mIoU (%) | Δ | coarse mIoU (%) | m0 coverage (%) | m0 precision / recall (%) | Params (M) | GRU MACs (G) | Steps | Train (min) |\n",
        );
        out.push_str("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
        for line in body {
            if line.is_empty() {
                out.push_str("| | | | | | | | | | | | | | |\n");
            } else {
                out.push_str(line);
                out.push('\n');
            }
        }
        out.push('\n');
    }
    let with_oracle: Vec<&str> = VARIANTS
        .iter()
        .map(|v| v.id)
        .filter(|id| of(id).iter().any(|r| r.oracle.is_some()))
        .collect();
    if !with_oracle.is_empty() {
        out.push_str(
            "**Oracle m0: the same weights, the MRN started from the ground-truth occupancy**\n\n",
        );
        out.push_str("| Variant | Seeds | SC IoU (%) | oracle SC IoU (%) | SSC mIoU (%) | oracle SSC mIoU (%) |\n");
        out.push_str("|---|---:|---:|---:|---:|---:|\n");
        for id in with_oracle {
            let rs: Vec<&VariantResult> =
                of(id).into_iter().filter(|r| r.oracle.is_some()).collect();
            let n = rs.len();
            out.push_str(&format!(
                "| `{id}` | {n} | {} | {} | {} | {} |\n",
                cell(stat(&rs, sc), n),
                cell(stat(&rs, |r| r.oracle.map_or(0.0, |o| o.sc_iou)), n),
                cell(stat(&rs, miou), n),
                cell(stat(&rs, |r| r.oracle.map_or(0.0, |o| o.ssc_miou)), n),
            ));
        }
        out.push('\n');
    }
    let with_depth: Vec<&str> = VARIANTS
        .iter()
        .map(|v| v.id)
        .filter(|id| of(id).iter().any(|r| r.depth.is_some()))
        .collect();
    if !with_depth.is_empty() {
        out.push_str("**Predicted depth against the split's depth maps (the depth stage every variant reads)**\n\n");
        out.push_str("| Variant | Seeds | abs_rel | sq_rel | RMS (m) | RMS log | δ1 (%) | δ2 (%) | δ3 (%) |\n");
        out.push_str("|---|---:|---:|---:|---:|---:|---:|---:|---:|\n");
        for id in with_depth {
            let ds: Vec<ssc_core::depth_metrics::DepthMetrics> =
                of(id).into_iter().filter_map(|r| r.depth).collect();
            let mean = |f: fn(&ssc_core::depth_metrics::DepthMetrics) -> f64| {
                ds.iter().map(f).sum::<f64>() / ds.len() as f64
            };
            out.push_str(&format!(
                "| `{id}` | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.1} | {:.1} | {:.1} |\n",
                ds.len(),
                mean(|d| d.abs_rel),
                mean(|d| d.sq_rel),
                mean(|d| d.rmse),
                mean(|d| d.rmse_log),
                100.0 * mean(|d| d.delta1),
                100.0 * mean(|d| d.delta2),
                100.0 * mean(|d| d.delta3),
            ));
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::GruKind;

    fn preset(name: &str) -> MonoMrnConfig {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/");
        MonoMrnConfig::load(&Path::new(path).join(name)).unwrap()
    }

    /// Every variant makes a valid config on every shipped preset, and on the project's presets each differs
    /// from the full model in the switch it names.
    #[test]
    fn every_variant_is_a_valid_config_on_every_preset() {
        for name in [
            "synth-tiny.toml",
            "synth-tiny-kitti.toml",
            "nyu.toml",
            "kitti.toml",
            "nyu-paper.toml",
            "kitti-paper.toml",
        ] {
            let base = preset(name);
            for v in VARIANTS {
                let c = variant_config(&base, v).unwrap_or_else(|e| panic!("{name}: {e}"));
                if !name.contains("paper") {
                    assert_eq!(c == base, v.id == FULL, "{name}: {}", v.id);
                }
            }
        }
        let base = preset("synth-tiny.toml");
        let c = variant_config(&base, variant("dense-gru").unwrap()).unwrap();
        assert_eq!(c.mrn.gru, GruKind::Dense);
        let c = variant_config(&base, variant("no-mask-update").unwrap()).unwrap();
        assert!(!c.mask.update && !c.mask.loss && c.mask.init);
        let c = variant_config(&base, variant("standard-gru").unwrap()).unwrap();
        assert!(!c.mrn.gru.is_masked() && !c.mask.update && !c.mask.loss);
    }

    /// `paper-as-printed` on the recommended presets is the paper's presets, key for key: the variant and
    /// configs/*-paper.toml build the same model with the same objective.
    #[test]
    fn paper_as_printed_builds_the_paper_presets() {
        for (ours, paper) in [
            ("nyu.toml", "nyu-paper.toml"),
            ("kitti.toml", "kitti-paper.toml"),
        ] {
            let c = variant_config(&preset(ours), variant(PAPER_AS_PRINTED).unwrap()).unwrap();
            let want = preset(paper);
            assert_eq!(
                crate::config::ModelSettings::from(&c),
                crate::config::ModelSettings::from(&want),
                "{ours}"
            );
            assert_eq!(c, want, "{ours}");
            // And nothing to change on the paper's own preset.
            assert_eq!(
                variant_config(&want, variant(PAPER_AS_PRINTED).unwrap()).unwrap(),
                want
            );
        }
        // The demo preset's carving by its own depth is not the paper's either.
        let rgb = preset("synth-tiny-rgb.toml");
        assert!(rgb.depth.carve_margin_m.is_some());
        let c = variant_config(&rgb, variant(PAPER_AS_PRINTED).unwrap()).unwrap();
        assert_eq!(c.depth.carve_margin_m, None);
    }

    /// The tables name only variants that exist, every variant appears in some table, and the ids are unique
    /// (they are directory names).
    #[test]
    fn tables_and_variants_agree() {
        for t in TABLES {
            for &(label, id) in t.rows {
                assert!(id.is_empty() == label.is_empty(), "{}: {label}", t.title);
                assert!(id.is_empty() || variant(id).is_some(), "{}: {id}", t.title);
            }
        }
        for v in VARIANTS {
            assert!(
                TABLES
                    .iter()
                    .any(|t| t.rows.iter().any(|&(_, id)| id == v.id)),
                "{} is in no table",
                v.id
            );
            assert_eq!(VARIANTS.iter().filter(|w| w.id == v.id).count(), 1);
        }
    }

    /// The paper's ablation switches (Tables 3-6) are all exercised: projection (3), GRU, convolution, weights, iterations,
    /// mask updating, initialisation and loss.
    #[test]
    fn the_study_covers_every_switch_of_the_paper() {
        let base = preset("synth-tiny.toml");
        let configs: Vec<MonoMrnConfig> = VARIANTS
            .iter()
            .map(|v| variant_config(&base, v).unwrap())
            .collect();
        use crate::config::{ConvKind, ProjectionKind, WeightSharing};
        for p in [
            ProjectionKind::Surface,
            ProjectionKind::Sight,
            ProjectionKind::DistanceAttention,
        ] {
            assert!(configs.iter().any(|c| c.projection.mrn == p), "{p:?}");
        }
        assert!(configs.iter().any(|c| c.mrn.gru == GruKind::Dense));
        assert!(configs.iter().any(|c| c.mrn.gru == GruKind::Standard));
        assert!(
            configs
                .iter()
                .any(|c| c.mrn.conv == Some(ConvKind::SubmanifoldOnly))
        );
        assert!(
            configs
                .iter()
                .any(|c| c.mrn.weights == WeightSharing::Untied)
        );
        for n in 0..=4 {
            assert!(
                configs.iter().any(|c| c.mrn.iterations == n),
                "{n} iterations"
            );
        }
        assert!(configs.iter().any(|c| !c.mask.update));
        assert!(configs.iter().any(|c| !c.mask.init));
        assert!(configs.iter().any(|c| !c.mask.loss && c.mask.update));
    }

    fn result(id: &str, miou: f64) -> VariantResult {
        VariantResult {
            id: id.into(),
            overrides: vec![],
            config_toml: String::new(),
            setup: Setup {
                data_root: PathBuf::from("data"),
                max_train_samples: None,
                scored_on: "test".into(),
                selected_on: "holdout".into(),
                max_eval_samples: None,
                dataset_digest: String::new(),
            },
            steps: 10,
            train_seconds: 90.0,
            params: 1_330_000,
            gru_params: 1000,
            gru_macs: 2_500_000_000,
            mask: MaskReport {
                m0: crate::mask_report::MaskQuality {
                    coverage: 0.4,
                    precision: Some(0.6),
                    recall: Some(0.9),
                    iou: Some(0.56),
                },
                ..MaskReport::default()
            },
            samples: 4,
            coarse: Scores {
                sc_iou: 0.3,
                ssc_miou: 0.1,
            },
            r#final: Scores {
                sc_iou: 0.5,
                ssc_miou: miou,
            },
            oracle: None,
            fps: 1.0,
            depth: None,
            skipped_scenes: Vec::new(),
        }
    }

    /// Deltas are against the full model; rows without a result and tables without rows are left out.
    #[test]
    fn markdown_fills_the_paper_tables() {
        let md = markdown_tables(&[result(FULL, 0.25), result("surface", 0.2)]);
        assert!(md.contains("| Surface Projection | `surface` | 1 | 50.00 | +0.00 | 20.00 | -5.00 | 10.00 | 40.00 | 60.00 / 90.00 | 1.330 | 2.50 | 10 | 1.5 |"), "{md}");
        assert!(md.contains(
            "| Distance Attention Projection | `full` | 1 | 50.00 | +0.00 | 25.00 | +0.00 |"
        ));
        assert!(!md.contains("Sight Projection"), "{md}");
        assert!(md.contains("**Table 5") && md.contains("| MS-GRU | `full`"));
        assert!(!md.contains("Oracle"), "{md}");
        // Table 5 with two rows of different groups: one separator between them, none for the empty groups.
        let md = markdown_tables(&[result("dense-gru", 0.2), result("iterations-3", 0.2)]);
        assert_eq!(
            md.matches("| | | | | | | | | | | | | | |").count(),
            1,
            "{md}"
        );
        assert!(markdown_tables(&[result("surface", 0.2)]).contains("| 20.00 |  |"));
    }

    /// Three seeds of `full` (mIoU 0.20, 0.25, 0.30: mean 25, sample std 5) and one of `surface` (0.2): the
    /// full row shows mean ± std, the surface Δ is against the mean. The oracle table lists `full` only.
    #[test]
    fn markdown_aggregates_seeds_and_the_oracle() {
        let mut fulls: Vec<VariantResult> = [0.2, 0.25, 0.3].map(|m| result(FULL, m)).to_vec();
        for f in &mut fulls {
            f.oracle = Some(Scores {
                sc_iou: 0.6,
                ssc_miou: f.r#final.ssc_miou + 0.1,
            });
        }
        fulls.push(result("surface", 0.2));
        let md = markdown_tables(&fulls);
        assert!(md.contains("| Distance Attention Projection | `full` | 3 | 50.00 ± 0.00 | +0.00 | 25.00 ± 5.00 | +0.00 |"), "{md}");
        assert!(
            md.contains("| Surface Projection | `surface` | 1 | 50.00 | +0.00 | 20.00 | -5.00 |"),
            "{md}"
        );
        assert!(
            md.contains(
                "| `full` | 3 | 50.00 ± 0.00 | 60.00 ± 0.00 | 25.00 ± 5.00 | 35.00 ± 5.00 |"
            ),
            "{md}"
        );
        let oracle_table = &md[md.find("**Oracle").unwrap()..];
        assert!(!oracle_table.contains("`surface`"), "{md}");
        assert_eq!(markdown_tables(&[]), "");
    }
}
