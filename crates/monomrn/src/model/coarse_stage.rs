//! The coarse MSSC stage (MonoMRN Sec. 3.2, the left half of Fig. 2) in one type: image encoder, depth, surface
//! projection, coarse 3D network and MSSC head, from an image to `h0` and `y0`.
//!
//! [`CoarseStage::forward`] reads in the paper's order: 2D features, the depth the projections use (the depth
//! head's prediction with `depth.source = "head"`, the frozen depth stage's with `"stage"`, else the batch's
//! depth map), the surface projection of the
//! features into the grid, the 3D network to `h0`, the head to `y0`. Everything the Masked Recurrent Network
//! ([`super::mrn`], Sec. 3.3) reads of this stage travels in one [`CoarseOutput`].

use burn::prelude::*;

use super::coarse::{CoarseMssc, CoarseMsscConfig, MsscHead, MsscHeadConfig};
use super::depth::{DepthHead, DepthHeadConfig};
use super::depth_stage::DepthStage;
use super::encoder::ImageEncoder;
use super::io::SceneBatch;
use super::projection::surface_projection;
use crate::config::{DepthSource, MonoMrnConfig};

/// The coarse MSSC stage.
#[derive(Module, Debug)]
pub struct CoarseStage {
    /// ResNet + FPN.
    pub encoder: ImageEncoder,
    /// Depth head (`depth.source = "head"`).
    pub depth_head: Option<DepthHead>,
    /// The depth network trained alone and frozen here (`depth.source = "stage"`).
    pub depth_stage: Option<DepthStage>,
    /// Coarse 3D network, surface projection to `h0`.
    pub net: CoarseMssc,
    /// MSSC head of `y0` (and of every `y_t` unless `mrn.head = "own"`).
    pub head: MsscHead,
}

/// What the coarse stage computes: `y0` and everything the MRN reads.
#[derive(Debug, Clone)]
pub struct CoarseOutput {
    /// The image features, `[b, C, h, w]`, at output stride `stride`.
    pub features: Tensor<4>,
    /// Image pixels per feature cell.
    pub stride: usize,
    /// The depth map the projections use, `[b, H, W]` (metres).
    pub depth_m: Tensor<3>,
    /// Where `depth_m` came from: the batch's map (`File`), the depth head (`Head`, then
    /// [`crate::loss::depth_loss`] trains it) or the frozen depth stage (`Stage`, no gradient).
    pub depth_source: DepthSource,
    /// The surface projection the coarse 3D network read, `[b, C, X, Y, Z]`.
    pub x_surface: Tensor<5>,
    /// The coarse hidden state, `[b, hidden, X, Y, Z]`.
    pub h0: Tensor<5>,
    /// The coarse prediction, `[b, classes, X, Y, Z]` (model grid).
    pub y0: Tensor<5>,
}

impl CoarseStage {
    /// Builds a randomly initialised stage. Call `config.validate()` first.
    pub fn init(config: &MonoMrnConfig, device: &Device) -> Self {
        let f = config.encoder.feature_channels;
        let hidden = config.mrn.hidden_channels;
        Self {
            encoder: config.encoder.init(device),
            depth_head: (config.depth.source == DepthSource::Head)
                .then(|| DepthHeadConfig::new(f, config.depth.max_depth_m).init(device)),
            depth_stage: match (&config.depth.encoder, config.depth.source) {
                (Some(e), DepthSource::Stage) => Some(DepthStage::init(
                    e,
                    config.depth.max_depth_m,
                    config.dataset.kind,
                    config.dataset.image_size[0],
                    config.depth.camera_rays,
                    device,
                )),
                _ => None,
            },
            net: CoarseMsscConfig {
                net: config.coarse.clone(),
                input_channels: f,
                hidden_channels: hidden,
            }
            .init(device),
            head: MsscHeadConfig::new(hidden, config.dataset.num_classes).init(device),
        }
    }

    /// Image to `y0`.
    ///
    /// # Panics
    /// If the batch has no depth map and the stage predicts no depth
    /// ([`super::MonoMrn::check_batch`] reports it first).
    pub fn forward(&self, batch: &SceneBatch) -> CoarseOutput {
        let features = self.encoder.forward(batch.image.clone());
        let stride = self.encoder.output_stride();
        let (depth_m, depth_source) = self.depth(features.clone(), batch);
        let x_surface = surface_projection(
            features.clone(),
            stride,
            &depth_m.clone().detach(),
            &batch.geometry,
        );
        let h0 = self.net.forward(x_surface.clone());
        let y0 = self.head.forward(h0.clone());
        CoarseOutput {
            features,
            stride,
            depth_m,
            depth_source,
            x_surface,
            h0,
            y0,
        }
    }

    /// The depth the projections use, `[b, H, W]` metres, and where it came from.
    fn depth(&self, features: Tensor<4>, batch: &SceneBatch) -> (Tensor<3>, DepthSource) {
        match (&self.depth_head, &self.depth_stage) {
            (Some(head), _) => {
                let [_, _, ih, iw] = batch.image.dims();
                (head.forward(features, [ih, iw]), DepthSource::Head)
            }
            // Detached: the scene losses do not reach the stage, which `train-depth` trained alone.
            (None, Some(stage)) => (
                stage.forward(batch.image.clone(), &batch.geometry).detach(),
                DepthSource::Stage,
            ),
            (None, None) => (
                batch.depth_m.clone().expect("checked: depth present"),
                DepthSource::File,
            ),
        }
    }
}
