//! Weighted cross-entropy with ignore label 255 (MonoScene `CE_ssc_loss`, docs/data-formats.md §1c).

use burn::prelude::*;

use super::{ClassSums, LossError, SscTarget};

/// `L_ce = Σ_{v∈V} w_{y_v}·(−ln p_{v,y_v}) / Σ_{v∈V} w_{y_v}`: torch's `CrossEntropyLoss(weight, ignore_index=255,
/// reduction="mean")`, which normalises by the **sum of the weights** of the counted voxels, not their number.
///
/// Burn's own `CrossEntropyLoss` works on `[N, C]` only and rejects the ignore label (docs/design.md §2), so the
/// masked form is written directly: the one-hot target is zero at ignored voxels, which drops them from the sum.
/// NaN when no voxel is valid, as in torch.
///
/// Hand check: one voxel, two classes, logits (0, 0), label 1, weights (0.05, 1): p = 0.5, so the loss is
/// `1·ln 2 / 1 = 0.6931`; adding a second voxel of label 0 with the same logits gives
/// `(0.05·ln 2 + ln 2) / 1.05 = ln 2` again (a weighted mean of equal terms).
///
/// # Shapes
/// `logits`: `[batch, C, X, Y, Z]` -> `[1]`
///
/// # Errors
/// [`LossError::WeightCount`] if `class_weights` does not have `C` entries.
pub fn ce_ssc_loss(
    logits: Tensor<5>,
    target: &SscTarget,
    class_weights: &[f32],
) -> Result<Tensor<1>, LossError> {
    ce_from_sums(&ClassSums::of_logits(logits, target), target, class_weights)
}

/// [`ce_ssc_loss`] from a prediction's class statistics: `−Σ_c w_c·log_likelihood[c] / Σ_c w_c·#c`.
///
/// # Errors
/// [`LossError::WeightCount`] if `class_weights` does not have `C` entries.
pub fn ce_from_sums(
    stats: &ClassSums,
    target: &SscTarget,
    class_weights: &[f32],
) -> Result<Tensor<1>, LossError> {
    let c = target.num_classes;
    if class_weights.len() != c {
        return Err(LossError::WeightCount {
            expected: c,
            actual: class_weights.len(),
        });
    }
    let device = stats.log_likelihood.device();
    let weights = Tensor::<1>::from_data(TensorData::new(class_weights.to_vec(), [c]), &device);
    let weight_sum: f64 = class_weights
        .iter()
        .zip(&target.class_counts)
        .map(|(&w, &n)| w as f64 * n as f64)
        .sum();
    Ok((stats.log_likelihood.clone() * weights)
        .sum()
        .neg()
        .div_scalar(weight_sum))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loss::testutil::{LOSS_REFERENCES, Reference, assert_rel};

    /// The hand check of the doc comment: two voxels with logits (0, 0), labels [1, 0], weights (0.05, 1),
    /// plus an ignored voxel with extreme logits that must not count: loss = ln 2.
    #[test]
    fn hand_checked_weighted_mean() {
        let device = Device::flex();
        let logits = Tensor::<5>::from_data(
            TensorData::new(vec![0.0f32, 0.0, 50.0, 0.0, 0.0, -50.0], [1, 2, 1, 1, 3]),
            &device,
        );
        let target = SscTarget::from_labels(&[1, 0, 255], [1, 1, 1, 3], 2).unwrap();
        let loss = ce_ssc_loss(logits, &target, &[0.05, 1.0])
            .unwrap()
            .into_scalar::<f32>();
        assert!((loss - std::f32::consts::LN_2).abs() < 1e-6, "{loss}");
    }

    #[test]
    fn matches_monoscene_reference_vectors() {
        for name in LOSS_REFERENCES {
            let r = Reference::load(name);
            let device = Device::flex();
            let (logits, target) = r.logits_and_target(&device);
            let loss = ce_ssc_loss(logits, &target, &r.class_weights()).unwrap();
            assert_rel(
                loss.into_scalar::<f32>(),
                r.loss("CE_ssc_loss_float32"),
                1e-5,
                name,
            );
        }
    }

    #[test]
    fn wrong_weight_count_is_an_error() {
        let device = Device::flex();
        let target = SscTarget::from_labels(&[1], [1, 1, 1, 1], 2).unwrap();
        let logits = Tensor::<5>::zeros([1, 2, 1, 1, 1], &device);
        assert!(matches!(
            ce_ssc_loss(logits, &target, &[1.0]),
            Err(LossError::WeightCount {
                expected: 2,
                actual: 1
            })
        ));
    }
}
