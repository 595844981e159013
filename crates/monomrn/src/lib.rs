//! MonoMRN (ICCV 2025, arXiv:2507.17661): monocular semantic scene completion with a Masked Recurrent Network.
//!
//! From one RGB image, its depth and its camera, [`model::MonoMrn`] predicts a voxel grid in which every voxel
//! is empty or holds a semantic class, the parts the camera cannot see included. The network is the paper's
//! Fig. 2 in two stages: [`model::CoarseStage`] (Sec. 3.2: image encoder, depth, surface projection, coarse 3D
//! network and head, to `y0`) then [`model::Mrn`] (Sec. 3.3: the Masked Recurrent Network, whose masked-sparse
//! GRU refines `y0` into `y1..yN` on the voxels of a mask it updates after every step).
//!
//! - [`config`]: the TOML config (`configs/*.toml`), one section per component, validated on loading.
//! - [`model`]: the network, one file per component, and its inputs and outputs ([`model::SceneBatch`],
//!   [`model::MonoMrnOutput`]).
//! - [`loss`]: the training objective (CE, scene-class affinity, frustum proportion, the sequence losses).
//! - [`data`]: NYUv2 and SemanticKITTI readers, augmentation and a prefetching loader.
//! - [`train`]: the training loop, checkpoints (with their version upgrades) and evaluation.
//! - [`infer`] and [`predict`]: a trained model on one user image, or over a whole split.
//! - [`mask_report`]: what the masks of the MRN covered and cost at run time; [`ablation`]: the paper's
//!   ablation study as data; [`compute`]: the one place a device is opened.
//!
//! # Example: one forward pass of the synth-tiny preset
//! ```
//! use burn::prelude::*;
//! use burn::tensor::Distribution;
//! use monomrn::config::MonoMrnConfig;
//! use monomrn::model::geometry::standard_geometry;
//! use monomrn::model::{ForwardOptions, MonoMrn, SceneBatch};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let device = Device::flex();
//! // configs/synth-tiny.toml (embedded), shrunk to 80x60 images and a 15x9x15 grid.
//! let config = MonoMrnConfig::synth_tiny().shrunk_for_tests();
//! config.validate()?;
//! let model = MonoMrn::init(&config, &device);
//!
//! // One image with a wall 3 m away, seen by the dataset's standard camera.
//! let [w, h] = config.dataset.image_size;
//! let batch = SceneBatch {
//!     image: Tensor::<4>::random([1, 3, h, w], Distribution::Normal(0.0, 1.0), &device),
//!     depth_m: Some(Tensor::<3>::full([1, h, w], 3.0, &device)),
//!     geometry: vec![standard_geometry(&config)?],
//! };
//! model.check_batch(&batch)?;
//! let out = model.forward(&batch, ForwardOptions::default());
//!
//! // y0 (coarse) and one y_t per MRN iteration, on the evaluation grid; m0..mN on the model grid.
//! let [gx, gy, gz] = config.grid.dims;
//! let f = config.grid.eval_upsample;
//! assert_eq!(out.logits.len(), 1 + config.mrn.iterations);
//! assert_eq!(
//!     out.final_logits().dims(),
//!     [1, config.dataset.num_classes, f * gx, f * gy, f * gz]
//! );
//! assert_eq!(out.masks[0].dims(), [1, 1, gx, gy, gz]);
//! assert_eq!(out.gru_steps.len(), config.mrn.iterations);
//! # Ok(())
//! # }
//! ```
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod ablation;
pub mod compute;
pub mod config;
pub mod data;
pub mod infer;
pub mod loss;
pub mod mask_report;
/// The former name of [`mask_report`], kept while callers move to it.
#[doc(hidden)]
pub use mask_report as mask_stats;
pub mod model;
pub mod predict;
pub mod train;
