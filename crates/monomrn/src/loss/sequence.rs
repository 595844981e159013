//! MonoMRN's objective (arXiv:2507.17661 Sec. 3.4, Eqs. 8-10): the sequential MSSC loss over `y0..yN`, the
//! sequential weighted BCE on the predicted masks, and MonoScene's scene-class affinity loss `L_scal`.
//!
//! Step weights. Eq. 8 prints `Σ_{i=0}^{N} γ^i L_ce(ŷ^i)`, which weighs the coarse `y0` most; the
//! recurrent-refinement convention (RAFT) and the mask loss of Eq. 9 use `γ^{N−i}`, the final prediction
//! weighing most. `train.sequence_weighting` picks `L_MSSC`'s exponent ([`SequenceWeighting::FinalHeaviest`],
//! docs/design.md §4, or [`SequenceWeighting::AsPrinted`]); the mask loss always weighs `γ^{N−i}` as Eq. 9
//! prints, and `train.mask_loss_steps` picks its range: `m_1..m_N` ([`MaskLossSteps::All`]) or Eq. 9's
//! `i = 1..N−1` ([`MaskLossSteps::AsPrinted`], leaving the last mask unsupervised).
//!
//! Mask loss. The paper names a "binary weighted cross entropy" without its weights; this follows the weighted
//! BCE MonoScene uses for its relation loss: positives (occupied) weighted by `#empty / #occupied` of the batch,
//! averaged over the voxels whose ground truth is known. The mask ground truth is occupancy ("summing over all
//! non-empty classes"), pooled to the model grid when the logits are upsampled for evaluation.
//!
//! `L_scal` (Eq. 10 does not say on which predictions) acts on the final prediction only
//! ([`ScalOutputs::Final`], MonoScene's single output) or on every `y_i` with the step weights of `L_MSSC`
//! ([`ScalOutputs::Sequence`]). MonoScene's frustum proportion loss, when `train.frustum_loss` adds it (it is
//! not part of Eq. 10), acts on the final prediction.

use burn::prelude::*;
use burn::tensor::activation::log_softmax;

use super::{
    ClassSums, FrustumTarget, GridOccupancy, LossError, SscTarget, ce_from_sums,
    frustum_proportion_loss, geo_scal_from_sums, sem_scal_from_sums,
};
use crate::config::{MaskLossSteps, MonoMrnConfig, ScalOutputs, SequenceWeighting};
use crate::model::resample::upsample_trilinear;
use crate::model::{EMPTY_CHANNEL, MonoMrnOutput, OCCUPIED_CHANNEL};

/// Weights of a sequence of `count` predictions (index 0 = first), `count = N + 1` for `y0..yN`.
///
/// `FinalHeaviest`: `γ^{N−i}`; `AsPrinted`: `γ^i` (Eq. 8). With γ = 0.8 and three predictions:
/// `[0.64, 0.8, 1]` and `[1, 0.8, 0.64]`.
pub fn step_weights(count: usize, gamma: f64, weighting: SequenceWeighting) -> Vec<f64> {
    let last = count.saturating_sub(1) as i32;
    (0..count as i32)
        .map(|i| match weighting {
            SequenceWeighting::FinalHeaviest => gamma.powi(last - i),
            SequenceWeighting::AsPrinted => gamma.powi(i),
        })
        .collect()
}

/// `L_MSSC = Σ_i w_i L_ce(y^gt, ŷ^i)` over the predictions `y0..yN` (Eq. 8, weights of [`step_weights`]),
/// from each prediction's class statistics.
///
/// # Errors
/// [`LossError::WeightCount`] if `class_weights` does not have `C` entries.
///
/// # Panics
/// If `stats` is empty.
pub fn sequence_ce_loss(
    stats: &[ClassSums],
    target: &SscTarget,
    class_weights: &[f32],
    gamma: f64,
    weighting: SequenceWeighting,
) -> Result<Tensor<1>, LossError> {
    assert!(!stats.is_empty(), "sequence_ce_loss needs at least y0");
    let weights = step_weights(stats.len(), gamma, weighting);
    let mut total: Option<Tensor<1>> = None;
    for (s, w) in stats.iter().zip(weights) {
        let term = ce_from_sums(s, target, class_weights)?.mul_scalar(w);
        total = Some(match total {
            Some(t) => t + term,
            None => term,
        });
    }
    Ok(total.expect("at least one prediction"))
}

/// Occupancy ground truth of the masks, on the model grid.
#[derive(Debug, Clone)]
pub struct MaskTarget {
    /// `[batch, 1, X, Y, Z]`: 1 where occupied.
    pub occupied: Tensor<5>,
    /// `[batch, 1, X, Y, Z]`: 1 where the ground truth is known.
    pub valid: Tensor<5>,
    /// Known voxels that are occupied, over the batch.
    pub num_occupied: u64,
    /// Known voxels that are empty, over the batch.
    pub num_empty: u64,
}

impl MaskTarget {
    /// Pools labels `[batch, X, Y, Z]` (evaluation grid) by the integer `factor` per axis with
    /// [`GridOccupancy::from_labels`]'s rule.
    ///
    /// # Errors
    /// [`LossError::LabelCount`] if `labels` does not match `dims` or `dims` is not divisible by `factor`.
    pub fn from_labels(
        labels: &[u8],
        dims: [usize; 4],
        factor: usize,
        device: &Device,
    ) -> Result<Self, LossError> {
        Ok(Self::from_occupancy(
            &GridOccupancy::from_labels(labels, dims, factor)?,
            device,
        ))
    }

    /// The loss's tensors of a pooled occupancy.
    pub fn from_occupancy(occupancy: &GridOccupancy, device: &Device) -> Self {
        let as_float = |v: &[bool]| {
            v.iter()
                .map(|&b| f32::from(u8::from(b)))
                .collect::<Vec<_>>()
        };
        let num_occupied = occupancy.occupied.iter().filter(|&&o| o).count() as u64;
        let num_valid = occupancy.valid.iter().filter(|&&v| v).count() as u64;
        let [b, x, y, z] = occupancy.dims;
        let shape = [b, 1, x, y, z];
        Self {
            occupied: Tensor::from_data(
                TensorData::new(as_float(&occupancy.occupied), shape),
                device,
            ),
            valid: Tensor::from_data(TensorData::new(as_float(&occupancy.valid), shape), device),
            num_occupied,
            num_empty: num_valid - num_occupied,
        }
    }
}

/// Weighted BCE of one mask prediction: `−Σ_V [w·t·ln m_o + (1−t)·ln m_e] / |V|` with `w = #empty/#occupied`
/// and `(m_o, m_e)` the softmax of the two-channel mask logits. Zero when no voxel is known; `w = 1` when no
/// known voxel is occupied (the positive term is then empty anyway).
///
/// Hand check: two known voxels, occupied and empty, both with logits (0, 0): `w = 1`, the loss is
/// `(ln 2 + ln 2) / 2 = ln 2`.
///
/// # Shapes
/// `mask_logits`: `[batch, 2, X, Y, Z]` -> `[1]`
pub fn mask_wbce_loss(mask_logits: Tensor<5>, target: &MaskTarget) -> Tensor<1> {
    let device = mask_logits.device();
    let known = target.num_occupied + target.num_empty;
    if known == 0 {
        return Tensor::zeros([1], &device);
    }
    let pos_weight = if target.num_occupied > 0 {
        target.num_empty as f64 / target.num_occupied as f64
    } else {
        1.0
    };
    let log_p = log_softmax(mask_logits, 1);
    let log_occupied = log_p.clone().narrow(1, OCCUPIED_CHANNEL, 1);
    let log_empty = log_p.narrow(1, EMPTY_CHANNEL, 1);
    let empty_target = target.valid.clone() - target.occupied.clone();
    let positive = (log_occupied * target.occupied.clone())
        .sum()
        .mul_scalar(pos_weight);
    let negative = (log_empty * empty_target).sum();
    (positive + negative).neg().div_scalar(known as f64)
}

/// `L_mask` (Eq. 9) over the masks `m_1..m_N` (the mask updater's outputs after each iteration, oldest first):
/// `Σ γ^{N−i} L_wbce(m_gt, m_i)`, over `i = 1..N` ([`MaskLossSteps::All`]) or `i = 1..N−1` as printed.
/// `None` when no mask is supervised.
///
/// # Shapes
/// each of `mask_logits`: `[batch, 2, X, Y, Z]` -> `[1]`
pub fn sequence_mask_loss(
    mask_logits: &[Tensor<5>],
    target: &MaskTarget,
    gamma: f64,
    steps: MaskLossSteps,
) -> Option<Tensor<1>> {
    let n = mask_logits.len() as i32;
    let supervised = match steps {
        MaskLossSteps::All => mask_logits.len(),
        MaskLossSteps::AsPrinted => mask_logits.len().saturating_sub(1),
    };
    mask_logits[..supervised]
        .iter()
        .enumerate()
        .map(|(j, m)| mask_wbce_loss(m.clone(), target).mul_scalar(gamma.powi(n - 1 - j as i32)))
        .reduce(|a, b| a + b)
}

/// What the objective needs besides the network output.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceLossConfig {
    /// CE class weights (NYU `[0.05, 1 x 11]`, KITTI `1/ln(f + 0.001)`; docs/data-formats.md §1g).
    pub class_weights: Vec<f32>,
    /// γ of the sequential MSSC loss (0.8).
    pub gamma_ssc: f64,
    /// γ of the sequential mask loss (0.6).
    pub gamma_mask: f64,
    /// The exponent of `L_MSSC`'s step weights.
    pub weighting: SequenceWeighting,
    /// The masks `L_mask` supervises.
    pub mask_steps: MaskLossSteps,
    /// Sequential mask loss on.
    pub mask_loss: bool,
    /// Scene-class affinity loss (sem + geo) on.
    pub scal_loss: bool,
    /// The predictions it acts on.
    pub scal_outputs: ScalOutputs,
    /// `S` of MonoScene's `S x S` frustum proportion loss on the final prediction; `None` = off.
    pub frustum_size: Option<usize>,
    /// Whether `mask_logits` starts with the updater's output on `y0` (mask initialisation off); that entry
    /// produces `m0` and is not one of the `m_1..m_N` of Eq. 8.
    pub mask_logits_include_m0: bool,
    /// How many times finer the labels' grid is than the logits' (`grid.eval_upsample`: training keeps the
    /// logits at the model grid, and the losses upsample them as the evaluation does).
    pub upsample: usize,
}

impl SequenceLossConfig {
    /// The paper's objective for a model config (class weights from the dataset kind).
    pub fn from_config(config: &MonoMrnConfig) -> Self {
        Self {
            class_weights: config.ce_class_weights(),
            gamma_ssc: config.train.gamma_ssc,
            gamma_mask: config.train.gamma_mask(),
            weighting: config.train.sequence_weighting,
            mask_steps: config.train.mask_loss_steps(),
            mask_loss: config.mask.loss,
            scal_loss: config.train.scal_loss,
            scal_outputs: config.train.scal_outputs(),
            frustum_size: config
                .train
                .frustum_loss
                .then_some(config.train.frustum_size()),
            mask_logits_include_m0: !config.mask.init,
            upsample: config.grid.eval_upsample,
        }
    }
}

/// The terms of the objective for one batch (each `[1]`, differentiable); `total` is their sum.
#[derive(Debug, Clone)]
pub struct SequenceLosses {
    /// `L_total = L_MSSC + L_mask + L_scal` (Eq. 9).
    pub total: Tensor<1>,
    /// `L_MSSC` (Eq. 7).
    pub mssc: Tensor<1>,
    /// `L_mask` (Eq. 8), when on and at least one mask is supervised.
    pub mask: Option<Tensor<1>>,
    /// `L_scal` = sem_scal + geo_scal on `yN`, when on.
    pub scal: Option<Tensor<1>>,
    /// MonoScene's frustum proportion loss on `yN`, when on and some frustum holds known voxels.
    pub frustum: Option<Tensor<1>>,
}

/// The whole MonoMRN objective of one batch. `frustum_target` is used when `config.frustum_size` is set.
///
/// # Errors
/// [`LossError::WeightCount`] if the class weights do not match the logits.
pub fn monomrn_loss(
    output: &MonoMrnOutput,
    target: &SscTarget,
    mask_target: Option<&MaskTarget>,
    frustum_target: Option<&FrustumTarget>,
    config: &SequenceLossConfig,
) -> Result<SequenceLosses, LossError> {
    let stats: Vec<ClassSums> = output
        .logits
        .iter()
        .map(|y| ClassSums::of_upsampled(y.clone(), config.upsample, target))
        .collect();
    let mssc = sequence_ce_loss(
        &stats,
        target,
        &config.class_weights,
        config.gamma_ssc,
        config.weighting,
    )?;
    let skip = usize::from(config.mask_logits_include_m0).min(output.mask_logits.len());
    let mask = match (config.mask_loss, mask_target) {
        (true, Some(t)) => sequence_mask_loss(
            &output.mask_logits[skip..],
            t,
            config.gamma_mask,
            config.mask_steps,
        ),
        _ => None,
    };
    let scal_of = |s: &ClassSums| sem_scal_from_sums(s, target) + geo_scal_from_sums(s, target);
    let scal = config.scal_loss.then(|| match config.scal_outputs {
        ScalOutputs::Final => scal_of(stats.last().expect("forward always produces y0")),
        ScalOutputs::Sequence => {
            let weights = step_weights(stats.len(), config.gamma_ssc, config.weighting);
            stats
                .iter()
                .zip(weights)
                .map(|(s, w)| scal_of(s).mul_scalar(w))
                .reduce(|a, b| a + b)
                .expect("forward always produces y0")
        }
    });
    let frustum = match (config.frustum_size, frustum_target) {
        (Some(_), Some(t)) => frustum_proportion_loss(
            upsample_trilinear(output.final_logits().clone(), config.upsample),
            t,
        ),
        _ => None,
    };
    let mut total = mssc.clone();
    for term in [&mask, &scal, &frustum].into_iter().flatten() {
        total = total + term.clone();
    }
    Ok(SequenceLosses {
        total,
        mssc,
        mask,
        scal,
        frustum,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loss::{ce_ssc_loss, geo_scal_loss, sem_scal_loss};

    #[test]
    fn step_weights_both_conventions() {
        let w = step_weights(3, 0.8, SequenceWeighting::FinalHeaviest);
        assert!(
            (w[0] - 0.64).abs() < 1e-12 && (w[1] - 0.8).abs() < 1e-12 && w[2] == 1.0,
            "{w:?}"
        );
        let w = step_weights(3, 0.8, SequenceWeighting::AsPrinted);
        assert!(
            w[0] == 1.0 && (w[1] - 0.8).abs() < 1e-12 && (w[2] - 0.64).abs() < 1e-12,
            "{w:?}"
        );
    }

    /// Two predictions with CE `ln 2` (uniform logits) and `CE_1`: the sequence loss is `0.8·ln 2 + CE_1`.
    #[test]
    fn sequence_ce_weights_the_final_prediction_most() {
        let device = Device::flex();
        let target = SscTarget::from_labels(&[1, 0], [1, 1, 1, 2], 2).unwrap();
        let y0 = Tensor::<5>::zeros([1, 2, 1, 1, 2], &device);
        let y1 = Tensor::<5>::from_data(
            TensorData::new(vec![0.0f32, 2.0, 1.0, 0.0], [1, 2, 1, 1, 2]),
            &device,
        );
        let w = [1.0f32, 1.0];
        let ce1 = ce_ssc_loss(y1.clone(), &target, &w)
            .unwrap()
            .into_scalar::<f32>() as f64;
        let seq = sequence_ce_loss(
            &[
                ClassSums::of_logits(y0, &target),
                ClassSums::of_logits(y1, &target),
            ],
            &target,
            &w,
            0.8,
            SequenceWeighting::FinalHeaviest,
        )
        .unwrap()
        .into_scalar::<f32>() as f64;
        let expected = 0.8 * std::f64::consts::LN_2 + ce1;
        assert!((seq - expected).abs() < 1e-6, "{seq} vs {expected}");
    }

    #[test]
    fn mask_target_pools_occupancy() {
        let device = Device::flex();
        // 2x1x1 -> factor 2 on a 2x2x2 grid: block holds labels [255, 0, 255, 3, ...].
        let labels = [255, 0, 255, 255, 255, 255, 255, 255];
        let t = MaskTarget::from_labels(&labels, [1, 2, 2, 2], 2, &device).unwrap();
        assert_eq!((t.num_occupied, t.num_empty), (0, 1));
        let labels = [255, 0, 255, 3, 255, 255, 255, 255];
        let t = MaskTarget::from_labels(&labels, [1, 2, 2, 2], 2, &device).unwrap();
        assert_eq!((t.num_occupied, t.num_empty), (1, 0));
        let t = MaskTarget::from_labels(&[255; 8], [1, 2, 2, 2], 2, &device).unwrap();
        assert_eq!((t.num_occupied, t.num_empty), (0, 0));
        assert!(MaskTarget::from_labels(&[0; 8], [1, 2, 2, 2], 3, &device).is_err());
    }

    #[test]
    fn mask_wbce_hand_checked() {
        let device = Device::flex();
        let t = MaskTarget::from_labels(&[2, 0, 255], [1, 1, 1, 3], 1, &device).unwrap();
        let logits = Tensor::<5>::zeros([1, 2, 1, 1, 3], &device);
        let loss = mask_wbce_loss(logits, &t).into_scalar::<f32>();
        assert!((loss - std::f32::consts::LN_2).abs() < 1e-6, "{loss}");
        // Positives weighted by #empty/#occupied = 2: labels [1, 0, 0], logits favour "empty" everywhere with
        // ln m_o = ln σ(−1), ln m_e = ln σ(1): loss = −[2·ln σ(−1) + 2·ln σ(1)] / 3.
        let t = MaskTarget::from_labels(&[1, 0, 0], [1, 1, 1, 3], 1, &device).unwrap();
        let mut v = vec![0.0f32; 6];
        v[EMPTY_CHANNEL * 3..EMPTY_CHANNEL * 3 + 3].copy_from_slice(&[1.0, 1.0, 1.0]);
        let logits = Tensor::<5>::from_data(TensorData::new(v, [1, 2, 1, 1, 3]), &device);
        let sig = |x: f64| 1.0 / (1.0 + (-x).exp());
        let expected = -(2.0 * sig(-1.0).ln() + 2.0 * sig(1.0).ln()) / 3.0;
        let loss = mask_wbce_loss(logits, &t).into_scalar::<f32>() as f64;
        assert!((loss - expected).abs() < 1e-6, "{loss} vs {expected}");
    }

    /// `L_scal` on the sequence is `Σ w_i scal(y_i)` with the CE's step weights (0.8, 1 for two outputs), and on
    /// the final output only `scal(y_1)`; the other terms do not change.
    #[test]
    fn scal_on_every_output_uses_the_sequence_weights() {
        let device = Device::flex();
        let labels = [1u8, 0, 2, 255, 0, 1];
        let target = SscTarget::from_labels(&labels, [1, 1, 2, 3], 3).unwrap();
        let logits = |v: [f32; 18]| {
            Tensor::<5>::from_data(TensorData::new(v.to_vec(), [1, 3, 1, 2, 3]), &device)
        };
        let y0 = logits([
            0.1, 0.5, -0.3, 0.2, 0.9, 0.0, 0.4, -0.2, 0.3, 0.7, 0.1, -0.5, 0.2, 0.3, 0.6, -0.1,
            0.0, 0.8,
        ]);
        let y1 = logits([
            1.0, -0.5, 0.2, 0.3, 0.1, 0.4, -0.6, 0.9, 0.5, 0.2, -0.3, 0.7, 0.0, 0.6, -0.2, 0.8,
            0.1, -0.4,
        ]);
        let output = MonoMrnOutput {
            logits: vec![y0.clone(), y1.clone()],
            mask_logits: vec![],
            masks: vec![],
            depth_m: Tensor::zeros([1, 1, 1], &device),
            depth_source: crate::config::DepthSource::File,
            gru_steps: vec![],
        };
        let mut config = SequenceLossConfig {
            class_weights: vec![0.05, 1.0, 1.0],
            gamma_ssc: 0.8,
            gamma_mask: 0.6,
            weighting: SequenceWeighting::FinalHeaviest,
            mask_steps: MaskLossSteps::All,
            mask_loss: false,
            scal_loss: true,
            scal_outputs: ScalOutputs::Final,
            frustum_size: None,
            mask_logits_include_m0: false,
            upsample: 1,
        };
        let value = |t: &Tensor<1>| t.clone().into_scalar::<f32>() as f64;
        let scal = |y: &Tensor<5>| {
            value(&(sem_scal_loss(y.clone(), &target) + geo_scal_loss(y.clone(), &target)))
        };
        let final_only = monomrn_loss(&output, &target, None, None, &config).unwrap();
        assert!((value(final_only.scal.as_ref().unwrap()) - scal(&y1)).abs() < 1e-5);
        config.scal_outputs = ScalOutputs::Sequence;
        let sequence = monomrn_loss(&output, &target, None, None, &config).unwrap();
        let want = 0.8 * scal(&y0) + scal(&y1);
        assert!(
            (value(sequence.scal.as_ref().unwrap()) - want).abs() < 1e-5,
            "{want}"
        );
        assert_eq!(value(&sequence.mssc), value(&final_only.mssc));
        let total = value(&sequence.mssc) + want;
        assert!((value(&sequence.total) - total).abs() < 1e-4);
    }

    #[test]
    fn sequence_mask_loss_weights_and_printed_range() {
        let device = Device::flex();
        let t = MaskTarget::from_labels(&[2, 0], [1, 1, 1, 2], 1, &device).unwrap();
        let m = Tensor::<5>::zeros([1, 2, 1, 1, 2], &device);
        let ln2 = std::f64::consts::LN_2;
        let masks = [m.clone(), m.clone()];
        let all = sequence_mask_loss(&masks, &t, 0.6, MaskLossSteps::All).unwrap();
        assert!((all.into_scalar::<f32>() as f64 - 1.6 * ln2).abs() < 1e-6);
        let printed = sequence_mask_loss(&masks, &t, 0.6, MaskLossSteps::AsPrinted).unwrap();
        assert!((printed.into_scalar::<f32>() as f64 - 0.6 * ln2).abs() < 1e-6);
        assert!(sequence_mask_loss(&masks[..1], &t, 0.6, MaskLossSteps::AsPrinted).is_none());
    }
}
