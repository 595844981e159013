//! SSC metrics exactly as MonoScene's `SSCMetrics`: dataset-level TP/FP/FN over labelled voxels.
//!
//! Protocol (docs/data-formats.md §1d):
//! * only voxels with ground truth ≠ 255 count, over the whole grid (no FOV or occlusion mask);
//! * counts are summed over every batch of the split (micro accumulation), so batch size and file order do not
//!   change the result: [`SscMetrics::add_batch`] per grid, [`SscMetrics::merge`] to combine per-thread
//!   accumulators;
//! * completion: occupied = label > 0; precision = tp/(tp+fp), recall = tp/(tp+fn), IoU = tp/(tp+fp+fn), all
//!   three 0 when the accumulated tp is 0;
//! * SSC: `IoU_c = tp_c / (tp_c + fp_c + fn_c + 1e-5)`; mIoU is the mean over classes 1..C−1, including
//!   classes that never occur (IoU 0).
//!
//! [`MetricReport`] is the metric JSON of docs/design.md §5, `{"completion": {"precision", "recall", "iou"},
//! "ssc": {"iou": [...], "miou"}, "classes": [...]}` (fractions in [0, 1]), plus the raw `counts` so reports
//! can be checked and combined.
//!
//! ```
//! use ssc_core::metrics::SscMetrics;
//! let mut m = SscMetrics::new(3);
//! // gt: empty, class 1, class 2, ignored; pred: 1, 1, 0, 2.
//! m.add_batch(&[1, 1, 0, 2], &[0, 1, 2, 255]).unwrap();
//! let r = m.report(&["empty", "a", "b"]);
//! // Completion: tp 1 (voxel 1), fp 1 (voxel 0), fn 1 (voxel 2) → precision 1/2, recall 1/2, IoU 1/3.
//! assert_eq!(r.completion.precision, 0.5);
//! assert!((r.completion.iou - 1.0 / 3.0).abs() < 1e-15);
//! // Class 1: tp 1, fp 1 → IoU 1/(2 + 1e-5); class 2: fn 1 → 0.
//! assert!((r.ssc.iou[1] - 1.0 / (2.0 + 1e-5)).abs() < 1e-15);
//! assert!((r.ssc.miou - r.ssc.iou[1] / 2.0).abs() < 1e-15);
//! ```

use serde::{Deserialize, Serialize};

use crate::labels::IGNORE_LABEL;

/// MonoScene's epsilon in the SSC IoU denominator (the official KITTI script uses 1e-15).
pub const SSC_IOU_EPSILON: f64 = 1e-5;

/// Interleaved histogram tables in [`SscMetrics::add_batch`].
const LANES: usize = 4;
/// Voxels per pass before the u32 lane tables are flushed into u64 (so no lane can overflow).
const LANE_FLUSH_VOXELS: usize = 1 << 30;

/// The error for the first voxel that breaks the label rules (only called when the histogram found one).
fn first_bad_voxel(pred: &[u8], gt: &[u8], num_classes: usize) -> MetricsError {
    for (index, (&p, &g)) in pred.iter().zip(gt).enumerate() {
        if g == IGNORE_LABEL {
            continue;
        }
        if usize::from(g) >= num_classes {
            return MetricsError::GtLabel {
                index,
                label: g,
                num_classes,
            };
        }
        if usize::from(p) >= num_classes {
            return MetricsError::PredLabel {
                index,
                label: p,
                num_classes,
            };
        }
    }
    MetricsError::LengthMismatch {
        pred: pred.len(),
        gt: gt.len(),
    }
}

/// Errors of metric accumulation.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum MetricsError {
    /// Prediction and ground truth have different voxel counts.
    #[error("prediction has {pred} voxels, ground truth {gt}")]
    LengthMismatch {
        /// Prediction length.
        pred: usize,
        /// Ground-truth length.
        gt: usize,
    },
    /// A counted voxel's predicted label is not a class.
    #[error("predicted label {label} at voxel {index} is not a class (0..{num_classes})")]
    PredLabel {
        /// Flat voxel index.
        index: usize,
        /// The label.
        label: u8,
        /// C.
        num_classes: usize,
    },
    /// A ground-truth label is neither a class nor 255.
    #[error(
        "ground-truth label {label} at voxel {index} is neither a class (0..{num_classes}) nor 255"
    )]
    GtLabel {
        /// Flat voxel index.
        index: usize,
        /// The label.
        label: u8,
        /// C.
        num_classes: usize,
    },
    /// Two accumulators of different class counts were merged.
    #[error("cannot merge metrics of {left} and {right} classes")]
    ClassCount {
        /// Classes of `self`.
        left: usize,
        /// Classes of the other accumulator.
        right: usize,
    },
}

/// Accumulated confusion counts over a split. `confusion[p * C + g]` counts voxels predicted `p` with ground
/// truth `g` (ground truth 255 excluded).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SscMetrics {
    num_classes: usize,
    confusion: Vec<u64>,
}

/// Completion (scene completion, occupied vs empty) scores.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CompletionScores {
    /// tp / (tp + fp).
    pub precision: f64,
    /// tp / (tp + fn).
    pub recall: f64,
    /// tp / (tp + fp + fn).
    pub iou: f64,
}

/// Semantic scores.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SemanticScores {
    /// IoU per class, class 0 first.
    pub iou: Vec<f64>,
    /// Mean of `iou[1..]`.
    pub miou: f64,
}

/// Raw counts behind a report.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct MetricCounts {
    /// Voxels counted (ground truth ≠ 255).
    pub voxels: u64,
    /// Completion `[tp, fp, fn]`.
    pub completion: [u64; 3],
    /// Per-class true positives.
    pub tp: Vec<u64>,
    /// Per-class false positives.
    pub fp: Vec<u64>,
    /// Per-class false negatives.
    pub r#fn: Vec<u64>,
}

/// The metric JSON of docs/design.md §5 (values are fractions in [0, 1]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MetricReport {
    /// Scene-completion scores.
    pub completion: CompletionScores,
    /// Semantic scene-completion scores.
    pub ssc: SemanticScores,
    /// Class names, index = label id.
    pub classes: Vec<String>,
    /// The counts the scores come from.
    #[serde(default)]
    pub counts: MetricCounts,
}

impl SscMetrics {
    /// An empty accumulator for `num_classes` classes (labels `0..num_classes`).
    pub fn new(num_classes: usize) -> Self {
        Self {
            num_classes,
            confusion: vec![0; num_classes * num_classes],
        }
    }

    /// Number of classes C.
    pub fn num_classes(&self) -> usize {
        self.num_classes
    }

    /// Adds one batch (any number of grids, flattened): `pred` are argmax labels, `gt` labels with 255 = ignore.
    /// On error nothing is added.
    ///
    /// # Errors
    /// [`MetricsError`] for different lengths, a gt label ≥ C other than 255, or a pred label ≥ C on a
    /// counted voxel (pred labels where gt = 255 are not looked at).
    pub fn add_batch(&mut self, pred: &[u8], gt: &[u8]) -> Result<(), MetricsError> {
        if pred.len() != gt.len() {
            return Err(MetricsError::LengthMismatch {
                pred: pred.len(),
                gt: gt.len(),
            });
        }
        let c = self.num_classes;
        // Histogram over (pred bin, gt bin) without data-dependent branches: gt bins are the classes, then
        // "ignore" (255) and "not a label"; pred bins are the classes, then "not a class". Four interleaved
        // tables break the store-to-load chains of runs of equal voxels. Validation reads the histogram.
        let (rows, cols) = (c + 1, c + 2);
        let (gt_ignore, gt_bad, pred_bad) = (c, c + 1, c);
        let gt_bin: [usize; 256] = std::array::from_fn(|g| match g {
            g if g < c => g,
            g if g == usize::from(IGNORE_LABEL) => gt_ignore,
            _ => gt_bad,
        });
        let pred_bin: [usize; 256] = std::array::from_fn(|p| if p < c { p } else { pred_bad });
        let stride = rows * cols;
        let bin = |p: u8, g: u8| pred_bin[usize::from(p)] * cols + gt_bin[usize::from(g)];
        let mut hist = vec![0u64; stride];
        let mut lanes = vec![0u32; LANES * stride];
        for (pc, gc) in pred
            .chunks(LANE_FLUSH_VOXELS)
            .zip(gt.chunks(LANE_FLUSH_VOXELS))
        {
            let mut quads_p = pc.chunks_exact(LANES);
            let mut quads_g = gc.chunks_exact(LANES);
            for (p4, g4) in (&mut quads_p).zip(&mut quads_g) {
                for lane in 0..LANES {
                    lanes[lane * stride + bin(p4[lane], g4[lane])] += 1;
                }
            }
            for (&p, &g) in quads_p.remainder().iter().zip(quads_g.remainder()) {
                lanes[bin(p, g)] += 1;
            }
            for lane in lanes.chunks_exact_mut(stride) {
                for (h, l) in hist.iter_mut().zip(lane.iter_mut()) {
                    *h += u64::from(std::mem::take(l));
                }
            }
        }
        let bad_gt = (0..rows).any(|p| hist[p * cols + gt_bad] > 0);
        let bad_pred = (0..c).any(|g| hist[pred_bad * cols + g] > 0);
        if bad_gt || bad_pred {
            return Err(first_bad_voxel(pred, gt, c));
        }
        for p in 0..c {
            for g in 0..c {
                self.confusion[p * c + g] += hist[p * cols + g];
            }
        }
        Ok(())
    }

    /// Adds another accumulator's counts (e.g. a thread's).
    ///
    /// # Errors
    /// [`MetricsError::ClassCount`] if the class counts differ.
    pub fn merge(&mut self, other: &SscMetrics) -> Result<(), MetricsError> {
        if other.num_classes != self.num_classes {
            return Err(MetricsError::ClassCount {
                left: self.num_classes,
                right: other.num_classes,
            });
        }
        for (a, b) in self.confusion.iter_mut().zip(&other.confusion) {
            *a += b;
        }
        Ok(())
    }

    /// `confusion[p][g]`: voxels predicted `p` whose ground truth is `g`.
    pub fn confusion(&self, pred: usize, gt: usize) -> u64 {
        self.confusion[pred * self.num_classes + gt]
    }

    /// The raw counts (completion and per class).
    pub fn counts(&self) -> MetricCounts {
        let c = self.num_classes;
        let at = |p: usize, g: usize| self.confusion[p * c + g];
        let mut counts = MetricCounts {
            voxels: self.confusion.iter().sum(),
            ..Default::default()
        };
        let (mut ctp, mut cfp, mut cfn) = (0, 0, 0);
        for p in 0..c {
            for g in 0..c {
                match (p > 0, g > 0) {
                    (true, true) => ctp += at(p, g),
                    (true, false) => cfp += at(p, g),
                    (false, true) => cfn += at(p, g),
                    (false, false) => {}
                }
            }
        }
        counts.completion = [ctp, cfp, cfn];
        for k in 0..c {
            let tp = at(k, k);
            counts.tp.push(tp);
            counts.fp.push((0..c).map(|g| at(k, g)).sum::<u64>() - tp);
            counts.r#fn.push((0..c).map(|p| at(p, k)).sum::<u64>() - tp);
        }
        counts
    }

    /// Scores and counts (see the module docs); `class_names` label the classes in the report.
    pub fn report<S: AsRef<str>>(&self, class_names: &[S]) -> MetricReport {
        let counts = self.counts();
        let [tp, fp, fne] = counts.completion.map(|v| v as f64);
        let completion = if counts.completion[0] == 0 {
            CompletionScores {
                precision: 0.0,
                recall: 0.0,
                iou: 0.0,
            }
        } else {
            CompletionScores {
                precision: tp / (tp + fp),
                recall: tp / (tp + fne),
                iou: tp / (tp + fp + fne),
            }
        };
        let iou: Vec<f64> = (0..self.num_classes)
            .map(|k| {
                let (tp, fp, fne) = (counts.tp[k], counts.fp[k], counts.r#fn[k]);
                tp as f64 / ((tp + fp + fne) as f64 + SSC_IOU_EPSILON)
            })
            .collect();
        let semantic = &iou[1.min(iou.len())..];
        let miou = if semantic.is_empty() {
            0.0
        } else {
            semantic.iter().sum::<f64>() / semantic.len() as f64
        };
        MetricReport {
            completion,
            ssc: SemanticScores { iou, miou },
            classes: class_names.iter().map(|s| s.as_ref().to_owned()).collect(),
            counts,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labels::LabelSet;
    use crate::npy::reference::{load as reference, u8s, usizes};
    use serde_json::Value;

    fn u64s(v: &Value) -> Vec<u64> {
        usizes(v).into_iter().map(|x| x as u64).collect()
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-14 * b.abs().max(1e-3)
    }

    /// `metrics_this_batch_only` of all four loss files: exact tp/fp/fn and the floats to 1e-14 relative.
    /// The batch is added one sample at a time, which must not change anything (pure accumulation).
    #[test]
    fn matches_monoscene_on_reference_batches() {
        for (file, labels) in [
            ("loss_nyu12_seed0.json", LabelSet::nyu()),
            ("loss_nyu12_seed1.json", LabelSet::nyu()),
            ("loss_kitti20_seed0.json", LabelSet::semantic_kitti()),
            ("loss_kitti20_seed1.json", LabelSet::semantic_kitti()),
        ] {
            let r = reference(file);
            let pred = u8s(&r["outputs"]["y_pred_argmax"]);
            let gt = u8s(&r["inputs"]["target"]);
            let batch = r["inputs"]["target"]["shape"][0].as_u64().unwrap() as usize;
            let per = gt.len() / batch;
            let mut m = SscMetrics::new(labels.num_classes());
            for b in 0..batch {
                m.add_batch(&pred[b * per..(b + 1) * per], &gt[b * per..(b + 1) * per])
                    .unwrap();
            }
            let rep = m.report(&labels.class_names);
            let x = &r["outputs"]["metrics_this_batch_only"];
            let c = &rep.counts;
            assert_eq!(
                c.completion.to_vec(),
                vec![
                    x["completion_tp"].as_u64().unwrap(),
                    x["completion_fp"].as_u64().unwrap(),
                    x["completion_fn"].as_u64().unwrap()
                ]
            );
            assert_eq!(c.tp, u64s(&x["tps"]), "{file}");
            assert_eq!(c.fp, u64s(&x["fps"]), "{file}");
            assert_eq!(c.r#fn, u64s(&x["fns"]), "{file}");
            assert!(
                close(rep.completion.precision, x["precision"].as_f64().unwrap()),
                "{file}"
            );
            assert!(
                close(rep.completion.recall, x["recall"].as_f64().unwrap()),
                "{file}"
            );
            assert!(
                close(rep.completion.iou, x["iou"].as_f64().unwrap()),
                "{file}"
            );
            for (a, b) in rep.ssc.iou.iter().zip(x["iou_ssc"].as_array().unwrap()) {
                assert!(close(*a, b.as_f64().unwrap()), "{file}: {a} vs {b}");
            }
            assert!(
                close(rep.ssc.miou, x["iou_ssc_mean"].as_f64().unwrap()),
                "{file}"
            );
        }
    }

    /// The spec's epsilon example: 361 / (1197 + 1e-5) = 0.301587299068.
    #[test]
    fn epsilon_example() {
        let mut m = SscMetrics::new(2);
        // class 1: 361 tp, 500 fp (gt 0), 336 fn (pred 0): 361 + 500 + 336 = 1197.
        let mut pred = vec![1u8; 361 + 500];
        pred.extend(vec![0u8; 336]);
        let mut gt = vec![1u8; 361];
        gt.extend(vec![0u8; 500]);
        gt.extend(vec![1u8; 336]);
        m.add_batch(&pred, &gt).unwrap();
        let r = m.report(&["empty", "x"]);
        assert!((r.ssc.iou[1] - 0.301587299068).abs() < 1e-12);
        assert_eq!(r.ssc.miou, r.ssc.iou[1]);
    }

    /// No tp: completion scores are all 0; classes never seen have IoU 0 and still count in the mean.
    #[test]
    fn zero_cases_and_merge() {
        let mut a = SscMetrics::new(4);
        a.add_batch(&[0, 0], &[1, 255]).unwrap();
        let r = a.report(&["e", "a", "b", "c"]);
        assert_eq!(
            (
                r.completion.precision,
                r.completion.recall,
                r.completion.iou
            ),
            (0.0, 0.0, 0.0)
        );
        assert_eq!(r.ssc.miou, 0.0);
        let mut b = SscMetrics::new(4);
        b.add_batch(&[2, 2], &[2, 0]).unwrap();
        let mut merged = a.clone();
        merged.merge(&b).unwrap();
        let mut joint = SscMetrics::new(4);
        joint.add_batch(&[0, 0, 2, 2], &[1, 255, 2, 0]).unwrap();
        assert_eq!(merged, joint);
        // mIoU over classes 1..3: (0 + 1/(2 + 1e-5) + 0) / 3.
        let r = joint.report(&["e", "a", "b", "c"]);
        assert!((r.ssc.miou - (1.0 / (2.0 + 1e-5)) / 3.0).abs() < 1e-15);
        assert!(matches!(
            a.merge(&SscMetrics::new(3)),
            Err(MetricsError::ClassCount { .. })
        ));
    }

    #[test]
    fn bad_labels_are_rejected_without_side_effects() {
        let mut m = SscMetrics::new(3);
        assert!(matches!(
            m.add_batch(&[0], &[0, 1]),
            Err(MetricsError::LengthMismatch { .. })
        ));
        assert!(matches!(
            m.add_batch(&[0, 3], &[0, 1]),
            Err(MetricsError::PredLabel {
                index: 1,
                label: 3,
                ..
            })
        ));
        assert!(matches!(
            m.add_batch(&[0, 0], &[0, 7]),
            Err(MetricsError::GtLabel {
                index: 1,
                label: 7,
                ..
            })
        ));
        // A pred 255 on an ignored voxel is fine.
        m.add_batch(&[255], &[255]).unwrap();
        assert_eq!(m, SscMetrics::new(3));
    }

    proptest::proptest! {
        /// The branch-free histogram equals a direct count for any length (remainders of the 4 lanes) and
        /// labels (255 and out-of-range values on ignored voxels included); permuting voxels changes nothing.
        #[test]
        fn histogram_equals_direct_count(
            voxels in proptest::collection::vec((0u8..5, proptest::prop_oneof![0u8..4, proptest::strategy::Just(255u8)]), 0..200)
        ) {
            let c = 4;
            // A pred of 4 is only legal on ignored voxels.
            let pred: Vec<u8> = voxels.iter().map(|&(p, g)| if g == 255 { p } else { p % 4 }).collect();
            let gt: Vec<u8> = voxels.iter().map(|&(_, g)| g).collect();
            let mut m = SscMetrics::new(c);
            m.add_batch(&pred, &gt).unwrap();
            for p in 0..c {
                for g in 0..c {
                    let direct = pred.iter().zip(&gt).filter(|&(&a, &b)| usize::from(a) == p && usize::from(b) == g).count();
                    proptest::prop_assert_eq!(m.confusion(p, g), direct as u64);
                }
            }
            let mut rev = SscMetrics::new(c);
            let (rp, rg): (Vec<u8>, Vec<u8>) = pred.iter().rev().zip(gt.iter().rev()).map(|(&a, &b)| (a, b)).unzip();
            rev.add_batch(&rp, &rg).unwrap();
            proptest::prop_assert_eq!(rev, m);
        }
    }

    #[test]
    fn report_json_shape() {
        let mut m = SscMetrics::new(2);
        m.add_batch(&[1, 0], &[1, 0]).unwrap();
        let v: Value = serde_json::to_value(m.report(&["empty", "x"])).unwrap();
        assert_eq!(v["completion"]["iou"], 1.0);
        assert_eq!(v["ssc"]["iou"].as_array().unwrap().len(), 2);
        assert!(v["ssc"]["miou"].is_f64());
        assert_eq!(v["classes"][1], "x");
        let back: MetricReport = serde_json::from_value(v).unwrap();
        assert_eq!(back.counts.tp, vec![1, 1]);
    }
}
