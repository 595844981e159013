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

/// The label counts of one block, and the labels that occur in it (each once).
///
/// The rules only look at the labels present, so that a block costs its `ds³` voxels rather than a scan and a
/// clearing of all 256 bins: data loading downsamples every training sample twice.
struct BlockHistogram {
    counts: [u32; 256],
    present: Vec<u8>,
    /// The label being counted and how many of it, not yet in `counts`: long runs of one label then cost
    /// a register increment per voxel rather than a dependent store.
    run: (u8, u32),
}

impl BlockHistogram {
    fn new() -> Self {
        Self {
            counts: [0; 256],
            present: Vec::new(),
            run: (0, 0),
        }
    }

    fn add(&mut self, label: u8, n: u32) {
        if label == self.run.0 {
            self.run.1 += n;
        } else {
            self.flush();
            self.run = (label, n);
        }
    }

    /// Moves the pending run into `counts`.
    fn flush(&mut self) {
        let (label, n) = std::mem::take(&mut self.run);
        if n > 0 {
            let count = &mut self.counts[usize::from(label)];
            if *count == 0 {
                self.present.push(label);
            }
            *count += n;
        }
    }

    /// Empties the histogram for the next block.
    fn clear(&mut self) {
        for l in self.present.drain(..) {
            self.counts[usize::from(l)] = 0;
        }
    }

    fn count(&self, label: u8) -> u32 {
        self.counts[usize::from(label)]
    }

    /// The most frequent label in `1..=254` (ties to the smallest id), or `None` if the block has none.
    fn most_frequent_semantic(&self) -> Option<u8> {
        self.present
            .iter()
            .copied()
            .filter(|&l| l != 0 && l != IGNORE_LABEL)
            .map(|l| (self.count(l), std::cmp::Reverse(l)))
            .max()
            .map(|(_, std::cmp::Reverse(l))| l)
    }
}

/// Whether every value of `row` is `label`, compared eight and four bytes at a time.
fn is_filled_with(row: &[u8], label: u8) -> bool {
    let mut words = row.chunks_exact(8);
    let mut rest = words.remainder().chunks_exact(4);
    let word = |w: &[u8]| u64::from_ne_bytes(w.try_into().expect("chunks of 8"));
    let half = |w: &[u8]| u32::from_ne_bytes(w.try_into().expect("chunks of 4"));
    words.all(|w| word(w) == u64::from_ne_bytes([label; 8]))
        && rest.all(|w| half(w) == u32::from_ne_bytes([label; 4]))
        && rest.remainder().iter().all(|&l| l == label)
}

/// Runs `rule` on the label histogram of every `ds³` block, C order over the output grid.
fn pool_blocks(
    labels: &[u8],
    dims: [usize; 3],
    ds: usize,
    rule: impl Fn(&BlockHistogram) -> u8,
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
    // One output z-row of blocks at a time, reading its input rows whole: the grid is read front to back
    // (NYU's is 8.3 MB, beyond the caches), where block by block it would jump between 16 rows per block.
    let mut hists: Vec<BlockHistogram> = (0..out_dims[2]).map(|_| BlockHistogram::new()).collect();
    for a in 0..out_dims[0] {
        for b in 0..out_dims[1] {
            for x in a * ds..(a + 1) * ds {
                for y in b * ds..(b + 1) * ds {
                    let start = flat_index(dims, [x, y, 0]);
                    let line = &labels[start..start + dims[2]];
                    for (hist, row) in hists.iter_mut().zip(line.chunks_exact(ds)) {
                        if is_filled_with(row, row[0]) {
                            hist.add(row[0], ds as u32);
                        } else {
                            for &l in row {
                                hist.add(l, 1);
                            }
                        }
                    }
                }
            }
            for hist in &mut hists {
                hist.flush();
                out.push(rule(hist));
                hist.clear();
            }
        }
    }
    Ok(out)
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
        let (n0, n255) = (hist.count(0), hist.count(IGNORE_LABEL));
        if f64::from(n0 + n255) > threshold {
            if n0 > n255 { 0 } else { IGNORE_LABEL }
        } else {
            // Fewer than 95% empty/unknown voxels means at least one semantic voxel exists.
            hist.most_frequent_semantic().unwrap_or(IGNORE_LABEL)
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
        hist.most_frequent_semantic()
            .unwrap_or(if hist.count(0) > 0 { 0 } else { IGNORE_LABEL })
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

    /// Every block's histogram, as the row-run traversal counts it, equals a plain count of its voxels, on a
    /// grid of random runs (as label volumes come) at factors 2 to 16: filled and mixed rows of every width.
    #[test]
    fn block_histograms_match_a_plain_count() {
        let dims = [16, 16, 48];
        let n: usize = dims.iter().product();
        let mut labels = Vec::with_capacity(n);
        let mut state = 0x2545_f491_4f6c_dd1d_u64;
        while labels.len() < n {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            let label = [0, 0, 0, 255, 255, 1, 2, 7][(state >> 61) as usize];
            let run = 1 + (state >> 20) as usize % 40;
            labels.extend(std::iter::repeat_n(label, run));
        }
        labels.truncate(n);
        for ds in [2, 4, 8, 16] {
            let counted = std::cell::RefCell::new(Vec::new());
            pool_blocks(&labels, dims, ds, |hist| {
                let mut present: Vec<(u8, u32)> =
                    hist.present.iter().map(|&l| (l, hist.count(l))).collect();
                present.sort_unstable();
                counted.borrow_mut().push(present);
                0
            })
            .unwrap();
            let out = dims.map(|d| d / ds);
            let mut plain = Vec::new();
            for a in 0..out[0] {
                for b in 0..out[1] {
                    for c in 0..out[2] {
                        let mut counts = [0u32; 256];
                        for x in a * ds..(a + 1) * ds {
                            for y in b * ds..(b + 1) * ds {
                                for z in c * ds..(c + 1) * ds {
                                    counts[usize::from(labels[flat_index(dims, [x, y, z])])] += 1;
                                }
                            }
                        }
                        plain.push(
                            (0..=255u8)
                                .filter(|&l| counts[usize::from(l)] > 0)
                                .map(|l| (l, counts[usize::from(l)]))
                                .collect::<Vec<_>>(),
                        );
                    }
                }
            }
            assert_eq!(counted.into_inner(), plain, "factor {ds}");
        }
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
