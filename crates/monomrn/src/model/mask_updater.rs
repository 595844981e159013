//! Mask initialisation and the Mask Updating Module (MonoMRN Sec. 3.3.3, Eq. 7, Fig. 4; the mask of Eq. 5).
//!
//! The updater reads the MSSC head's logits (not the hidden state, to keep the mask and MSSC tasks apart, as the
//! paper says): 3x3x3 conv, 2x average pooling (the paper's "GAP ... to downsample the feature map two times"),
//! dropout 0.1, 3x3x3 conv to two channels {occupied, empty}, nearest upsampling back to the grid; the softmax
//! over the two gives `m_o` and `m_e`. The update adds the top-K most-occupied voxels outside the mask and
//! removes the top-K most-empty voxels inside it.
//!
//! Departure, with reason: a voxel is only added when `m_o > 0.5` and only removed when `m_e > 0.5`. With K a
//! fraction of the grid, a pure top-K would otherwise add voxels the updater itself calls empty (and remove
//! voxels it calls occupied) whenever fewer than K candidates exist; with the paper's K = 5 the guard rarely binds.

use burn::nn::conv::{Conv3d, Conv3dConfig};
use burn::nn::{Dropout, DropoutConfig, PaddingConfig3d};
use burn::prelude::*;
use burn::tensor::activation::{relu, softmax};

use super::conv::conv3d;
use super::io::{EMPTY_CHANNEL, OCCUPIED_CHANNEL};
use super::resample::{avg_pool2x, upsample_nearest2x};

/// Channels of the updater's output ({occupied, empty}).
const MASK_CLASSES: usize = 2;

/// The mask updating module.
#[derive(Module, Debug)]
pub struct MaskUpdater {
    /// 3x3x3 conv, classes -> hidden.
    pub conv1: Conv3d,
    /// Dropout after the pooling.
    pub dropout: Dropout,
    /// 3x3x3 conv, hidden -> 2.
    pub conv2: Conv3d,
}

/// A [`MaskUpdater`] reading `classes` logits, with `hidden` channels.
#[derive(Config, Debug)]
pub struct MaskUpdaterConfig {
    /// Channels of the logits it reads.
    pub classes: usize,
    /// Channels of its first conv.
    pub hidden: usize,
    /// Dropout probability after the pooling (paper: 0.1).
    #[config(default = 0.1)]
    pub dropout: f64,
}

impl MaskUpdaterConfig {
    /// A randomly initialised updater.
    pub fn init(&self, device: &Device) -> MaskUpdater {
        let (classes, hidden) = (self.classes, self.hidden);
        let conv = |a, b| {
            Conv3dConfig::new([a, b], [3, 3, 3])
                .with_padding(PaddingConfig3d::Explicit(1, 1, 1))
                .init(device)
        };
        MaskUpdater {
            conv1: conv(classes, hidden),
            dropout: DropoutConfig::new(self.dropout).init(),
            conv2: conv(hidden, MASK_CLASSES),
        }
    }
}

impl MaskUpdater {
    /// Two-class logits at the grid resolution.
    ///
    /// # Shapes
    /// `logits`: `[b, classes, X, Y, Z]` -> `[b, 2, X, Y, Z]` (channel [`OCCUPIED_CHANNEL`], [`EMPTY_CHANNEL`]).
    pub fn forward(&self, logits: Tensor<5>) -> Tensor<5> {
        let [_, _, x, y, z] = logits.dims();
        let f = relu(conv3d(&self.conv1, logits));
        let f = self.dropout.forward(avg_pool2x(f));
        let m = conv3d(&self.conv2, f);
        upsample_nearest2x(m)
            .narrow(2, 0, x)
            .narrow(3, 0, y)
            .narrow(4, 0, z)
    }
}

/// `logits - ln w`, channel by channel: the logits of the unweighted class posterior when `logits` were
/// trained with a CE whose class `c` weighs `w_c` (its optimum is `p_c ∝ w_c π_c`).
///
/// # Shapes
/// `logits`: `[b, classes, X, Y, Z]`, `class_weights`: `classes` positive weights -> like `logits`.
pub fn prior_corrected(logits: Tensor<5>, class_weights: &[f32]) -> Tensor<5> {
    let c = class_weights.len();
    let log_w: Vec<f32> = class_weights.iter().map(|w| w.ln()).collect();
    let log_w = Tensor::<1>::from_data(TensorData::new(log_w, [c]), &logits.device());
    logits - log_w.reshape([1, c, 1, 1, 1])
}

/// m0 = [1 - P(y = 0) >= threshold] (Eq. 7).
///
/// # Shapes
/// `logits`: `[b, classes, X, Y, Z]` -> `[b, 1, X, Y, Z]`.
pub fn initial_mask(logits: Tensor<5>, threshold: f32) -> Tensor<5, Bool> {
    let p_empty = softmax(logits, 1).narrow(1, 0, 1);
    p_empty.lower_equal_elem(1.0 - threshold)
}

/// The updater's own mask: occupied where `m_o > m_e` (used as m0 without mask initialisation).
///
/// # Shapes
/// `mask_logits`: `[b, 2, X, Y, Z]` -> `[b, 1, X, Y, Z]`.
pub fn argmax_mask(mask_logits: Tensor<5>) -> Tensor<5, Bool> {
    let occ = mask_logits.clone().narrow(1, OCCUPIED_CHANNEL, 1);
    let emp = mask_logits.narrow(1, EMPTY_CHANNEL, 1);
    occ.greater(emp)
}

/// How many voxels an update added and removed, per sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UpdateCounts {
    /// Voxels that entered the mask.
    pub added: usize,
    /// Voxels that left the mask.
    pub removed: usize,
}

/// Indices of the (at most) `k` largest `score`s among `candidates`, ties to the lower index.
fn top_k(scores: &[f32], candidates: impl Iterator<Item = usize>, k: usize) -> Vec<usize> {
    let mut c: Vec<usize> = candidates.collect();
    let cmp = |a: &usize, b: &usize| scores[*b].total_cmp(&scores[*a]).then(a.cmp(b));
    if c.len() > k {
        c.select_nth_unstable_by(k, cmp);
        c.truncate(k);
    }
    c
}

/// The top-K update of one sample on host data: `m_o[i]`, `m_e[i]` the updater's probabilities, `mask` the
/// previous mask (changed in place).
pub fn update_mask_host(mask: &mut [bool], m_o: &[f32], m_e: &[f32], k: usize) -> UpdateCounts {
    let add = top_k(
        m_o,
        (0..mask.len()).filter(|&i| !mask[i] && m_o[i] > 0.5),
        k,
    );
    let remove = top_k(m_e, (0..mask.len()).filter(|&i| mask[i] && m_e[i] > 0.5), k);
    for &i in &add {
        mask[i] = true;
    }
    for &i in &remove {
        mask[i] = false;
    }
    UpdateCounts {
        added: add.len(),
        removed: remove.len(),
    }
}

/// The top-K update of a batch: add the `k` most-occupied voxels outside `mask`, remove the `k` most-empty inside.
/// Masks are not differentiable, so this runs on the host (exact, deterministic ties).
///
/// # Shapes
/// `mask`: `[b, 1, X, Y, Z]`, `mask_logits`: `[b, 2, X, Y, Z]` -> (`[b, 1, X, Y, Z]`, counts per sample).
pub fn update_mask(
    mask: Tensor<5, Bool>,
    mask_logits: Tensor<5>,
    k: usize,
) -> (Tensor<5, Bool>, Vec<UpdateCounts>) {
    let dims = mask.dims();
    let [b, _, x, y, z] = dims;
    let n = x * y * z;
    let device = mask.device();
    let p = softmax(mask_logits.detach(), 1);
    let p = p
        .to_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("f32 probabilities");
    let mut m = ssc_sparse::host_bools(&mask);
    let counts = (0..b)
        .map(|i| {
            let base = i * MASK_CLASSES * n;
            let m_o = &p[base + OCCUPIED_CHANNEL * n..base + (OCCUPIED_CHANNEL + 1) * n];
            let m_e = &p[base + EMPTY_CHANNEL * n..base + (EMPTY_CHANNEL + 1) * n];
            update_mask_host(&mut m[i * n..(i + 1) * n], m_o, m_e, k)
        })
        .collect();
    (
        Tensor::<5, Bool>::from_data(TensorData::new(m, dims), &device),
        counts,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Mask {0, 1, 2} of 8 voxels, K = 2. Outside: m_o = [-, -, -, 0.9, 0.4, 0.7, 0.8, 0.95]; candidates with
    /// m_o > 0.5 are 3, 5, 6, 7, the top 2 are 7 (0.95) and 3 (0.9). Inside: m_e = 1 - m_o = [0.6, 0.2, 0.3, ...],
    /// only voxel 0 has m_e > 0.5, so 1 is removed although K = 2.
    #[test]
    fn update_adds_and_removes_top_k() {
        let mut mask = vec![true, true, true, false, false, false, false, false];
        let m_o = [0.4, 0.8, 0.7, 0.9, 0.4, 0.7, 0.8, 0.95];
        let m_e: Vec<f32> = m_o.iter().map(|p| 1.0 - p).collect();
        let c = update_mask_host(&mut mask, &m_o, &m_e, 2);
        assert_eq!(
            c,
            UpdateCounts {
                added: 2,
                removed: 1
            }
        );
        assert_eq!(
            mask,
            vec![false, true, true, true, false, false, false, true]
        );
    }

    /// Batched: logits that favour "occupied" everywhere on an empty mask add exactly K voxels per sample and
    /// remove none.
    #[test]
    fn batched_update_counts() {
        let device = Device::flex();
        let mask = Tensor::<5, Bool>::from_data(
            TensorData::new(vec![false; 2 * 24], [2, 1, 2, 3, 4]),
            &device,
        );
        let occ = Tensor::<5>::random(
            [2, 1, 2, 3, 4],
            burn::tensor::Distribution::Uniform(1.0, 2.0),
            &device,
        );
        let logits = Tensor::cat(vec![occ, Tensor::<5>::zeros([2, 1, 2, 3, 4], &device)], 1);
        let (m, counts) = update_mask(mask, logits, 5);
        assert!(counts.iter().all(|c| *c
            == UpdateCounts {
                added: 5,
                removed: 0
            }));
        let ones = m.int().sum().into_scalar::<i64>();
        assert_eq!(ones, 10);
    }

    /// Logits (0, ln 3) give P(empty) = 0.25 -> occupancy 0.75 >= 0.6 -> in the mask; (ln 3, 0) gives 0.25 -> out.
    #[test]
    fn initial_mask_thresholds_occupancy() {
        let device = Device::flex();
        let l3 = 3.0f32.ln();
        let logits = Tensor::<5>::from_data(
            TensorData::new(vec![0.0, l3, l3, 0.0], [1, 2, 2, 1, 1]),
            &device,
        );
        let m = initial_mask(logits, 0.6)
            .to_data()
            .try_to_vec::<bool>()
            .unwrap();
        assert_eq!(m, vec![true, false]);
    }

    /// NYU's empty weight 0.05: logits (0, 0) give P(empty) = 0.5 as trained and, with the weights divided
    /// out, 20 / 21 (empty) against 1 / 21: occupancy 0.048 < 0.6, out of the mask. (ln 0.05, 0) -> P(empty)
    /// = 1/21 as trained, 1/2 corrected.
    #[test]
    fn prior_correction_divides_the_class_weights_out() {
        let device = Device::flex();
        let logits = Tensor::<5>::from_data(
            TensorData::new(vec![0.0f32, 0.05f32.ln(), 0.0, 0.0], [1, 2, 2, 1, 1]),
            &device,
        );
        let p = softmax(prior_corrected(logits.clone(), &[0.05, 1.0]), 1)
            .narrow(1, 0, 1)
            .to_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert!(
            (p[0] - 20.0 / 21.0).abs() < 1e-6 && (p[1] - 0.5).abs() < 1e-6,
            "{p:?}"
        );
        let m = initial_mask(prior_corrected(logits.clone(), &[0.05, 1.0]), 0.6);
        assert_eq!(
            m.to_data().try_to_vec::<bool>().unwrap(),
            vec![false, false]
        );
        let m = initial_mask(logits, 0.6);
        assert_eq!(m.to_data().try_to_vec::<bool>().unwrap(), vec![false, true]);
    }

    /// The updater keeps odd grids.
    #[test]
    fn updater_shapes() {
        let device = Device::flex();
        let u = MaskUpdaterConfig::new(4, 3).init(&device);
        assert_eq!(
            u.forward(Tensor::<5>::zeros([1, 4, 5, 3, 2], &device))
                .dims(),
            [1, 2, 5, 3, 2]
        );
    }
}
