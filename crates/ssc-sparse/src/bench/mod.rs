//! The sparse-convolution benchmark suite behind `monomrn bench sparse` and the criterion bench:
//! the scenes ([`cases`]) and the measurements ([`measure`](mod@measure)), sparse against Burn's dense
//! `conv3d` on the same grid, in the same run.

pub mod cases;
pub mod measure;

pub use cases::Case;
pub use measure::{CaseReport, ConvTiming, DenseTiming, MeasureOptions, measure, wait};
