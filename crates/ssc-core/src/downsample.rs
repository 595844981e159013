//! Label downsampling: MonoScene's 95%-empty rule and LMSCNet's majority pooling.
//!
//! Both take a C-order `u8` label grid of shape `dims`, a block factor `ds` that divides every dimension, and
//! return the `dims / ds` grid (C order). They differ on sparse blocks (docs/data-formats.md §1a, §1b):
//! * [`downsample_label`] (`_downsample_label` of AICNet/MonoScene; NYU 1:4 and 1:16, KITTI 1:8): a block whose
//!   empty (0) plus unknown (255) voxels are **more than 95%** of its `ds³` becomes 0 if `n0 > n255`, else 255
//!   (a tie gives 255); any other block becomes its most frequent label in `1..=254` (ties to the smallest id).
//! * [`majority_pooling`] (LMSCNet's `.label_1_x` files, unused by MonoScene): any semantic label present wins
//!   (most frequent, ties to the smallest id); else 0 if any 0; else 255.
//!
//! ```
//! use ssc_core::downsample::{downsample_label, majority_pooling};
//! // One 2×2×2 block: seven empty voxels and one car (1). 7 + 0 > 0.95 · 8 = 7.6 is false, so the car wins.
//! let block = [0, 0, 0, 0, 0, 0, 0, 1];
//! assert_eq!(downsample_label(&block, [2, 2, 2], 2).unwrap(), vec![1]);
//! assert_eq!(majority_pooling(&block, [2, 2, 2], 2).unwrap(), vec![1]);
//! ```

use crate::grid::flat_index;
use crate::labels::IGNORE_LABEL;

/// MonoScene's empty-block threshold: a block is empty/unknown when `n0 + n255 > 0.95 · ds³`.
pub const EMPTY_FRACTION: f64 = 0.95;

/// Errors of label downsampling.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum DownsampleError {
    /// The factor does not divide every dimension (or is 0).
    #[error("grid {dims:?} is not divisible by downsample factor {factor}")]
    NotDivisible {
        /// Grid dims.
        dims: [usize; 3],
        /// Block factor.
        factor: usize,
    },
    /// The label buffer does not match the dims.
    #[error("label buffer has {actual} values, grid {dims:?} needs {}", dims.iter().product::<usize>())]
    Size {
        /// Grid dims.
        dims: [usize; 3],
        /// Number of labels given.
        actual: usize,
    },
}

/// Runs `rule` on the 256-bin label histogram of every `ds³` block, C order over the output grid.
fn pool_blocks(
    labels: &[u8],
    dims: [usize; 3],
    ds: usize,
    rule: impl Fn(&[u32; 256]) -> u8,
) -> Result<Vec<u8>, DownsampleError> {
    if ds == 0 || dims.iter().any(|d| d % ds != 0) {
        return Err(DownsampleError::NotDivisible { dims, factor: ds });
    }
    if labels.len() != dims.iter().product::<usize>() {
        return Err(DownsampleError::Size {
            dims,
            actual: labels.len(),
        });
    }
    let out_dims = dims.map(|d| d / ds);
    let mut out = Vec::with_capacity(out_dims.iter().product());
    let mut hist = [0u32; 256];
    for a in 0..out_dims[0] {
        for b in 0..out_dims[1] {
            for c in 0..out_dims[2] {
                hist.fill(0);
                for x in a * ds..(a + 1) * ds {
                    for y in b * ds..(b + 1) * ds {
                        let row = flat_index(dims, [x, y, c * ds]);
                        for &l in &labels[row..row + ds] {
                            hist[usize::from(l)] += 1;
                        }
                    }
                }
                out.push(rule(&hist));
            }
        }
    }
    Ok(out)
}

/// The most frequent label in `1..=254` (ties to the smallest id), or `None` if the block has none.
fn most_frequent_semantic(hist: &[u32; 256]) -> Option<u8> {
    let mut best: Option<(u8, u32)> = None;
    for label in 1..IGNORE_LABEL {
        let n = hist[usize::from(label)];
        if n > 0 && best.is_none_or(|(_, m)| n > m) {
            best = Some((label, n));
        }
    }
    best.map(|(l, _)| l)
}

/// MonoScene/AICNet `_downsample_label`: the 95% rule (see the module docs).
///
/// # Shapes
/// `labels`: C-order `dims` → C-order `dims / ds`.
///
/// # Errors
/// [`DownsampleError`] if `ds` does not divide `dims` or the buffer length is wrong.
pub fn downsample_label(
    labels: &[u8],
    dims: [usize; 3],
    ds: usize,
) -> Result<Vec<u8>, DownsampleError> {
    let threshold = EMPTY_FRACTION * (ds * ds * ds) as f64;
    pool_blocks(labels, dims, ds, |hist| {
        let (n0, n255) = (hist[0], hist[usize::from(IGNORE_LABEL)]);
        if f64::from(n0 + n255) > threshold {
            if n0 > n255 { 0 } else { IGNORE_LABEL }
        } else {
            // Fewer than 95% empty/unknown voxels means at least one semantic voxel exists.
            most_frequent_semantic(hist).unwrap_or(IGNORE_LABEL)
        }
    })
}

/// LMSCNet's `majority_pooling` (see the module docs).
///
/// # Shapes
/// `labels`: C-order `dims` → C-order `dims / ds`.
///
/// # Errors
/// [`DownsampleError`] if `ds` does not divide `dims` or the buffer length is wrong.
pub fn majority_pooling(
    labels: &[u8],
    dims: [usize; 3],
    ds: usize,
) -> Result<Vec<u8>, DownsampleError> {
    pool_blocks(labels, dims, ds, |hist| {
        most_frequent_semantic(hist).unwrap_or(if hist[0] > 0 { 0 } else { IGNORE_LABEL })
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::npy::reference::{dims3 as dims, load, u8s as labels};

    fn reference() -> serde_json::Value {
        load("downsample_label.json")
    }

    /// Both `cases` (NYU-like ds 4 with hand-made blocks, KITTI-like float32 ds 8) match MonoScene exactly.
    #[test]
    fn downsample_label_matches_reference() {
        let r = reference();
        for case in r["cases"].as_array().unwrap() {
            let ds = case["downscale"].as_u64().unwrap() as usize;
            let got = downsample_label(&labels(&case["input"]), dims(&case["input"]), ds).unwrap();
            assert_eq!(got, labels(&case["output"]), "{}", case["name"]);
        }
    }

    /// LMSCNet's rule with k = 2 and k = 8 on the KITTI-like input matches its (float64) outputs.
    #[test]
    fn majority_pooling_matches_reference() {
        let r = reference();
        let input = &r["cases"][1]["input"];
        for case in r["majority_pooling_cases_LMSCNet_rule_unused_by_MonoScene"]
            .as_array()
            .unwrap()
        {
            let k = case["k_size"].as_u64().unwrap() as usize;
            let got = majority_pooling(&labels(input), dims(input), k).unwrap();
            assert_eq!(got, labels(&case["output"]), "{}", case["name"]);
        }
    }

    /// Hand cases on one 4³ = 64 block (threshold 60.8): 61 zeros + 3 sevens → 0; 60 zeros + 4 sevens → 7;
    /// 32 zeros + 32 unknown → 255 (tie); 5 fours + 5 twos + 54 zeros → 2 (tie to the smaller id).
    #[test]
    fn hand_cases_95_percent_rule() {
        let block = |parts: &[(u8, usize)]| -> Vec<u8> {
            parts
                .iter()
                .flat_map(|&(l, n)| std::iter::repeat_n(l, n))
                .collect()
        };
        let run = |v: Vec<u8>| downsample_label(&v, [4, 4, 4], 4).unwrap()[0];
        assert_eq!(run(block(&[(0, 61), (7, 3)])), 0);
        assert_eq!(run(block(&[(0, 60), (7, 4)])), 7);
        assert_eq!(run(block(&[(0, 32), (255, 32)])), 255);
        assert_eq!(run(block(&[(4, 5), (2, 5), (0, 54)])), 2);
        // Majority pooling: a single semantic voxel wins; all-unknown stays 255; one 0 among 255s gives 0.
        let mp = |v: Vec<u8>| majority_pooling(&v, [4, 4, 4], 4).unwrap()[0];
        assert_eq!(mp(block(&[(0, 63), (9, 1)])), 9);
        assert_eq!(mp(block(&[(255, 64)])), 255);
        assert_eq!(mp(block(&[(255, 63), (0, 1)])), 0);
    }

    #[test]
    fn rejects_bad_shapes() {
        assert!(matches!(
            downsample_label(&[0; 8], [2, 2, 2], 3),
            Err(DownsampleError::NotDivisible { .. })
        ));
        assert!(matches!(
            downsample_label(&[0; 7], [2, 2, 2], 2),
            Err(DownsampleError::Size { .. })
        ));
        assert!(matches!(
            majority_pooling(&[0; 8], [2, 2, 2], 0),
            Err(DownsampleError::NotDivisible { .. })
        ));
    }
}
