//! MonoScene's scene-class affinity loss: `sem_scal_loss` and `geo_scal_loss` (docs/data-formats.md §1c), the
//! `L_scal` of MonoMRN Eq. 10. Both optimise per-class precision, recall and specificity directly.

use burn::prelude::*;

use super::bce_against_one;
use super::{ClassSums, SscTarget};

/// `sem_scal_loss`: for every class `c` present in the batch ground truth (**empty class included**),
/// `L_c = BCE1(prec_c) + BCE1(rec_c) + BCE1(spec_c)` on the valid voxels V, and `L_sem = Σ_c L_c / K` with `K`
/// the number of present classes. The precision term is skipped where `Σ_V p_c = 0` and the specificity term
/// where every valid voxel is of class `c`, as in the reference.
///
/// Hand check: two valid voxels, two classes, softmax rows (0.8, 0.2) with label 0 and (0.4, 0.6) with label 1.
/// Class 0: prec = 0.8/1.2, rec = 0.8/1, spec = 0.6/1; class 1: prec = 0.6/0.8, rec = 0.6, spec = 0.8.
/// `L = [−ln(2/3) − ln 0.8 − ln 0.6 − ln 0.75 − ln 0.6 − ln 0.8] / 2 = 1.0609`.
///
/// # Shapes
/// `logits`: `[batch, C, X, Y, Z]` -> `[1]`
pub fn sem_scal_loss(logits: Tensor<5>, target: &SscTarget) -> Tensor<1> {
    sem_scal_from_sums(&ClassSums::of_logits(logits, target), target)
}

/// [`sem_scal_loss`] from a prediction's class statistics; the true negatives are
/// `#V − #c − predicted[c] + true_positive[c]`.
pub fn sem_scal_from_sums(stats: &ClassSums, target: &SscTarget) -> Tensor<1> {
    let true_positive = stats.true_positive.clone();
    let predicted = stats.predicted.clone();
    let device = predicted.device();
    let c = target.num_classes;
    let present: Vec<bool> = target.class_counts.iter().map(|&n| n > 0).collect();
    let count_or_one: Vec<f32> = target
        .class_counts
        .iter()
        .map(|&n| if n > 0 { n as f32 } else { 1.0 })
        .collect();
    let neg_counts: Vec<u64> = target
        .class_counts
        .iter()
        .map(|&n| target.num_valid - n)
        .collect();
    let neg_or_one: Vec<f32> = neg_counts
        .iter()
        .map(|&n| if n > 0 { n as f32 } else { 1.0 })
        .collect();
    let has_neg: Vec<f32> = neg_counts
        .iter()
        .map(|&n| if n > 0 { 1.0 } else { 0.0 })
        .collect();
    let present_f: Vec<f32> = present.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
    let absent = Tensor::<1, Bool>::from_data(
        TensorData::new(present.iter().map(|&b| !b).collect::<Vec<_>>(), [c]),
        &device,
    );
    let vec1 = |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [c]), &device);
    let num_present = present.iter().filter(|&&b| b).count();
    let true_negative = vec1(neg_counts.iter().map(|&n| n as f32).collect()) - predicted.clone()
        + true_positive.clone();

    // Entries that the reference skips are replaced by 1 before the log (BCE1(1) = 0), so they add nothing
    // and pass no gradient (a 0 through the log would give 0·inf = NaN in the backward pass).
    let no_prediction = predicted.clone().lower_equal_elem(0.0);
    let precision = (true_positive.clone() / predicted.clamp_min(f32::MIN_POSITIVE))
        .mask_fill(no_prediction.bool_or(absent.clone()), 1.0);
    let recall = (true_positive / vec1(count_or_one)).mask_fill(absent.clone(), 1.0);
    let specificity = (true_negative / vec1(neg_or_one)).mask_fill(absent, 1.0);
    let per_class = bce_against_one(precision)
        + bce_against_one(recall)
        + bce_against_one(specificity) * vec1(has_neg);
    (per_class * vec1(present_f))
        .sum()
        .div_scalar(num_present as f64)
}

/// `geo_scal_loss`: binary occupancy on the valid voxels, with `q = 1 − p_empty` and `t = [y ≠ 0]`:
/// prec = Σ t·q / Σ q, rec = Σ t·q / Σ t, spec = Σ (1−t)·p_empty / Σ (1−t); the loss is the sum of the three
/// BCE1 terms. Like the reference it has no guards: NaN or inf when the batch has no occupied or no empty voxel.
///
/// Hand check: the two voxels of [`sem_scal_loss`]'s example: q = (0.2, 0.6), t = (0, 1); prec = 0.6/0.8,
/// rec = 0.6, spec = 0.8, so `L = −ln 0.75 − ln 0.6 − ln 0.8 = 1.0217`.
///
/// # Shapes
/// `logits`: `[batch, C, X, Y, Z]` -> `[1]`
pub fn geo_scal_loss(logits: Tensor<5>, target: &SscTarget) -> Tensor<1> {
    geo_scal_from_sums(&ClassSums::of_logits(logits, target), target)
}

/// [`geo_scal_loss`] from a prediction's class statistics: with class 0 = empty, `Σ_V q = #V − predicted[0]`,
/// `Σ t·q = #occupied − predicted[0] + true_positive[0]` and `Σ (1−t)·p_empty = true_positive[0]`.
pub fn geo_scal_from_sums(stats: &ClassSums, target: &SscTarget) -> Tensor<1> {
    let predicted_empty = stats.predicted.clone().narrow(0, 0, 1);
    let true_empty = stats.true_positive.clone().narrow(0, 0, 1);
    let n_empty = target.class_counts[0];
    let n_occupied = target.num_valid - n_empty;
    let intersection = (true_empty.clone() - predicted_empty.clone()).add_scalar(n_occupied as f64);
    let precision =
        intersection.clone() / predicted_empty.neg().add_scalar(target.num_valid as f64);
    let recall = intersection.div_scalar(n_occupied as f64);
    let specificity = true_empty.div_scalar(n_empty as f64);
    bce_against_one(precision) + bce_against_one(recall) + bce_against_one(specificity)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loss::testutil::{LOSS_REFERENCES, Reference, assert_rel};

    /// Logits whose softmax rows are (0.8, 0.2) and (0.4, 0.6): ln of the probabilities.
    fn two_voxels(device: &Device) -> (Tensor<5>, SscTarget) {
        let logits = [0.8f32.ln(), 0.4f32.ln(), 0.2f32.ln(), 0.6f32.ln()];
        let logits =
            Tensor::<5>::from_data(TensorData::new(logits.to_vec(), [1, 2, 1, 1, 2]), device);
        (
            logits,
            SscTarget::from_labels(&[0, 1], [1, 1, 1, 2], 2).unwrap(),
        )
    }

    #[test]
    fn sem_scal_hand_checked() {
        let device = Device::flex();
        let (logits, target) = two_voxels(&device);
        let expected = -((2.0f64 / 3.0).ln()
            + 0.8f64.ln()
            + 0.6f64.ln()
            + 0.75f64.ln()
            + 0.6f64.ln()
            + 0.8f64.ln())
            / 2.0;
        assert_rel(
            sem_scal_loss(logits, &target).into_scalar::<f32>(),
            expected,
            1e-6,
            "sem",
        );
    }

    #[test]
    fn geo_scal_hand_checked() {
        let device = Device::flex();
        let (logits, target) = two_voxels(&device);
        let expected = -(0.75f64.ln() + 0.6f64.ln() + 0.8f64.ln());
        assert_rel(
            geo_scal_loss(logits, &target).into_scalar::<f32>(),
            expected,
            1e-6,
            "geo",
        );
    }

    #[test]
    fn matches_monoscene_reference_vectors() {
        for name in LOSS_REFERENCES {
            let r = Reference::load(name);
            let device = Device::flex();
            let (logits, target) = r.logits_and_target(&device);
            let sem = sem_scal_loss(logits.clone(), &target).into_scalar::<f32>();
            assert_rel(sem, r.loss("sem_scal_loss_float32"), 1e-5, name);
            let geo = geo_scal_loss(logits, &target).into_scalar::<f32>();
            assert_rel(geo, r.loss("geo_scal_loss_float32"), 1e-5, name);
        }
    }

    /// A class absent from the batch must neither count in K nor produce a NaN gradient.
    #[test]
    fn absent_class_gives_finite_gradients() {
        let device = Device::flex().autodiff();
        let logits = Tensor::<5>::from_data(
            TensorData::new(vec![1.0f32, -1.0, 0.5, 0.2, 0.0, 0.3], [1, 3, 1, 1, 2]),
            &device,
        )
        .require_grad();
        let target = SscTarget::from_labels(&[0, 1], [1, 1, 1, 2], 3).unwrap();
        let loss = sem_scal_loss(logits.clone(), &target) + geo_scal_loss(logits.clone(), &target);
        let grads = loss.backward();
        let g = logits
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert!(g.iter().all(|v| v.is_finite()), "{g:?}");
        assert!(g.iter().any(|v| *v != 0.0));
    }
}
