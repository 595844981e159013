//! Batching and prefetching: a background thread prepares the next batch (its samples in parallel on rayon)
//! while the caller runs the model on the current one.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, RecvTimeoutError, sync_channel};
use std::thread::JoinHandle;
use std::time::Duration;

use burn::prelude::*;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::dataset::{DataError, Sample, SscDataset};
use crate::loss::{FrustumSample, FrustumTarget, LossError};
use crate::model::{SceneBatch, SceneGeometry};

/// Stream id reserved for the shuffle of an epoch; sample streams use `index + 1`.
const SHUFFLE_STREAM: u64 = 0;

/// The augmentation stream of sample `index` in `epoch`: ChaCha8 seeded with `seed`, on stream
/// `(epoch << 32) | (index + 1)`. Independent of the order in which samples are loaded.
pub fn sample_rng(seed: u64, epoch: u64, index: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream((epoch << 32) | (index as u64 + 1));
    rng
}

/// The sample order of `epoch`: `0..n`, shuffled (when `shuffle`) by the stream `(epoch << 32) | 0`.
pub fn epoch_order(n: usize, seed: u64, epoch: u64, shuffle: bool) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    if shuffle {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream((epoch << 32) | SHUFFLE_STREAM);
        order.shuffle(&mut rng);
    }
    order
}

/// A collated batch on the host, ready to become tensors.
#[derive(Debug, Clone)]
pub struct HostBatch {
    /// Sample names, in batch order.
    pub names: Vec<String>,
    /// `[batch, 3, H, W]` flattened.
    pub images: Vec<f32>,
    /// `[batch, H, W]` flattened, when every sample has depth.
    pub depth_m: Option<Vec<f32>>,
    /// Labels `[batch, X, Y, Z]` flattened (evaluation grid).
    pub labels: Vec<u8>,
    /// `[batch, X, Y, Z]` of `labels`.
    pub label_dims: [usize; 4],
    /// Geometry per sample.
    pub geometry: Vec<SceneGeometry>,
    /// `[width, height]`.
    pub image_size: [usize; 2],
    /// Unflipped evaluation-grid geometry per sample ([`Sample::frustum_geometry`]), when every sample has it.
    pub frustum_geometry: Option<Vec<SceneGeometry>>,
}

impl HostBatch {
    /// Concatenates samples (all with the same image size and grid).
    ///
    /// # Panics
    /// If `samples` is empty.
    pub fn collate(samples: Vec<Sample>, eval_dims: [usize; 3]) -> Self {
        assert!(!samples.is_empty(), "a batch needs at least one sample");
        let image_size = samples[0].geometry.image_size;
        let all_depth = samples.iter().all(|s| s.depth_m.is_some());
        let mut out = HostBatch {
            names: Vec::with_capacity(samples.len()),
            images: Vec::new(),
            depth_m: all_depth.then(Vec::new),
            labels: Vec::new(),
            label_dims: [samples.len(), eval_dims[0], eval_dims[1], eval_dims[2]],
            geometry: Vec::with_capacity(samples.len()),
            image_size,
            frustum_geometry: samples
                .iter()
                .all(|s| s.frustum_geometry.is_some())
                .then(Vec::new),
        };
        for s in samples {
            out.names.push(s.name);
            out.images.extend_from_slice(&s.image_chw);
            if let (Some(all), Some(d)) = (out.depth_m.as_mut(), s.depth_m) {
                all.extend_from_slice(&d);
            }
            out.labels.extend_from_slice(&s.labels);
            out.geometry.push(s.geometry);
            if let (Some(all), Some(g)) = (out.frustum_geometry.as_mut(), s.frustum_geometry) {
                all.push(g);
            }
        }
        out
    }

    /// The frustum-loss target of the batch (`S = frustum_size`), when its samples carry
    /// [`Sample::frustum_geometry`].
    ///
    /// # Errors
    /// [`LossError`] from [`FrustumTarget::from_samples`].
    pub fn frustum_target(
        &self,
        frustum_size: usize,
        num_classes: usize,
        device: &Device,
    ) -> Option<Result<FrustumTarget, LossError>> {
        let geometry = self.frustum_geometry.as_ref()?;
        let per_sample = self.labels.len() / self.len().max(1);
        let samples: Vec<FrustumSample<'_>> = geometry
            .iter()
            .zip(self.labels.chunks(per_sample.max(1)))
            .map(|(g, labels)| FrustumSample {
                pixel_u: &g.voxel_u,
                pixel_v: &g.voxel_v,
                depth_m: &g.voxel_depth_m,
                labels,
            })
            .collect();
        Some(FrustumTarget::from_samples(
            &samples,
            self.image_size,
            frustum_size,
            num_classes,
            device,
        ))
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// Whether the batch is empty (never, for a collated batch).
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// The network input on `device`.
    pub fn to_scene_batch(&self, device: &Device) -> SceneBatch {
        let [w, h] = self.image_size;
        let b = self.len();
        SceneBatch {
            image: Tensor::from_data(TensorData::new(self.images.clone(), [b, 3, h, w]), device),
            depth_m: self
                .depth_m
                .as_ref()
                .map(|d| Tensor::from_data(TensorData::new(d.clone(), [b, h, w]), device)),
            geometry: self.geometry.clone(),
        }
    }
}

/// Loads the samples of `indices` in parallel and collates them.
///
/// # Errors
/// The first sample error.
pub fn load_batch(
    dataset: &SscDataset,
    indices: &[usize],
    augment: Option<(u64, u64)>,
    eval_dims: [usize; 3],
) -> Result<HostBatch, DataError> {
    let samples = indices
        .par_iter()
        .map(|&i| {
            let mut rng = augment.map(|(seed, epoch)| sample_rng(seed, epoch, i));
            dataset.load(i, rng.as_mut())
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(HostBatch::collate(samples, eval_dims))
}

/// Iterates over batches, loading batch `k + 1` on a background thread while batch `k` is in use.
///
/// Dropping the prefetcher stops the thread after at most one more batch.
pub struct Prefetcher {
    rx: Option<Receiver<Result<HostBatch, DataError>>>,
    handle: Option<JoinHandle<()>>,
}

impl Prefetcher {
    /// Starts loading `batches` (lists of sample indices) of `dataset`; `augment = Some((seed, epoch))`
    /// enables the training augmentation with the streams of [`sample_rng`].
    pub fn new(
        dataset: Arc<SscDataset>,
        batches: Vec<Vec<usize>>,
        augment: Option<(u64, u64)>,
        eval_dims: [usize; 3],
    ) -> Self {
        let (tx, rx) = sync_channel(1);
        let handle = std::thread::spawn(move || {
            for indices in batches {
                let batch = load_batch(&dataset, &indices, augment, eval_dims);
                let failed = batch.is_err();
                if tx.send(batch).is_err() || failed {
                    return;
                }
            }
        });
        Self {
            rx: Some(rx),
            handle: Some(handle),
        }
    }
}

impl Iterator for Prefetcher {
    type Item = Result<HostBatch, DataError>;

    fn next(&mut self) -> Option<Self::Item> {
        let rx = self.rx.as_ref()?;
        loop {
            match rx.recv_timeout(POLL_WHILE_LOADING) {
                Ok(batch) => return Some(batch),
                Err(RecvTimeoutError::Disconnected) => return None,
                // The loading thread's samples are jobs on rayon's pool. The commands run on one of its
                // workers (the CLI's `on_a_pool_worker`), so a worker that only slept here would leave a
                // one-thread pool (`RAYON_NUM_THREADS=1`) nobody to run them: it runs them itself.
                Err(RecvTimeoutError::Timeout) => {
                    while rayon::yield_now() == Some(rayon::Yield::Executed) {}
                }
            }
        }
    }
}

/// How long [`Prefetcher::next`] waits for the loading thread before it helps with the pool's queued jobs.
const POLL_WHILE_LOADING: Duration = Duration::from_millis(1);

impl Drop for Prefetcher {
    fn drop(&mut self) {
        // Close the channel first so a worker blocked in `send` returns, then wait for it.
        self.rx.take();
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn streams_are_independent_and_reproducible() {
        let a: u64 = sample_rng(1, 0, 0).random();
        assert_eq!(a, sample_rng(1, 0, 0).random::<u64>());
        assert_ne!(a, sample_rng(1, 0, 1).random::<u64>());
        assert_ne!(a, sample_rng(1, 1, 0).random::<u64>());
        assert_ne!(a, sample_rng(2, 0, 0).random::<u64>());
    }

    #[test]
    fn epoch_order_is_a_seeded_permutation() {
        let o = epoch_order(50, 7, 3, true);
        let mut sorted = o.clone();
        sorted.sort();
        assert_eq!(sorted, (0..50).collect::<Vec<_>>());
        assert_eq!(o, epoch_order(50, 7, 3, true));
        assert_ne!(o, epoch_order(50, 7, 4, true));
        assert_eq!(epoch_order(5, 7, 3, false), vec![0, 1, 2, 3, 4]);
    }
}
