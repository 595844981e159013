//! Datasets and batching on the ssc-core readers: NYUv2 (SSCNet `.bin` + RGB + depth PNG) and SemanticKITTI
//! (`voxels/*.label`, `image_2`, `calib.txt`), MonoScene's augmentation, ImageNet normalisation, and a
//! prefetching loader that prepares the next batch on other threads while the model runs.
//!
//! Synthetic datasets (`monomrn synth`) are written in the real file formats and load through the same code.
//!
//! Randomness is explicit: the shuffle of epoch `e` and the augmentation of sample `i` in epoch
//! `e` come from `ChaCha8Rng` streams derived from `(seed, e, i)` ([`sample_rng`], [`epoch_order`]), so a run
//! is reproducible, independent of thread scheduling, and resumable mid-epoch.

mod augment;
mod dataset;
mod loader;

pub use augment::{
    COLOR_JITTER_STRENGTH, IMAGENET_MEAN, IMAGENET_STD, color_jitter, flip_horizontally,
    normalize_chw,
};
pub use dataset::{
    BadScene, BadScenes, DataError, ImageTransform, ImageTransformFn, Sample, SampleCamera, Split,
    SscDataset, add_skipped, dataset_digest,
};
pub use loader::{HostBatch, Prefetcher, epoch_order, sample_rng};
