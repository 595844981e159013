//! Model and training configs: the TOML presets of `configs/*.toml`, parsed with serde and validated into typed
//! errors that name the offending field.
//!
//! Flow: file -> [`MonoMrnConfig::load`] (parse + [`MonoMrnConfig::validate`]) ->
//! [`crate::model::MonoMrn::init`], which cannot fail. Every ablation of the paper is a switch here:
//! [`ProjectionKind`] (Table 4), [`GruKind`], [`ConvKind`], [`WeightSharing`] and `mrn.iterations` (Table 5),
//! `mask.{update, init, loss}` (supplementary Table 6; the printed table has its With/W/O labels swapped, the text is
//! followed). The `[train]` section is read by [`crate::train`].
//!
//! Names: [`MonoMrnConfig`] is the whole file; each `[table]` of it is a `*Section` ([`EncoderSection`],
//! [`MrnSection`], ...), serde data that the model's builders read; what a built module keeps of them is its `*Settings`
//! ([`ModelSettings`], [`crate::model::mrn::MrnSettings`]). The `*Config` types of [`crate::model`] are Burn
//! module builders (`XConfig::init(device)`), as in Burn itself.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

mod validate;
pub use validate::{MAX_EPOCHS, OPTIONAL_KEYS, OptionalKey};

/// Errors of loading or validating a config.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// The file could not be read.
    #[error("reading config {path}")]
    Read {
        /// The config file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not valid TOML for this schema (unknown key, wrong type, missing field).
    #[error("parsing config {path}, line {line}: {message}")]
    Parse {
        /// The config file.
        path: PathBuf,
        /// 1-based line of the error.
        line: usize,
        /// The TOML parser's message (names the key: "missing field `num_classes`", "unknown field `bogus`").
        message: String,
    },
    /// A numeric field is outside its valid range.
    #[error("{field} = {value} is out of range: {expected}")]
    OutOfRange {
        /// Dotted path of the field, e.g. `mask.threshold`.
        field: &'static str,
        /// The value found.
        value: f64,
        /// The valid range, in words.
        expected: &'static str,
    },
    /// A list field has the wrong length.
    #[error("{field} has {actual} entries, expected {expected}")]
    WrongLength {
        /// Dotted path of the field.
        field: &'static str,
        /// Entries expected.
        expected: usize,
        /// Entries found.
        actual: usize,
    },
    /// A `KEY=VALUE` override does not fit the schema.
    #[error("override `{assignment}`: {message}")]
    Override {
        /// The override as given.
        assignment: String,
        /// What is wrong with it.
        message: String,
    },
    /// Two fields contradict each other.
    #[error("{field} conflicts with {other}: {reason}")]
    Conflict {
        /// The field that has to change.
        field: &'static str,
        /// The field it conflicts with.
        other: &'static str,
        /// Why.
        reason: &'static str,
    },
    /// A key is set where the rest of the config gives it no effect (it would be silently ignored).
    #[error("{field} has no effect {reason}: remove the key")]
    NoEffect {
        /// The key.
        field: &'static str,
        /// The setting that makes it moot, e.g. `with train.optimizer = "adamw"`.
        reason: &'static str,
    },
    /// A validated config in a file failed validation (wraps the file path around the field error).
    #[error("config {path}")]
    Invalid {
        /// The config file.
        path: PathBuf,
        /// The field error.
        #[source]
        source: Box<ConfigError>,
    },
}

/// The whole config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MonoMrnConfig {
    /// Dataset, classes and image size.
    pub dataset: DatasetSection,
    /// The model grid (resolution the 3D network runs at) and the evaluation upsampling.
    pub grid: GridSection,
    /// 2D image encoder and decoder.
    pub encoder: EncoderSection,
    /// Where the depth used by the projections comes from.
    pub depth: DepthSection,
    /// 2D -> 3D projections.
    pub projection: ProjectionSection,
    /// The coarse MSSC 3D network (Sec. 6, the appendix).
    pub coarse: CoarseSection,
    /// The Masked Recurrent Network (MS-GRU).
    pub mrn: MrnSection,
    /// Mask initialisation, updating and loss.
    pub mask: MaskSection,
    /// Training hyper-parameters (consumed by [`crate::train`]).
    pub train: TrainSection,
}

/// What a built model reads of its config: every section but `[train]`. A [`crate::model::MonoMrn`] keeps
/// this, not the whole [`MonoMrnConfig`], so that the optimiser's settings do not travel inside the network;
/// the checkpoint stores the whole config beside it.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSettings {
    /// As [`MonoMrnConfig::dataset`].
    pub dataset: DatasetSection,
    /// As [`MonoMrnConfig::grid`].
    pub grid: GridSection,
    /// As [`MonoMrnConfig::encoder`].
    pub encoder: EncoderSection,
    /// As [`MonoMrnConfig::depth`].
    pub depth: DepthSection,
    /// As [`MonoMrnConfig::projection`].
    pub projection: ProjectionSection,
    /// As [`MonoMrnConfig::coarse`].
    pub coarse: CoarseSection,
    /// As [`MonoMrnConfig::mrn`].
    pub mrn: MrnSection,
    /// As [`MonoMrnConfig::mask`].
    pub mask: MaskSection,
}

impl From<&MonoMrnConfig> for ModelSettings {
    fn from(c: &MonoMrnConfig) -> Self {
        Self {
            dataset: c.dataset.clone(),
            grid: c.grid.clone(),
            encoder: c.encoder.clone(),
            depth: c.depth.clone(),
            projection: c.projection.clone(),
            coarse: c.coarse.clone(),
            mrn: c.mrn.clone(),
            mask: c.mask.clone(),
        }
    }
}

/// Which dataset convention the config is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DatasetKind {
    /// NYUv2 (indoor, 12 classes, grid axes [X, Z, Y]).
    Nyu,
    /// SemanticKITTI (outdoor, 20 classes, grid axes [x, y, z]).
    Kitti,
}

impl DatasetKind {
    /// The dataset's classes, names and palette.
    pub fn label_set(self) -> ssc_core::labels::LabelSet {
        match self {
            Self::Nyu => ssc_core::labels::LabelSet::nyu(),
            Self::Kitti => ssc_core::labels::LabelSet::semantic_kitti(),
        }
    }
}

impl std::fmt::Display for DatasetKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Nyu => "NYU",
            Self::Kitti => "KITTI",
        })
    }
}

/// `[dataset]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetSection {
    /// Dataset convention.
    pub kind: DatasetKind,
    /// Number of classes including empty (NYU 12, KITTI 20).
    pub num_classes: usize,
    /// Input image `[width, height]` in pixels (NYU 640x480; KITTI crop 1220x370).
    pub image_size: [usize; 2],
}

/// `[grid]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridSection {
    /// Model-grid voxels per tensor axis (NYU [60, 36, 60]; KITTI [128, 128, 16]).
    pub dims: [usize; 3],
    /// Model-grid voxel edge in metres (NYU 0.08; KITTI 0.4).
    pub voxel_size_m: f32,
    /// Integer factor from the model grid to the evaluation grid (KITTI 2: 128x128x16 -> 256x256x32;
    /// NYU 1). The logits are upsampled trilinearly by this factor.
    #[serde(default = "one")]
    pub eval_upsample: usize,
}

impl GridSection {
    /// The evaluation grid: the labels' voxels per axis.
    pub fn eval_dims(&self) -> [usize; 3] {
        self.dims.map(|d| d * self.eval_upsample)
    }
}

/// Residual block type of the encoder (torchvision naming).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BlockKind {
    /// 1x1 -> 3x3 -> 1x1 with expansion 4 (ResNet-50/101).
    Bottleneck,
    /// 3x3 -> 3x3, expansion 1 (ResNet-18/34).
    Basic,
}

/// The encoder's decoder: how the four ResNet stages become one feature map ([`crate::model::encoder`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DecoderKind {
    /// 1x1 laterals summed top-down, one 3x3 conv at the end: the scene encoders' features, where the 3D
    /// network does the rest.
    #[default]
    Light,
    /// The light decoder with a 3x3 conv + BN + ReLU after each top-down sum, so that the coarse stages'
    /// context meets the fine stages' edges non-linearly before the end: a depth map is read off these
    /// features by one small head, with no 3D network behind it.
    Refined,
}

/// `[encoder]`: a torchvision-shaped ResNet plus an FPN decoder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderSection {
    /// Block type (ResNet-50: bottleneck).
    pub block: BlockKind,
    /// Blocks per stage (ResNet-50: [3, 4, 6, 3]; ResNet-18: [2, 2, 2, 2]).
    pub layers: [usize; 4],
    /// Channels of the stem and of stage 1's 3x3 convs (torchvision: 64). Smaller values give narrow encoders
    /// that cannot load ImageNet weights.
    pub base_width: usize,
    /// Channels of the decoder's output feature map (the 2D features that get projected).
    pub feature_channels: usize,
    /// Average-pool the image by this integer factor before the encoder (1 = full resolution). Pixel
    /// coordinates of the geometry stay those of the full image.
    #[serde(default = "one")]
    pub input_downsample: usize,
    /// Optional torchvision ImageNet weights (`.pth` or `.safetensors`), loaded by
    /// [`crate::model::MonoMrn::load_pretrained_encoder`]; a relative path is relative to the config file.
    #[serde(default)]
    pub pretrained: Option<PathBuf>,
    /// The decoder after the ResNet (`"light"` unless set).
    #[serde(default)]
    pub decoder: DecoderKind,
}

/// Depth source.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DepthSource {
    /// The depth map read with each sample: AdaBins predictions for the paper's NYU, the exact depth that
    /// synthetic scenes ship (`oracle`, an earlier name, reads the same maps).
    #[serde(alias = "oracle")]
    File,
    /// A depth head on the encoder, trained with depth supervision when ground truth exists.
    Head,
    /// A depth network of its own ([`crate::model::depth_stage`]), trained first by `monomrn train-depth`,
    /// then frozen inside the scene model: the paper's AdaBins role, run from the image alone.
    Stage,
}

impl DepthSource {
    /// Whether every sample must come with a depth map (the `file` source reads it as the model's input; the
    /// other sources predict depth and use a given map only as ground truth).
    pub fn needs_file(self) -> bool {
        self == Self::File
    }

    /// Whether the model predicts its depth from the image (a head or a stage): then it has depth metrics.
    pub fn predicted(self) -> bool {
        !self.needs_file()
    }
}

/// `[depth]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthSection {
    /// Where the depth comes from.
    pub source: DepthSource,
    /// RMS error of the depth source in metres: the delta of the distance attention (NYU with AdaBins:
    /// 0.364 m, paper Sec. 4.5).
    pub rms_error_m: f32,
    /// Largest depth the head can predict, metres (NYU 10, KITTI 80: the AdaBins ranges).
    pub max_depth_m: f32,
    /// `source = "stage"`: the depth network's encoder and decoder (its own weights, not `[encoder]`'s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub encoder: Option<EncoderSection>,
    /// `source = "stage"`: the `monomrn train-depth` checkpoint (or run directory) a scene-model training
    /// starts from. Its validation RMS replaces `rms_error_m`, and its weights are copied in and frozen, so the
    /// scene checkpoint carries the depth network and needs this file no more. A relative path is relative to
    /// the config file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stage: Option<PathBuf>,
    /// `source = "stage"`: the depth network also reads each pixel's ray through the camera,
    /// `((u - cx) / fx, (v - cy) / fy)`, as two more input channels, so that it knows the lens it looks through
    /// and not only the picture ([`crate::model::depth_stage`]). Off in checkpoints written before it existed.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub camera_rays: bool,
    /// Read the voxels this depth sees through, more than this many metres in front of its surface, as
    /// empty whatever the network scored them ([`crate::train::output_labels`]), so that the scene agrees
    /// with the depth it was completed from. Absent (the paper) writes the arg-max as it is. Applied after
    /// the forward pass only: training and its losses never see it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub carve_margin_m: Option<f32>,
}

/// Projection used for the MRN input `x` (Table 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ProjectionKind {
    /// Depth pixels back-projected into the grid (voxels behind the surface stay empty).
    Surface,
    /// MonoScene's FLoSP: every frustum voxel takes its pixel's feature.
    Sight,
    /// Sight projection weighted by the distance attention w_d (the paper's choice).
    DistanceAttention,
}

/// `[projection]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProjectionSection {
    /// Projection feeding the MRN (the coarse stage always uses the surface projection, paper Sec. 3.2).
    pub mrn: ProjectionKind,
    /// Distance attention weight of the voxels in front of the observed surface (Eq. 6's third case); read
    /// only with `mrn = "distance-attention"` ([`Self::dap_front`] gives the value in effect).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dap_front: Option<DapFront>,
}

/// How the distance attention projection weighs the line of sight in front of the observed surface (Eq. 6
/// prints `0.5` for `δ < d < d'`, with `d` the voxel's distance from the camera).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DapFront {
    /// 0.5 only within δ in front of the surface (`d' - δ < d < d'`, the depth's error band), 0 further in
    /// front: δ is "the RMS of predicted depth", a tolerance around the surface.
    WithinDelta,
    /// Eq. 6 read literally: 0.5 for every voxel in front of the surface farther than δ from the camera.
    AsPrinted,
}

/// `[coarse]`: the 3D network of the appendix (Sec. 6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoarseSection {
    /// Channels at full grid resolution, after the first stride-2 stage, and after the second:
    /// `[c1, c2, c3]`.
    pub channels: [usize; 3],
    /// AIC modules per block (paper: 4).
    pub aic_modules_per_block: usize,
    /// AIC kernel sizes (AICNet: [3, 5, 7]).
    pub aic_kernels: Vec<usize>,
    /// Reduction ratio of the 3D channel attention (squeeze-excite; 16 is the usual choice).
    pub attention_reduction: usize,
}

/// Which recurrent cell the MRN runs (Table 5 "GRU" vs "MS-GRU").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GruKind {
    /// The standard conv-GRU of Table 5's "GRU" row: dense convolutions over the whole grid, and no mask on
    /// `h_{t-1}` or `x_t` (Eqs. 1-4 without the `m_{t-1}` factors).
    Standard,
    /// Eqs. 1-4 evaluated at every voxel with dense convolutions, the inputs multiplied by the mask: the
    /// MS-GRU's arithmetic without its sparsity (what the sparse kernels are checked against).
    Dense,
    /// Sparse convolutions on the mask's active set (the paper's MS-GRU).
    MaskedSparse,
}

impl GruKind {
    /// Whether the cell multiplies its inputs by the mask.
    pub fn is_masked(self) -> bool {
        self != Self::Standard
    }
}

/// Convolutions of the candidate state (Table 5 "Submanifold Conv" vs "Sparse Conv").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ConvKind {
    /// The candidate h' also uses a submanifold conv, so the active set never grows.
    SubmanifoldOnly,
    /// Gates on A (submanifold), candidate from A onto the dilated set D(A) (regular sparse conv).
    Mixed,
}

/// Tied or untied GRU weights across iterations (Table 5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WeightSharing {
    /// One GRU for all iterations (the paper's choice).
    Tied,
    /// One GRU per iteration.
    Untied,
}

/// What the newly reached voxels D(A)\A take with `conv = "mixed"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GrowRule {
    /// h_t = h' (the update gate is not defined there; docs/design.md §4).
    Candidate,
    /// h_t = h_{t-1} (the sparse conv output is discarded outside A).
    Keep,
}

/// `[mrn]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MrnSection {
    /// Recurrent iterations (paper: 2; 0 = coarse baseline only).
    pub iterations: usize,
    /// Hidden channels of h (paper-size: 64).
    pub hidden_channels: usize,
    /// Channels of the projected input x (paper-size: 192).
    pub input_channels: usize,
    /// Inner channels of the bottleneck AIC module that turns the projection into x (AICNet's
    /// `BottleneckAIC3d(c_in, c, c_out)`); a 192-channel AIC at full grid resolution would cost ~215 GMACs on
    /// NYU, the bottleneck keeps the paper's "an AIC module" affordable.
    pub input_bottleneck_channels: usize,
    /// Standard, dense or masked-sparse.
    pub gru: GruKind,
    /// Submanifold-only or mixed; read only with `gru = "masked-sparse"` ([`Self::conv`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub conv: Option<ConvKind>,
    /// Tied or untied weights.
    pub weights: WeightSharing,
    /// Rule for the voxels the sparse conv newly reaches; read only with `gru = "masked-sparse"` and
    /// `conv = "mixed"` ([`Self::grow`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grow: Option<GrowRule>,
    /// Which MSSC head turns the MRN's hidden states into `y_t` (absent: [`defaults::HEAD`]; the configs of
    /// checkpoints before format version 4 are upgraded to what they were trained with).
    #[serde(default = "defaults::head")]
    pub head: MrnHead,
    /// Whether the MRN's losses reach the coarse stage (absent: [`defaults::COARSE_GRADIENT`]).
    #[serde(default = "defaults::coarse_gradient")]
    pub coarse_gradient: CoarseGradient,
}

/// Whether the losses of `y_1..y_N` train the coarse stage (image encoder, depth head, 3D network) through
/// `h0` and the MRN's projection of the image features. Sec. 3.1 writes the model as `F1(θ1)` and `F2(θ2)`
/// trained by one objective (Eq. 10) and does not say; `stopped` trains `θ1` by `y0`'s losses alone, as a
/// coarse baseline is trained, and the MRN on top of it, but lets the MRN's losses train a head shared with
/// `y0`; `mrn-only` keeps them off that head too, so that the coarse stage and its head train exactly as the
/// coarse baseline does and the MRN learns to refine `h` for a readout it does not move. The presets use
/// `mrn-only` with `MrnHead::Corrected`: with `flows`, `y0` ended 3.2 mIoU below the coarse stage trained alone
/// and the final SC IoU below it too; with `mrn-only` and a correction head the MRN beat that baseline on every
/// one of three seeds (`docs/ablations.md`, "Table 3 at 6 epochs").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CoarseGradient {
    /// Every loss trains every parameter it depends on.
    Flows,
    /// h0, the image features and the depth enter the MRN detached.
    Stopped,
    /// As `stopped`, and the MRN reads `y_t` through the shared head without training it.
    MrnOnly,
}

/// The MSSC head of the MRN's predictions `y_1..y_N`.
///
/// Sec. 3.1 writes the model as two stages `F1(θ1)` (image to `h0`, `m0`) and `F2(θ2)` (`h0`, `m0`, `x0` to
/// `Ŷ`), which could read as `F2` owning the head that produces `Ŷ`. A shared head keeps `h_t` in `h0`'s space,
/// so the first step starts from `y0`; an own head has to learn that readout from scratch and, in the 4-epoch
/// screens of `docs/ablations.md` ("3 and 4 iterations and the silent choices"), refined less.
/// `corrected` (the presets) is both: the shared readout plus a head of the MRN's own that starts at zero.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MrnHead {
    /// The coarse stage's head also reads every `h_t`.
    Shared,
    /// The MRN has a head of its own (one for all iterations).
    Own,
    /// The coarse stage's head reads every `h_t`, plus a correction of the MRN's own (an MSSC head whose
    /// classifier starts at zero), so `y_t` starts as the shared readout and the MRN can still adapt it with
    /// `coarse_gradient = "mrn-only"`, where its losses do not reach the shared head.
    Corrected,
}

/// How many voxels the mask updater adds and removes per sample and iteration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub enum TopK {
    /// A fixed count per sample (paper: K = 5).
    Count(usize),
    /// A fraction of the model grid's voxels per sample.
    Fraction(f64),
}

impl TopK {
    /// K for a grid of `num_voxels` voxels (a fraction rounds down, at least 1 when the fraction is positive).
    pub fn resolve(self, num_voxels: usize) -> usize {
        match self {
            TopK::Count(k) => k.min(num_voxels),
            TopK::Fraction(f) => {
                let k = (f * num_voxels as f64).floor() as usize;
                if f > 0.0 { k.max(1).min(num_voxels) } else { 0 }
            }
        }
    }
}

/// `[mask]` (paper Sec. 3.3.3 and the appendix's Sec. 8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaskSection {
    /// Mask initialisation m0 = [1 - P(y0 = 0) >= threshold]. Off: m0 comes from the mask updater alone
    /// (its argmax on y0), the paper's "only used the mask updating module".
    pub init: bool,
    /// The threshold t of the initialisation (paper: 0.6).
    pub threshold: f32,
    /// Mask updating module on (add / remove top-K each iteration). Off: the mask stays m0.
    pub update: bool,
    /// K of the top-K update; read only with `update = true` ([`Self::top_k`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub top_k: Option<TopK>,
    /// Channels of the mask updater's first 3x3x3 conv (the paper gives none).
    pub hidden_channels: usize,
    /// Dropout probability inside the mask updater (paper: 0.1).
    pub dropout: f64,
    /// Sequential mask loss on (read by [`crate::train`]).
    pub loss: bool,
    /// Which occupancy probability the initialisation thresholds; read only with `init = true`
    /// ([`Self::init_probability`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_probability: Option<InitProbability>,
    /// The mask updater reads `y_t` detached, so the mask loss trains the updater only and not the shared
    /// MSSC head and GRU; read only with `loss = true` ([`Self::detach_input`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detach_input: Option<bool>,
}

/// The `P(y = 0)` of the mask initialisation (Eq. 7).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InitProbability {
    /// The softmax of `y0` as trained. Under the class-weighted CE (NYU: empty weighs 0.05) it is biased
    /// towards occupied: it passes `1 - t = 0.4` only where a voxel is empty with about 93 % certainty.
    AsTrained,
    /// The softmax of `y0 - ln w`: the class weights `w` of the CE divided back out, which recovers the
    /// unweighted class posterior that a weighted-CE optimum `p_c ∝ w_c π_c` encodes.
    PriorCorrected,
}

/// Optimizer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OptimizerKind {
    /// SGD with momentum (paper; dampening 0 as in PyTorch).
    Sgd,
    /// AdamW (handy for short synthetic runs).
    Adamw,
}

/// The exponent of `L_MSSC`'s step weights (Eq. 8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SequenceWeighting {
    /// `γ^(N−i)`: the final prediction weighs most (RAFT's convention, and Eq. 9's for the masks;
    /// docs/design.md §4).
    FinalHeaviest,
    /// `γ^i` as Eq. 8 prints it: the coarse `y0` weighs most.
    AsPrinted,
}

/// Which of the updater's masks `m_1..m_N` the sequential mask loss supervises (Eq. 9).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MaskLossSteps {
    /// `m_1..m_N`: the mask after the last step too (no step reads it, but its loss still trains the updater
    /// and, with `mask.detach_input = false`, the head).
    All,
    /// `m_1..m_{N−1}`, Eq. 9's sum as printed (the MRN of Sec. 3.3 estimates no `m_N`).
    AsPrinted,
}

/// `[train]`: hyper-parameters for [`crate::train`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainSection {
    /// Optimizer.
    pub optimizer: OptimizerKind,
    /// Initial learning rate (paper: 0.1).
    pub lr: f64,
    /// Power of the polynomial decay (paper: 0.9).
    pub poly_power: f64,
    /// SGD momentum; read only with `optimizer = "sgd"` ([`Self::momentum`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub momentum: Option<f64>,
    /// Weight decay (5e-4).
    pub weight_decay: f64,
    /// Epochs (NYU 200, KITTI 30).
    pub epochs: usize,
    /// Batch size.
    pub batch_size: usize,
    /// gamma of the sequential MSSC loss (0.8).
    pub gamma_ssc: f64,
    /// gamma of the sequential mask loss; read only with `mask.loss = true` ([`Self::gamma_mask`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gamma_mask: Option<f64>,
    /// The exponent of `L_MSSC`'s step weights.
    #[serde(default = "defaults::sequence_weighting")]
    pub sequence_weighting: SequenceWeighting,
    /// The masks `L_mask` supervises; read only with `mask.loss = true` ([`Self::mask_loss_steps`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask_loss_steps: Option<MaskLossSteps>,
    /// Seed of every RNG (device and host).
    pub seed: u64,
    /// MonoScene's scene-class affinity loss `L_scal` (sem_scal + geo_scal), a term of Eq. 10.
    #[serde(default = "defaults::scal_loss")]
    pub scal_loss: bool,
    /// Which predictions `L_scal` acts on (Eq. 10 does not say); read only with `scal_loss = true`
    /// ([`Self::scal_outputs`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scal_outputs: Option<ScalOutputs>,
    /// MonoScene's frustum proportion loss on `yN`. Off by default: Eq. 10 has no such term; on, it is added
    /// with weight 1 as in MonoScene.
    #[serde(default)]
    pub frustum_loss: bool,
    /// The image is cut into `frustum_size x frustum_size` tiles for the frustum loss; read only with
    /// `frustum_loss = true` ([`Self::frustum_size`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frustum_size: Option<usize>,
}

/// The predictions the scene-class affinity loss acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ScalOutputs {
    /// The final prediction `yN` only (MonoScene has a single output).
    Final,
    /// Every prediction `y0..yN`, with the sequence weights of `L_MSSC` (Eq. 8), so that the coarse `y0`,
    /// whose occupancy sets `m0`, is balanced by the same precision / recall terms as `yN`.
    Sequence,
}

fn one() -> usize {
    1
}

/// The value of every key a config may omit: those of the recommended preset, `configs/nyu.toml` (a test
/// compares them key by key). The configs stored in checkpoints of format version 3 and earlier were read
/// with other defaults; [`crate::train::Checkpoint::from_bytes`] writes those out before they meet these.
pub mod defaults {
    use super::*;

    /// `projection.dap_front`.
    pub const DAP_FRONT: DapFront = DapFront::WithinDelta;
    /// `mrn.conv`.
    pub const CONV: ConvKind = ConvKind::Mixed;
    /// `mrn.grow`.
    pub const GROW: GrowRule = GrowRule::Candidate;
    /// `mrn.head`.
    pub const HEAD: MrnHead = MrnHead::Corrected;
    /// `mrn.coarse_gradient`.
    pub const COARSE_GRADIENT: CoarseGradient = CoarseGradient::MrnOnly;
    /// `mask.top_k`: K = 5 (Sec. 4.1).
    pub const TOP_K: TopK = TopK::Count(5);
    /// `mask.init_probability`.
    pub const INIT_PROBABILITY: InitProbability = InitProbability::AsTrained;
    /// `mask.detach_input`.
    pub const DETACH_INPUT: bool = true;
    /// `train.momentum`.
    pub const MOMENTUM: f64 = 0.9;
    /// `train.gamma_mask` (Sec. 3.4).
    pub const GAMMA_MASK: f64 = 0.6;
    /// `train.sequence_weighting`.
    pub const SEQUENCE_WEIGHTING: SequenceWeighting = SequenceWeighting::FinalHeaviest;
    /// `train.mask_loss_steps`.
    pub const MASK_LOSS_STEPS: MaskLossSteps = MaskLossSteps::All;
    /// `train.scal_loss`.
    pub const SCAL_LOSS: bool = true;
    /// `train.scal_outputs`.
    pub const SCAL_OUTPUTS: ScalOutputs = ScalOutputs::Sequence;
    /// `train.frustum_size` (MonoScene's).
    pub const FRUSTUM_SIZE: usize = 8;

    pub(super) fn head() -> MrnHead {
        HEAD
    }
    pub(super) fn coarse_gradient() -> CoarseGradient {
        COARSE_GRADIENT
    }
    pub(super) fn sequence_weighting() -> SequenceWeighting {
        SEQUENCE_WEIGHTING
    }
    pub(super) fn scal_loss() -> bool {
        SCAL_LOSS
    }
}

/// Joins a relative `file` (the config field `field`) to the folder of the config at `config_path`.
fn relative_to_config(
    file: &mut Option<PathBuf>,
    field: &str,
    config_path: &Path,
) -> Result<(), ConfigError> {
    let (Some(w), Some(dir)) = (file.as_ref(), config_path.parent()) else {
        return Ok(());
    };
    if w.is_absolute() {
        return Ok(());
    }
    let joined = dir.join(w);
    // The config is stored as TOML (run directories, checkpoints), which holds UTF-8 paths only.
    if joined.to_str().is_none() {
        return Err(ConfigError::Parse {
            path: config_path.to_path_buf(),
            line: 1,
            message: format!(
                "{field} is relative to the config's folder, whose name is not UTF-8 ({}); give an absolute path",
                joined.display()
            ),
        });
    }
    *file = Some(joined);
    Ok(())
}

/// `configs/synth-tiny.toml`, embedded so that a binary without the repository still has a model to build.
pub const SYNTH_TINY_TOML: &str = include_str!("../../../configs/synth-tiny.toml");

impl MonoMrnConfig {
    /// The shipped `synth-tiny` preset: every component of the paper, small enough to train on 2 CPU cores.
    ///
    /// # Panics
    /// Never: a test parses and validates the embedded preset.
    pub fn synth_tiny() -> Self {
        Self::from_toml_str(SYNTH_TINY_TOML).expect("the embedded synth-tiny preset parses")
    }

    /// The same architecture at a size where a forward pass takes milliseconds, for tests: 80x60 images
    /// without pooling, a 15x9x15 model grid of 0.32 m voxels, so that the 2x upsampled evaluation grid is the
    /// NYU target pooled by 2 (30x18x30).
    pub fn shrunk_for_tests(mut self) -> Self {
        self.dataset.image_size = [80, 60];
        self.grid.dims = [15, 9, 15];
        self.grid.voxel_size_m = 0.32;
        self.grid.eval_upsample = 2;
        self.encoder.input_downsample = 1;
        self
    }

    /// Reads, parses and validates a TOML config.
    ///
    /// # Errors
    /// [`ConfigError::Read`], [`ConfigError::Parse`], or [`ConfigError::Invalid`] wrapping the field error.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = ssc_core::files::read_text(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let mut config = Self::from_toml_str(&text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            line: e.span().map_or(1, |span| {
                1 + text[..span.start.min(text.len())].matches('\n').count()
            }),
            message: e.message().trim().to_string(),
        })?;
        config.validate().map_err(|e| ConfigError::Invalid {
            path: path.to_path_buf(),
            source: Box::new(e),
        })?;
        // A relative `encoder.pretrained` or `depth.stage` is relative to the config file, so presets can sit
        // next to weights.
        relative_to_config(&mut config.encoder.pretrained, "encoder.pretrained", path)?;
        relative_to_config(&mut config.depth.stage, "depth.stage", path)?;
        Ok(config)
    }

    /// The class weights of the CE loss for the dataset kind (NYU `[0.05, 1 x 11]`, KITTI `1/ln(f + 0.001)`;
    /// docs/data-formats.md), shared by the loss and the prior-corrected mask initialisation.
    pub fn ce_class_weights(&self) -> Vec<f32> {
        match self.dataset.kind {
            DatasetKind::Nyu => ssc_core::labels::NYU_CLASS_WEIGHTS.to_vec(),
            DatasetKind::Kitti => ssc_core::labels::kitti_class_weights_f64()
                .iter()
                .map(|&w| w as f32)
                .collect(),
        }
    }

    /// Parses TOML text without validating it.
    ///
    /// # Errors
    /// The TOML error (unknown key, wrong type, missing field).
    pub fn from_toml_str(text: &str) -> Result<Self, Box<toml::de::Error>> {
        toml::from_str(text).map_err(Box::new)
    }

    /// The config as TOML text (saved in run directories so a run can be reproduced).
    ///
    /// # Panics
    /// Never for this schema (every field serialises).
    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).expect("the config schema serialises to TOML")
    }

    /// The config with [`Self::with_override`] applied for each assignment in turn.
    ///
    /// # Errors
    /// The first assignment's [`ConfigError::Override`].
    pub fn with_overrides<S: AsRef<str>>(
        &self,
        assignments: impl IntoIterator<Item = S>,
    ) -> Result<Self, ConfigError> {
        assignments
            .into_iter()
            .try_fold(self.clone(), |c, a| c.with_override(a.as_ref()))
    }

    /// The config with one field replaced by a `KEY=VALUE` override such as `mrn.iterations=3`,
    /// `projection.mrn=sight` or `mask.top_k={ count = 5 }` (what `train --set` and `ablate` apply). `VALUE` is
    /// read as a TOML value, or as a string when it is none, so enum names need no quotes; an empty `VALUE`
    /// (`mrn.conv=`) removes the key, so that it takes its default or, where it has no effect, is not set at
    /// all (validation refuses a key that is set where it has no effect). The result goes
    /// through the schema again (an unknown key or a wrong type is refused) but is not validated: several
    /// overrides may only make sense together.
    ///
    /// # Errors
    /// [`ConfigError::Override`] naming the assignment.
    pub fn with_override(&self, assignment: &str) -> Result<Self, ConfigError> {
        let fail = |message: String| ConfigError::Override {
            assignment: assignment.to_string(),
            message,
        };
        let (key, raw) = assignment
            .split_once('=')
            .ok_or_else(|| fail("expected KEY=VALUE, e.g. mrn.iterations=3".into()))?;
        let (key, raw) = (key.trim(), raw.trim());
        let value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(raw.to_string()));
        let mut root = toml::Table::try_from(self).expect("the config schema serialises to TOML");
        let mut parts: Vec<&str> = key.split('.').collect();
        let leaf = parts.pop().filter(|l| !l.is_empty() && !parts.is_empty());
        let leaf =
            leaf.ok_or_else(|| fail("the key must be SECTION.FIELD, e.g. mrn.iterations".into()))?;
        let mut table = &mut root;
        for (depth, section) in parts.iter().enumerate() {
            table = table
                .get_mut(*section)
                .and_then(toml::Value::as_table_mut)
                .ok_or_else(|| fail(format!("no section `{}`", parts[..=depth].join("."))))?;
        }
        if raw.is_empty() {
            table.remove(leaf);
        } else {
            table.insert(leaf.to_string(), value);
        }
        toml::Value::Table(root)
            .try_into()
            .map_err(|e: toml::de::Error| fail(e.message().trim().to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn configs_dir() -> PathBuf {
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs"))
    }

    /// The embedded preset is the file, and its shrunk form validates.
    #[test]
    fn embedded_synth_tiny_is_the_preset() {
        let file = MonoMrnConfig::load(&configs_dir().join("synth-tiny.toml")).unwrap();
        assert_eq!(MonoMrnConfig::synth_tiny(), file);
        MonoMrnConfig::synth_tiny().validate().unwrap();
        MonoMrnConfig::synth_tiny()
            .shrunk_for_tests()
            .validate()
            .unwrap();
    }

    /// Every shipped preset parses and validates.
    #[test]
    fn shipped_presets_load() {
        for name in [
            "nyu.toml",
            "kitti.toml",
            "nyu-paper.toml",
            "kitti-paper.toml",
            "synth-tiny.toml",
            "synth-tiny-rgb.toml",
            "synth-tiny-kitti.toml",
        ] {
            let path = configs_dir().join(name);
            let c = MonoMrnConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(
                MonoMrnConfig::from_toml_str(&c.to_toml_string()).unwrap(),
                c
            );
        }
    }

    /// Every optional key filled with the value in effect, so that configs can be compared by what they build.
    fn resolved(mut c: MonoMrnConfig) -> MonoMrnConfig {
        for key in OPTIONAL_KEYS {
            key.resolve_in(&mut c);
        }
        c
    }

    /// The keys of a config's TOML as `(section, key)`.
    fn keys_of(table: &toml::Table) -> Vec<(String, String)> {
        table
            .iter()
            .flat_map(|(section, t)| {
                t.as_table()
                    .into_iter()
                    .flat_map(|t| t.keys())
                    .map(move |k| (section.clone(), k.clone()))
            })
            .collect()
    }

    fn section_of<'a>(table: &'a mut toml::Table, section: &str) -> &'a mut toml::Table {
        table
            .get_mut(section)
            .and_then(toml::Value::as_table_mut)
            .expect("a section")
    }

    /// A config that omits every key the schema lets it omit builds what `configs/nyu.toml` builds: each key
    /// the preset sets and the schema does not require is found by removing it, and the config without all of
    /// them is compared with the preset key by key, on the values in effect.
    #[test]
    fn defaults_are_the_recommended_presets_values() {
        let text = std::fs::read_to_string(configs_dir().join("nyu.toml")).unwrap();
        let full: toml::Table = toml::from_str(&text).unwrap();
        let parses = |t: &toml::Table| toml::Value::Table(t.clone()).try_into::<MonoMrnConfig>();
        let optional: Vec<(String, String)> = keys_of(&full)
            .into_iter()
            .filter(|(section, key)| {
                let mut t = full.clone();
                section_of(&mut t, section).remove(key);
                parses(&t).is_ok()
            })
            .collect();
        let mut bare = full.clone();
        for (section, key) in &optional {
            section_of(&mut bare, section).remove(key);
        }
        let bare = parses(&bare).unwrap();
        bare.validate().unwrap();
        let preset = MonoMrnConfig::load(&configs_dir().join("nyu.toml")).unwrap();
        let (got, want) = (
            toml::Table::try_from(resolved(bare)).unwrap(),
            toml::Table::try_from(resolved(preset)).unwrap(),
        );
        for (section, key) in &optional {
            assert_eq!(
                got.get(section).and_then(|t| t.get(key)),
                want.get(section).and_then(|t| t.get(key)),
                "{section}.{key}: the default differs from configs/nyu.toml"
            );
        }
        assert_eq!(got, want);
        // The changed defaults are among the keys compared, so the comparison is not vacuous.
        for key in [
            "head",
            "coarse_gradient",
            "detach_input",
            "scal_outputs",
            "dap_front",
            "sequence_weighting",
            "mask_loss_steps",
            "momentum",
            "conv",
        ] {
            assert!(
                optional.iter().any(|(_, k)| k == key),
                "{key}: {optional:?}"
            );
        }
    }

    /// The paper's presets set every choice the paper prints, each key with a comment citing the paper or
    /// saying that it is silent, and every optional key that has an effect is set explicitly.
    #[test]
    fn paper_presets_set_every_printed_choice() {
        for (name, epochs) in [("nyu-paper.toml", 200), ("kitti-paper.toml", 30)] {
            let path = configs_dir().join(name);
            let c = MonoMrnConfig::load(&path).unwrap();
            assert_eq!(c.mrn.head, MrnHead::Shared, "{name}");
            assert_eq!(c.mrn.coarse_gradient, CoarseGradient::Flows);
            assert_eq!(c.train.sequence_weighting, SequenceWeighting::AsPrinted);
            assert_eq!(c.train.mask_loss_steps, Some(MaskLossSteps::AsPrinted));
            assert_eq!(c.train.scal_outputs, Some(ScalOutputs::Final));
            assert_eq!(c.projection.dap_front, Some(DapFront::AsPrinted));
            assert_eq!(c.mask.detach_input, Some(false));
            assert_eq!(c.mask.top_k, Some(TopK::Count(5)));
            assert_eq!((c.mask.threshold, c.mask.dropout), (0.6, 0.1));
            assert_eq!((c.train.gamma_ssc, c.train.gamma_mask), (0.8, Some(0.6)));
            assert_eq!((c.train.optimizer, c.train.lr), (OptimizerKind::Sgd, 0.1));
            assert_eq!((c.train.epochs, c.mrn.iterations), (epochs, 2));
            assert_eq!(
                (c.mrn.gru, c.mrn.conv, c.mrn.weights),
                (
                    GruKind::MaskedSparse,
                    Some(ConvKind::Mixed),
                    WeightSharing::Tied
                )
            );
            for key in OPTIONAL_KEYS {
                assert!(
                    key.no_effect_in(&c).is_some() || key.is_set_in(&c),
                    "{name} leaves {} to its default",
                    key.field
                );
            }
            let text = std::fs::read_to_string(&path).unwrap();
            for line in text
                .lines()
                .filter(|l| l.contains('=') && !l.starts_with('#'))
            {
                let comment = line.split_once('#').map_or("", |(_, c)| c);
                assert!(
                    ["Sec.", "Eq.", "Eqs.", "Table", "Fig.", "silent"]
                        .iter()
                        .any(|w| comment.contains(w)),
                    "{name}: `{line}` cites nothing"
                );
            }
        }
    }

    /// A key set where nothing reads it is refused naming the key, the shipped presets set none, and removing
    /// the key (an empty override) makes the config valid again.
    #[test]
    fn keys_without_effect_are_refused() {
        let nyu = MonoMrnConfig::load(&configs_dir().join("nyu.toml")).unwrap();
        for (overrides, field) in [
            (&["train.optimizer=adamw"][..], "train.momentum"),
            (&["mrn.gru=dense"][..], "mrn.conv"),
            (&["mrn.gru=standard", "mrn.conv="][..], "mrn.grow"),
            (&["mrn.conv=submanifold-only"][..], "mrn.grow"),
            (&["projection.mrn=sight"][..], "projection.dap_front"),
            (&["mask.init=false"][..], "mask.init_probability"),
            (&["mask.loss=false"][..], "mask.detach_input"),
            (
                &["mask.loss=false", "mask.detach_input="][..],
                "train.gamma_mask",
            ),
            (&["train.scal_loss=false"][..], "train.scal_outputs"),
            (&["train.frustum_size=4"][..], "train.frustum_size"),
            (&["mrn.iterations=0"][..], "mrn.conv"),
            (&["depth.camera_rays=true"][..], "depth.camera_rays"),
        ] {
            let c = nyu.with_overrides(overrides).unwrap();
            let e = c.validate().unwrap_err().to_string();
            assert!(
                e.starts_with(&format!("{field} has no effect")) && !e.contains('\n'),
                "{overrides:?}: {e}"
            );
            let unset = c.with_override(&format!("{field}=")).unwrap();
            assert!(
                unset
                    .validate()
                    .map_or_else(|e| !e.to_string().starts_with(field), |()| true),
                "{overrides:?}"
            );
        }
        let c = nyu
            .with_overrides(["train.optimizer=adamw", "train.momentum="])
            .unwrap();
        c.validate().unwrap();
        assert_eq!(c.clone().without_ineffective_keys(), c);
        let own = nyu.with_override("mrn.head=own").unwrap();
        assert!(
            own.validate()
                .unwrap_err()
                .to_string()
                .starts_with("mrn.coarse_gradient conflicts with mrn.head")
        );
    }

    /// The paper's NYU settings (Sec. 4.1, docs/design.md §4).
    #[test]
    fn nyu_preset_has_paper_settings() {
        let c = MonoMrnConfig::load(&configs_dir().join("nyu.toml")).unwrap();
        assert_eq!(c.grid.dims, [60, 36, 60]);
        assert_eq!(c.encoder.layers, [3, 4, 6, 3]);
        assert_eq!(
            (
                c.mrn.hidden_channels,
                c.mrn.input_channels,
                c.mrn.iterations
            ),
            (64, 192, 2)
        );
        assert_eq!(c.mask.threshold, 0.6);
        assert_eq!(c.mask.top_k, Some(TopK::Count(5)));
        assert_eq!(
            (c.train.lr, c.train.poly_power, c.train.momentum),
            (0.1, 0.9, Some(0.9))
        );
        assert_eq!(
            (c.train.weight_decay, c.train.epochs, c.train.seed),
            (5e-4, 200, 42)
        );
        let k = MonoMrnConfig::load(&configs_dir().join("kitti.toml")).unwrap();
        assert_eq!((k.grid.dims, k.grid.eval_upsample), ([128, 128, 16], 2));
        assert_eq!((k.dataset.image_size, k.train.epochs), ([1220, 370], 30));
    }

    /// Overrides reach nested fields, read enum names and numbers, and refuse keys and types the schema lacks.
    #[test]
    fn overrides_set_fields_and_refuse_bad_keys() {
        let base = MonoMrnConfig::load(&configs_dir().join("synth-tiny.toml")).unwrap();
        let c = base.with_override("mrn.iterations=3").unwrap();
        assert_eq!(c.mrn.iterations, 3);
        let c = c.with_override("projection.mrn = sight").unwrap();
        assert_eq!(c.projection.mrn, ProjectionKind::Sight);
        let c = c.with_override("mask.top_k={ count = 7 }").unwrap();
        assert_eq!(c.mask.top_k, Some(TopK::Count(7)));
        let c = c.with_override("mask.top_k=").unwrap();
        assert_eq!(c.mask.top_k, None, "an empty value unsets the key");
        let c = c.with_override("train.frustum_loss=true").unwrap();
        assert!(c.train.frustum_loss);
        assert_eq!(base.mrn.iterations, 2, "the base config is untouched");
        for (bad, says) in [
            ("mrn.iterations", "KEY=VALUE"),
            ("iterations=3", "SECTION.FIELD"),
            ("nope.iterations=3", "no section `nope`"),
            ("mrn.bogus=1", "bogus"),
            ("mrn.iterations=many", "iterations"),
            ("mrn.gru=sideways", "sideways"),
        ] {
            let e = base.with_override(bad).unwrap_err().to_string();
            assert!(e.contains(bad) && e.contains(says), "{bad}: {e}");
        }
    }

    /// Absurd sizes (the attack campaign's, and a feature map too big for the machine) are refused naming the
    /// field, before anything is allocated.
    #[test]
    fn absurd_sizes_are_refused() {
        let base = MonoMrnConfig::synth_tiny();
        for (bad, field) in [
            ("mrn.hidden_channels=100000000", "mrn.hidden_channels"),
            ("dataset.num_classes=1000000000", "dataset.num_classes"),
            (
                "dataset.image_size=[1000000, 1000000]",
                "dataset.image_size[0]",
            ),
            ("coarse.aic_kernels=[99999]", "coarse.aic_kernels"),
            ("encoder.layers=[100000, 1, 1, 1]", "encoder.layers[0]"),
            ("mrn.iterations=1000000000", "mrn.iterations"),
            ("train.frustum_size=100000000", "train.frustum_size"),
            ("train.epochs=4611686018427387904", "train.epochs"),
            ("grid.dims=[1024, 1024, 1024]", "grid.dims"),
            ("depth.carve_margin_m=-0.1", "depth.carve_margin_m"),
            ("depth.carve_margin_m=nan", "depth.carve_margin_m"),
            // Each size allowed, the feature map they make together is not (26 GB).
            (
                "grid.dims=[400, 400, 40];mrn.hidden_channels=512",
                "grid.dims",
            ),
        ] {
            let c = bad
                .split(';')
                .fold(base.clone(), |c, o| c.with_override(o).unwrap());
            let e = c.validate().unwrap_err().to_string();
            assert!(e.starts_with(field), "{bad}: {e}");
        }
        for preset in ["nyu.toml", "kitti.toml"] {
            MonoMrnConfig::load(&configs_dir().join(preset)).unwrap();
        }
    }

    /// A relative `encoder.pretrained` in a folder whose name is not UTF-8 is an error naming the config, not a
    /// panic when the config is later written as TOML.
    #[cfg(unix)]
    #[test]
    fn relative_weights_in_a_non_utf8_folder_are_refused() {
        use std::os::unix::ffi::OsStrExt;
        let dir = tempfile::tempdir().unwrap();
        let odd = dir.path().join(std::ffi::OsStr::from_bytes(b"cfg-\xff"));
        std::fs::create_dir(&odd).unwrap();
        let text = std::fs::read_to_string(configs_dir().join("synth-tiny.toml")).unwrap();
        let text = text.replace("[encoder]\n", "[encoder]\npretrained = \"resnet.pth\"\n");
        let path = odd.join("c.toml");
        std::fs::write(&path, text).unwrap();
        let e = MonoMrnConfig::load(&path).unwrap_err().to_string();
        assert!(e.contains("c.toml") && e.contains("not UTF-8"), "{e}");
    }

    /// A device named as the config is refused at once instead of read until memory runs out.
    #[cfg(unix)]
    #[test]
    fn special_files_are_not_configs() {
        let e = MonoMrnConfig::load(Path::new("/dev/zero")).unwrap_err();
        let cause = std::error::Error::source(&e)
            .map(|c| c.to_string())
            .unwrap_or_default();
        assert!(
            e.to_string().contains("/dev/zero") && cause.contains("not a regular file"),
            "{e}: {cause}"
        );
    }

    /// Bad values name their field.
    #[test]
    fn errors_name_the_field() {
        let text = std::fs::read_to_string(configs_dir().join("nyu.toml")).unwrap();
        let mut c = MonoMrnConfig::from_toml_str(&text).unwrap();
        c.mask.threshold = 1.5;
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .starts_with("mask.threshold = 1.5")
        );
        c.mask.threshold = 0.6;
        c.coarse.aic_kernels = vec![3, 4];
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("coarse.aic_kernels")
        );
        let bad = text.replace("iterations = 2", "iterations = \"two\"");
        assert!(
            MonoMrnConfig::from_toml_str(&bad)
                .unwrap_err()
                .to_string()
                .contains("iterations")
        );
        let unknown = text.replace("[mrn]", "[mrn]\nbogus = 1");
        assert!(
            MonoMrnConfig::from_toml_str(&unknown)
                .unwrap_err()
                .to_string()
                .contains("bogus")
        );
    }

    /// K = 5 as a count; 1% of NYU's 129,600 voxels = 1296; a tiny positive fraction gives at least 1.
    #[test]
    fn top_k_resolves() {
        assert_eq!(TopK::Count(5).resolve(129_600), 5);
        assert_eq!(TopK::Fraction(0.01).resolve(129_600), 1296);
        assert_eq!(TopK::Fraction(1e-9).resolve(100), 1);
        assert_eq!(TopK::Fraction(0.0).resolve(100), 0);
    }
}
