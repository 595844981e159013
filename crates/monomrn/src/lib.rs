//! MonoMRN (ICCV 2025, arXiv:2507.17661): monocular semantic scene completion with a Masked Recurrent Network.
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod ablation;
pub mod compute;
pub mod config;
pub mod data;
pub mod infer;
pub mod loss;
pub mod mask_stats;
pub mod model;
pub mod predict;
pub mod train;
