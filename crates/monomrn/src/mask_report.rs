//! What the Masked Recurrent Network did at run time: how much of the grid each mask covers, how well it
//! matches the ground-truth occupancy, and what each MS-GRU step cost on the mask it actually ran on.
//!
//! The MRN only pays off when `m0` focuses on the occupied region (MonoMRN Sec. 3.3.3): a mask that covers
//! the whole grid turns the masked-sparse GRU into a dense one. These statistics make that visible in
//! training logs, `eval`, `infer`, `demo`, `robustness` and `ablate`.
//!
//! Conventions:
//! - Masks and ground truth live on the model grid; the ground truth is [`GridOccupancy`] (the mask loss's
//!   target).
//! - `coverage` is `|m| / |grid|` over every voxel. `precision`, `recall` and `iou` count the voxels whose
//!   ground truth is known only, like the SC metrics.
//! - Over a split, the confusion counts accumulate over all samples before the ratios are taken (the SC IoU
//!   convention); `active`, `candidate_outputs`, `macs` and `dense_macs` are means per sample.
//! - Step `t` (0-based) reports the mask it ran on, `m_t`; `final` is `m_N`, the mask after the last update.

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::loss::GridOccupancy;
use crate::model::ms_gru::GruStepCost;

/// Confusion counts of masks against occupancy, summed over samples.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MaskCounts {
    /// Voxels of the grid(s).
    pub voxels: u64,
    /// Voxels in the mask.
    pub in_mask: u64,
    /// Known voxels in the mask and occupied.
    pub true_positive: u64,
    /// Known voxels in the mask and empty.
    pub false_positive: u64,
    /// Known voxels outside the mask and occupied.
    pub false_negative: u64,
    /// Whether the counts were made against a ground truth.
    pub has_ground_truth: bool,
}

impl MaskCounts {
    /// Counts of one or more samples' `mask` (C order), against `truth` when given (same length).
    ///
    /// # Panics
    /// If `truth` has another length than `mask`.
    pub fn of(mask: &[bool], truth: Option<&GridOccupancy>) -> Self {
        let mut c = Self {
            voxels: mask.len() as u64,
            in_mask: mask.iter().filter(|&&m| m).count() as u64,
            ..Self::default()
        };
        if let Some(t) = truth {
            assert_eq!(t.occupied.len(), mask.len(), "mask and ground truth sizes");
            c.has_ground_truth = true;
            for ((&m, &occupied), &valid) in mask.iter().zip(&t.occupied).zip(&t.valid) {
                if !valid {
                    continue;
                }
                match (m, occupied) {
                    (true, true) => c.true_positive += 1,
                    (true, false) => c.false_positive += 1,
                    (false, true) => c.false_negative += 1,
                    (false, false) => {}
                }
            }
        }
        c
    }

    /// Adds another sample's counts.
    pub fn add(&mut self, other: &Self) {
        self.voxels += other.voxels;
        self.in_mask += other.in_mask;
        self.true_positive += other.true_positive;
        self.false_positive += other.false_positive;
        self.false_negative += other.false_negative;
        self.has_ground_truth |= other.has_ground_truth;
    }

    /// The ratios (0 where a denominator is 0; `None` without ground truth).
    pub fn quality(&self) -> MaskQuality {
        let ratio = |a: u64, b: u64| if b == 0 { 0.0 } else { a as f64 / b as f64 };
        let (tp, fp, fn_) = (self.true_positive, self.false_positive, self.false_negative);
        let truth = |v: f64| self.has_ground_truth.then_some(v);
        MaskQuality {
            coverage: ratio(self.in_mask, self.voxels),
            precision: truth(ratio(tp, tp + fp)),
            recall: truth(ratio(tp, tp + fn_)),
            iou: truth(ratio(tp, tp + fp + fn_)),
        }
    }
}

/// A mask's coverage and its agreement with the ground-truth occupancy.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct MaskQuality {
    /// `|m| / |grid|`.
    pub coverage: f64,
    /// Occupied known voxels in the mask over known voxels in the mask.
    pub precision: Option<f64>,
    /// Occupied known voxels in the mask over occupied known voxels.
    pub recall: Option<f64>,
    /// Occupied known voxels in the mask over known voxels in the mask or occupied.
    pub iou: Option<f64>,
}

/// One MRN step: the mask it ran on and what it cost.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StepQuality {
    /// The mask `m_t` the step ran on.
    #[serde(flatten)]
    pub mask: MaskQuality,
    /// Active voxels |A| per sample.
    pub active: f64,
    /// Output voxels of the candidate conv per sample (|D(A)| with mixed convolutions).
    pub candidate_outputs: f64,
    /// MACs the step ran per sample (rulebook pairs x channels; the whole grid when dense).
    pub macs: f64,
    /// MACs of the same step dense over the whole grid, per sample.
    pub dense_macs: f64,
}

/// The mask statistics of a batch or a split (the `"mask"` object of `eval --json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MaskReport {
    /// The initial mask.
    pub m0: MaskQuality,
    /// One entry per MRN step, in order.
    pub steps: Vec<StepQuality>,
    /// The mask after the last update (`m_N`; `m0` when the MRN does not run).
    #[serde(rename = "final")]
    pub r#final: MaskQuality,
}

impl MaskReport {
    /// MACs of every step together, per sample.
    pub fn gru_macs(&self) -> f64 {
        self.steps.iter().map(|s| s.macs).sum()
    }
}

impl StepQuality {
    /// The step's MACs against a dense step's (0 when the dense count is 0).
    pub fn dense_fraction(&self) -> f64 {
        if self.dense_macs > 0.0 {
            self.macs / self.dense_macs
        } else {
            0.0
        }
    }
}

/// `[b, 1, X, Y, Z]` masks on the host, each in C order.
pub fn host_masks(masks: &[Tensor<5, Bool>]) -> Vec<Vec<bool>> {
    masks.iter().map(ssc_sparse::host_bools).collect()
}

/// Accumulates [`MaskReport`]s over batches.
#[derive(Debug, Clone, Default)]
pub struct MaskTally {
    samples: u64,
    /// Index t: counts of `m_t`.
    masks: Vec<MaskCounts>,
    /// Index t: step t's operation counts summed over samples.
    steps: Vec<GruStepCost>,
}

impl MaskTally {
    /// An empty accumulator.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a batch: the forward pass's masks `m0..mN` (`[b, 1, X, Y, Z]` each), its GRU step statistics, and
    /// the batch's ground truth when known.
    ///
    /// # Panics
    /// If the masks and the ground truth disagree in size, or a batch brings another number of masks than the
    /// earlier ones.
    pub fn add_batch(
        &mut self,
        masks: &[Tensor<5, Bool>],
        gru: &[GruStepCost],
        truth: Option<&GridOccupancy>,
    ) {
        let Some(first) = masks.first() else {
            return;
        };
        self.add_host(first.dims()[0], &host_masks(masks), gru, truth);
    }

    /// [`Self::add_batch`] on host masks (`batch` samples each).
    ///
    /// # Panics
    /// As [`Self::add_batch`].
    pub fn add_host(
        &mut self,
        batch: usize,
        masks: &[Vec<bool>],
        gru: &[GruStepCost],
        truth: Option<&GridOccupancy>,
    ) {
        if self.masks.is_empty() {
            self.masks = vec![MaskCounts::default(); masks.len()];
            self.steps = vec![GruStepCost::default(); gru.len()];
        }
        assert_eq!(self.masks.len(), masks.len(), "masks per batch");
        assert_eq!(self.steps.len(), gru.len(), "GRU steps per batch");
        self.samples += batch as u64;
        for (acc, m) in self.masks.iter_mut().zip(masks) {
            acc.add(&MaskCounts::of(m, truth));
        }
        for (acc, s) in self.steps.iter_mut().zip(gru) {
            acc.active += s.active;
            acc.candidate_outputs += s.candidate_outputs;
            acc.macs += s.macs;
            acc.dense_macs += s.dense_macs;
        }
    }

    /// Samples added so far.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// The report of everything added so far.
    pub fn report(&self) -> MaskReport {
        let per_sample = |v: f64| v / self.samples.max(1) as f64;
        let quality = |t: usize| {
            self.masks
                .get(t)
                .map(MaskCounts::quality)
                .unwrap_or_default()
        };
        MaskReport {
            m0: quality(0),
            steps: self
                .steps
                .iter()
                .enumerate()
                .map(|(t, s)| StepQuality {
                    mask: quality(t),
                    active: per_sample(s.active as f64),
                    candidate_outputs: per_sample(s.candidate_outputs as f64),
                    macs: per_sample(s.macs as f64),
                    dense_macs: per_sample(s.dense_macs as f64),
                })
                .collect(),
            r#final: quality(self.masks.len().saturating_sub(1)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Six voxels, the last unknown. Ground truth occupied = {0, 1, 2}; mask = {1, 2, 3, 5}.
    /// Known: TP = {1, 2}, FP = {3}, FN = {0}; voxel 5 is in the mask but unknown, so it counts for coverage
    /// only. Coverage 4/6, precision 2/3, recall 2/3, IoU 2/4.
    fn hand_made() -> (Vec<bool>, GridOccupancy) {
        let mask = vec![false, true, true, true, false, true];
        let truth = GridOccupancy {
            dims: [1, 1, 2, 3],
            occupied: vec![true, true, true, false, false, false],
            valid: vec![true, true, true, true, true, false],
        };
        (mask, truth)
    }

    #[test]
    fn counts_and_ratios_by_hand() {
        let (mask, truth) = hand_made();
        let c = MaskCounts::of(&mask, Some(&truth));
        assert_eq!(
            (
                c.voxels,
                c.in_mask,
                c.true_positive,
                c.false_positive,
                c.false_negative
            ),
            (6, 4, 2, 1, 1)
        );
        let q = c.quality();
        assert_eq!(q.coverage, 4.0 / 6.0);
        assert_eq!(q.precision, Some(2.0 / 3.0));
        assert_eq!(q.recall, Some(2.0 / 3.0));
        assert_eq!(q.iou, Some(0.5));
        let no_truth = MaskCounts::of(&mask, None).quality();
        assert_eq!((no_truth.coverage, no_truth.precision), (4.0 / 6.0, None));
        let empty = MaskCounts::of(&[false; 6], Some(&truth)).quality();
        assert_eq!(
            (empty.coverage, empty.precision, empty.recall, empty.iou),
            (0.0, Some(0.0), Some(0.0), Some(0.0))
        );
    }

    /// Two batches of one sample: counts pool before the ratios, step costs average per sample.
    /// Batch 1 as [`hand_made`]; batch 2 masks every voxel (TP 3, FP 2, FN 0). m0 pooled: coverage 10/12,
    /// precision 5/8, recall 5/6, IoU 5/9. Step costs 100 and 300 MACs average to 200.
    #[test]
    fn split_pools_counts_and_averages_steps() {
        let (mask, truth) = hand_made();
        let step = |active, macs| GruStepCost {
            active,
            candidate_outputs: 2 * active,
            macs,
            dense_macs: 1000,
            ..GruStepCost::default()
        };
        let mut stats = MaskTally::new();
        stats.add_host(1, &[mask.clone(), mask], &[step(4, 100)], Some(&truth));
        stats.add_host(
            1,
            &[vec![true; 6], vec![false; 6]],
            &[step(6, 300)],
            Some(&truth),
        );
        let r = stats.report();
        assert_eq!(stats.samples(), 2);
        assert_eq!(r.m0.coverage, 10.0 / 12.0);
        assert_eq!(r.m0.precision, Some(5.0 / 8.0));
        assert_eq!(r.m0.recall, Some(5.0 / 6.0));
        assert_eq!(r.m0.iou, Some(5.0 / 9.0));
        assert_eq!(r.steps.len(), 1);
        assert_eq!(r.steps[0].mask, r.m0, "step 0 runs on m0");
        assert_eq!(
            (
                r.steps[0].active,
                r.steps[0].candidate_outputs,
                r.steps[0].macs
            ),
            (5.0, 10.0, 200.0)
        );
        assert_eq!(r.gru_macs(), 200.0);
        assert_eq!(r.steps[0].dense_fraction(), 0.2);
        // final = m1: {1, 2, 3, 5} then nothing: coverage 4/12, TP 2, FP 1, FN 1 + 3.
        assert_eq!(r.r#final.coverage, 4.0 / 12.0);
        assert_eq!(r.r#final.recall, Some(2.0 / 6.0));
        let json = serde_json::to_value(&r).unwrap();
        for key in [
            "coverage",
            "precision",
            "recall",
            "iou",
            "active",
            "candidate_outputs",
            "macs",
            "dense_macs",
        ] {
            assert!(json["steps"][0].get(key).is_some(), "steps[0].{key}");
        }
        assert!(json["m0"]["iou"].is_number() && json["final"]["coverage"].is_number());
    }

    /// The tensor path reads `[b, 1, X, Y, Z]` masks in C order, like the ground truth.
    #[test]
    fn batch_of_tensors() {
        let device = Device::flex();
        let (mask, truth) = hand_made();
        let m = Tensor::<5, Bool>::from_data(TensorData::new(mask, [1, 1, 1, 2, 3]), &device);
        let mut stats = MaskTally::new();
        stats.add_batch(&[m], &[], Some(&truth));
        assert_eq!(stats.report().m0.iou, Some(0.5));
        assert!(stats.report().steps.is_empty());
    }
}
