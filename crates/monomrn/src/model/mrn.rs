//! The Masked Recurrent Network (MonoMRN Sec. 3.3, Fig. 2): from the coarse stage's `h0` and `m0` and the
//! projected image features, a sequence of MS-GRU steps `h_1..h_N`, each read out as `y_t` by an MSSC head, the
//! mask corrected after every step by the mask updating module.
//!
//! [`Mrn::forward`] reads as Sec. 3.3 does: the input `x` (the MRN's projection through an AIC module, computed
//! once and fed to every step, docs/design.md §4), the initial mask (Eq. 7, or the updater's argmax on `y0` without
//! mask initialisation), then per step the MS-GRU (Eqs. 1-4), the head, and the top-K mask update (Sec. 3.3.3).

use burn::prelude::*;

use super::aic::{BottleneckAic, BottleneckAicConfig};
use super::coarse::{MsscHead, MsscHeadConfig};
use super::coarse_stage::CoarseOutput;
use super::io::SceneGeometry;
use super::mask_updater::{
    MaskUpdater, MaskUpdaterConfig, argmax_mask, initial_mask, prior_corrected, update_mask,
};
use super::ms_gru::{GruStepCost, MsGru, MsGruConfig, StepOptions};
use super::projection::{DistanceAttentionProjection, sight_projection};
use crate::config::{
    CoarseGradient, InitProbability, MaskSection, MonoMrnConfig, MrnHead, MrnSection,
    ProjectionKind, WeightSharing,
};

/// What the MRN is built from and what its forward reads: the `[mrn]` and `[mask]` sections and the few facts
/// of the rest of the config they depend on.
#[derive(Debug, Clone)]
pub struct MrnSettings {
    /// `[mrn]`.
    pub mrn: MrnSection,
    /// `[mask]`.
    pub mask: MaskSection,
    /// The MRN's input projection (`projection.mrn`).
    pub projection: ProjectionKind,
    /// The distance attention of `projection.mrn = "distance-attention"`.
    pub distance_attention: DistanceAttentionProjection,
    /// Channels of the image features the projection lifts.
    pub feature_channels: usize,
    /// The AIC kernel lengths (`coarse.aic_kernels`, shared with the coarse 3D network).
    pub aic_kernels: Vec<usize>,
    /// Semantic classes of the head (and the updater's input).
    pub classes: usize,
    /// The CE class weights (for the prior-corrected mask initialisation).
    pub ce_class_weights: Vec<f32>,
}

impl MrnSettings {
    /// The MRN of a config; `None` for the coarse baseline (`mrn.iterations = 0`).
    pub fn from_config(config: &MonoMrnConfig) -> Option<Self> {
        (config.mrn.iterations > 0).then(|| Self {
            mrn: config.mrn.clone(),
            mask: config.mask.clone(),
            projection: config.projection.mrn,
            distance_attention: DistanceAttentionProjection {
                delta_m: config.depth.rms_error_m,
                front: config.projection.dap_front(),
            },
            feature_channels: config.encoder.feature_channels,
            aic_kernels: config.coarse.aic_kernels.clone(),
            classes: config.dataset.num_classes,
            ce_class_weights: config.ce_class_weights(),
        })
    }

    /// True when the mask updater runs at all (it produces the masks the mask loss supervises).
    pub fn mask_updater_runs(&self) -> bool {
        self.mask.update || !self.mask.init
    }

    /// Builds a randomly initialised MRN.
    pub fn init(&self, device: &Device) -> Mrn {
        let m = &self.mrn;
        let cells = match m.weights {
            WeightSharing::Tied => 1,
            WeightSharing::Untied => m.iterations,
        };
        Mrn {
            input: BottleneckAicConfig::new(
                self.feature_channels,
                m.input_bottleneck_channels,
                m.input_channels,
                self.aic_kernels.clone(),
            )
            .init(device),
            grus: (0..cells)
                .map(|_| MsGruConfig::new(m.hidden_channels, m.input_channels).init(device))
                .collect(),
            head: {
                let head = MsscHeadConfig::new(m.hidden_channels, self.classes);
                match m.head {
                    MrnHead::Shared => None,
                    MrnHead::Own => Some(ReadoutHead::Own(head.init(device))),
                    MrnHead::Corrected => {
                        Some(ReadoutHead::Corrected(head.init_zero_classifier(device)))
                    }
                }
            },
            mask_updater: self.mask_updater_runs().then(|| {
                MaskUpdaterConfig::new(self.classes, self.mask.hidden_channels)
                    .with_dropout(self.mask.dropout)
                    .init(device)
            }),
            settings: self.clone(),
        }
    }
}

/// What the MRN produces (the coarse baseline's: nothing but `m0`).
#[derive(Debug, Clone, Default)]
pub struct MrnOutput {
    /// `y_1..y_N` at the model grid.
    pub logits: Vec<Tensor<5>>,
    /// The mask updater's two-class logits, one per run (on `y0` without mask initialisation, then after every
    /// step).
    pub mask_logits: Vec<Tensor<5>>,
    /// `m_0..m_N`: the mask each step ran on, then the final one.
    pub masks: Vec<Tensor<5, Bool>>,
    /// Per step: active voxels, candidate outputs and MACs of the masks that ran.
    pub gru_steps: Vec<GruStepCost>,
}

impl MrnOutput {
    /// What the coarse baseline (`mrn.iterations = 0`) has in place of the MRN's refinement: no `y_t`, and
    /// `m0` from `y0` (Eq. 5), reported as the mask the MRN would have started from.
    pub fn coarse_only(y0: &Tensor<5>, threshold: f32) -> Self {
        Self {
            masks: vec![initial_mask(y0.clone().detach(), threshold)],
            ..Self::default()
        }
    }
}

/// The MRN's own head (`mrn.head = "own"` or `"corrected"`), named for how it reads `h_t` out: each variant
/// holds the head that reading needs, so a model cannot ask for a head it was built without (with
/// `"shared"` the MRN has none and the coarse stage's head reads every `h_t`).
#[derive(Module, Debug)]
pub enum ReadoutHead {
    /// `y_t = own(h_t)`.
    Own(MsscHead),
    /// `y_t = shared(h_t) + correction(h_t)`; the correction's classifier starts at zero.
    Corrected(MsscHead),
}

/// The Masked Recurrent Network.
#[derive(Module, Debug)]
pub struct Mrn {
    /// The bottleneck AIC module that turns the projection into `x`.
    pub input: BottleneckAic,
    /// GRU cells: one when tied, one per iteration when untied.
    pub grus: Vec<MsGru>,
    /// The MRN's own MSSC head (`mrn.head = "own"`), or its correction of the shared one (`"corrected"`);
    /// `None` when the coarse head alone reads every `h_t` (`"shared"`).
    pub head: Option<ReadoutHead>,
    /// The mask updating module (when [`MrnSettings::mask_updater_runs`]).
    pub mask_updater: Option<MaskUpdater>,
    /// What forward reads.
    #[module(skip)]
    pub settings: MrnSettings,
}

impl Mrn {
    /// Runs the recurrence. `coarse_head` is the coarse stage's MSSC head (used for every `y_t` with
    /// `mrn.head = "shared"`); `given_mask` replaces the predicted `m0` (`[b, 1, X, Y, Z]`, an oracle mask).
    ///
    /// # Panics
    /// If `given_mask` has the wrong shape, or a rulebook cannot be built (more than 2^32 pairs).
    pub fn forward(
        &self,
        coarse: CoarseOutput,
        geometry: &[SceneGeometry],
        coarse_head: &MsscHead,
        given_mask: Option<Tensor<5, Bool>>,
    ) -> MrnOutput {
        let s = &self.settings;
        let CoarseOutput {
            features,
            stride,
            depth_m,
            x_surface,
            h0,
            y0,
            ..
        } = coarse;
        // With `coarse_gradient = "stopped"` or `"mrn-only"` the MRN's losses end here (and at the shared head).
        let (features, depth_m, x_surface, h0) = match s.mrn.coarse_gradient {
            CoarseGradient::Flows => (features, depth_m, x_surface, h0),
            CoarseGradient::Stopped | CoarseGradient::MrnOnly => (
                features.detach(),
                depth_m.detach(),
                x_surface.detach(),
                h0.detach(),
            ),
        };
        let projected = match s.projection {
            ProjectionKind::Surface => x_surface,
            ProjectionKind::Sight => sight_projection(features, stride, geometry),
            ProjectionKind::DistanceAttention => s
                .distance_attention
                .forward(features, stride, depth_m, geometry),
        };
        let x = self.input.forward(projected);

        let updater_input = |y: Tensor<5>| if s.mask.detach_input() { y.detach() } else { y };
        let mut mask_logits = Vec::new();
        let mut mask = match given_mask {
            Some(m0) => {
                let [b, _, gx, gy, gz] = y0.dims();
                assert_eq!(m0.dims(), [b, 1, gx, gy, gz], "initial mask shape");
                m0
            }
            None if s.mask.init => {
                let y0 = y0.detach();
                let y0 = match s.mask.init_probability() {
                    InitProbability::AsTrained => y0,
                    InitProbability::PriorCorrected => prior_corrected(y0, &s.ce_class_weights),
                };
                initial_mask(y0, s.mask.threshold)
            }
            None => {
                let ml = self.updater().forward(updater_input(y0));
                let m = argmax_mask(ml.clone().detach());
                mask_logits.push(ml);
                m
            }
        };
        let mut masks = vec![mask.clone()];
        let k = s.mask.top_k().resolve(geometry[0].num_voxels());
        let options = StepOptions {
            gru: s.mrn.gru,
            conv: s.mrn.conv(),
            grow: s.mrn.grow(),
        };
        // With `coarse_gradient = "mrn-only"` a shared head reads `h_t` with its weights out of the MRN's graph.
        let frozen_head;
        let shared = if s.mrn.coarse_gradient == CoarseGradient::MrnOnly {
            frozen_head = coarse_head.clone().no_grad();
            &frozen_head
        } else {
            coarse_head
        };
        let read_out = |h: Tensor<5>| match &self.head {
            None => shared.forward(h),
            Some(ReadoutHead::Own(own)) => own.forward(h),
            Some(ReadoutHead::Corrected(correction)) => {
                shared.forward(h.clone()) + correction.forward(h)
            }
        };
        let mut h = h0;
        let mut logits = Vec::new();
        let mut gru_steps = Vec::new();
        for t in 0..s.mrn.iterations {
            let gru = &self.grus[t.min(self.grus.len() - 1)];
            let started = std::time::Instant::now();
            let (h_t, mut stats) = gru.forward(x.clone(), h, mask.clone(), options);
            stats.elapsed = started.elapsed();
            gru_steps.push(stats);
            h = h_t;
            let y_t = read_out(h.clone());
            if let Some(updater) = &self.mask_updater {
                let ml = updater.forward(updater_input(y_t.clone()));
                if s.mask.update {
                    mask = update_mask(mask, ml.clone(), k).0;
                }
                mask_logits.push(ml);
            }
            masks.push(mask.clone());
            logits.push(y_t);
        }
        MrnOutput {
            logits,
            mask_logits,
            masks,
            gru_steps,
        }
    }

    fn updater(&self) -> &MaskUpdater {
        self.mask_updater
            .as_ref()
            .expect("the mask updater exists whenever mask.init = false")
    }
}
