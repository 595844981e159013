//! The network: coarse MSSC stage and the Masked Recurrent Network (MonoMRN, arXiv:2507.17661, Sec. 3).
//!
//! Components, one file each (paper section in brackets): [`encoder`] (ResNet + light FPN decoder, [3.2]),
//! [`depth`] (depth head), [`depth_stage`] (the separately trained depth network), [`projection`] (surface /
//! sight / distance attention, [3.2], [3.3.2]), [`aic`] (AIC module and 3D channel attention, Sec. 6 of the
//! appendix), [`coarse`] (the coarse 3D network and MSSC head),
//! [`ms_gru`] (dense and masked-sparse GRU, [3.3.1]), [`mask_updater`] ([3.3.3]), [`mrn`] (the Masked Recurrent
//! Network that runs them, [3.3]), [`coarse_stage`] (the coarse stage that runs the first five, [3.2]),
//! [`network`] (the whole model: the coarse stage, then the MRN); [`io`] holds the batch and output types,
//! [`geometry`] builds a sample's geometry with ssc-core's vox2pix, [`conv`] routes every convolution to its
//! fastest path, [`cost`] counts parameters and MACs.

pub mod aic;
pub mod coarse;
pub mod coarse_stage;
pub mod conv;
pub mod cost;
pub mod depth;
pub mod depth_stage;
pub mod encoder;
pub mod geometry;
pub mod io;
pub mod mask_updater;
pub mod mrn;
pub mod ms_gru;
pub mod network;
pub mod projection;
pub mod resample;
pub mod weights;

pub use coarse_stage::{CoarseOutput, CoarseStage};
pub use geometry::{GeometryError, model_grid};
pub use io::{
    EMPTY_CHANNEL, LogitGrid, MonoMrnOutput, OCCUPIED_CHANNEL, SceneBatch, SceneGeometry,
};
pub use mrn::Mrn;
pub use network::{BatchError, ForwardOptions, MonoMrn};
