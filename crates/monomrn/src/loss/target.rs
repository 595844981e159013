//! [`SscTarget`]: a batch of label grids checked and counted for the losses (the one-hot and validity tensors
//! built on demand), and [`GridOccupancy`], their occupancy pooled to the model grid.

use std::sync::Arc;

use burn::prelude::*;

use super::LossError;

/// The ignore label of both datasets (docs/data-formats.md §1a, §1b): voxels with this label count nowhere.
pub const IGNORE_LABEL: u8 = 255;

/// Ground-truth occupancy of a batch on the model grid, host side: what the mask loss is trained on and what
/// the mask statistics ([`crate::mask_report`]) score the masks against.
///
/// Labels at the evaluation grid are pooled by an integer `factor` per axis: a block is occupied if any voxel
/// holds a class `1..`, known (`valid`) unless every voxel is 255 (LMSCNet's majority-pooling rule restricted
/// to occupancy). `factor = 1` keeps the grid.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GridOccupancy {
    /// `[batch, X, Y, Z]` of the model grid.
    pub dims: [usize; 4],
    /// Occupied blocks, C order.
    pub occupied: Vec<bool>,
    /// Blocks whose ground truth is known, C order.
    pub valid: Vec<bool>,
}

impl GridOccupancy {
    /// Pools C-order labels `[batch, X, Y, Z]` (evaluation grid) by `factor`.
    ///
    /// # Errors
    /// [`LossError::LabelCount`] if `labels` does not match `dims` or `dims` is not divisible by `factor`.
    pub fn from_labels(labels: &[u8], dims: [usize; 4], factor: usize) -> Result<Self, LossError> {
        let [batch, x, y, z] = dims;
        if labels.len() != batch * x * y * z
            || factor == 0
            || x % factor + y % factor + z % factor != 0
        {
            return Err(LossError::LabelCount {
                expected: batch * x * y * z,
                actual: labels.len(),
                dims,
            });
        }
        let [mx, my, mz] = [x / factor, y / factor, z / factor];
        let mut occupied = vec![false; batch * mx * my * mz];
        let mut valid = vec![false; batch * mx * my * mz];
        for (i, &label) in labels.iter().enumerate() {
            if label == IGNORE_LABEL {
                continue;
            }
            let (k, rest) = (i % z, i / z);
            let (j, rest) = (rest % y, rest / y);
            let (ii, b) = (rest % x, rest / x);
            let m = ((b * mx + ii / factor) * my + j / factor) * mz + k / factor;
            valid[m] = true;
            occupied[m] |= label != 0;
        }
        Ok(Self {
            dims: [batch, mx, my, mz],
            occupied,
            valid,
        })
    }

    /// The occupied voxels as a mask `[batch, 1, X, Y, Z]` (the oracle m0).
    pub fn occupied_mask(&self, device: &Device) -> Tensor<5, Bool> {
        let [b, x, y, z] = self.dims;
        Tensor::from_data(
            TensorData::new(self.occupied.clone(), [b, 1, x, y, z]),
            device,
        )
    }
}

/// Labels of one batch, prepared on the host once and shared by every loss term.
///
/// # Invariants
/// `class_counts[c]` is the number of voxels of the whole batch labelled `c` and `num_valid` their sum
/// (docs/data-formats.md §1c: the batch is flattened, with no per-sample normalisation). The one-hot and
/// validity tensors are built only when a composed loss asks for them: the fused statistics
/// ([`super::ClassSums::of_upsampled`]) read the labels directly.
#[derive(Debug, Clone)]
pub struct SscTarget {
    /// `[batch, X, Y, Z]`.
    pub dims: [usize; 4],
    /// Number of classes `C` (empty included).
    pub num_classes: usize,
    /// C-order labels (`0..C` or 255).
    pub labels: Arc<[u8]>,
    /// Voxels per class over the batch.
    pub class_counts: Vec<u64>,
    /// Voxels with a label other than 255 over the batch.
    pub num_valid: u64,
}

impl SscTarget {
    /// Checks C-order labels `[batch, X, Y, Z]` (values `0..num_classes` or 255) and counts them.
    ///
    /// # Errors
    /// [`LossError::LabelCount`] if `labels.len()` does not match `dims`, [`LossError::LabelOutOfRange`] for a
    /// label that is neither a class nor 255.
    pub fn from_labels(
        labels: &[u8],
        dims: [usize; 4],
        num_classes: usize,
    ) -> Result<Self, LossError> {
        let [batch, x, y, z] = dims;
        if labels.len() != batch * x * y * z {
            return Err(LossError::LabelCount {
                expected: batch * x * y * z,
                actual: labels.len(),
                dims,
            });
        }
        let mut class_counts = vec![0u64; num_classes];
        for (i, &label) in labels.iter().enumerate() {
            if label == IGNORE_LABEL {
                continue;
            }
            match class_counts.get_mut(usize::from(label)) {
                Some(n) => *n += 1,
                None => {
                    return Err(LossError::LabelOutOfRange {
                        label,
                        voxel: i,
                        num_classes,
                    });
                }
            }
        }
        let num_valid = class_counts.iter().sum();
        Ok(Self {
            dims,
            num_classes,
            labels: labels.into(),
            class_counts,
            num_valid,
        })
    }

    /// One-hot labels `[batch, C, X, Y, Z]`, all zero where the label is 255 (so their sum over classes is
    /// [`Self::valid`]).
    pub fn one_hot(&self, device: &Device) -> Tensor<5> {
        let [batch, x, y, z] = self.dims;
        let per_sample = x * y * z;
        let c = self.num_classes;
        let mut one_hot = vec![0.0f32; batch * c * per_sample];
        for (i, &label) in self.labels.iter().enumerate() {
            if label != IGNORE_LABEL {
                let (b, v) = (i / per_sample, i % per_sample);
                one_hot[(b * c + usize::from(label)) * per_sample + v] = 1.0;
            }
        }
        Tensor::from_data(TensorData::new(one_hot, [batch, c, x, y, z]), device)
    }

    /// `[batch, 1, X, Y, Z]`: 1 where the label is not 255.
    pub fn valid(&self, device: &Device) -> Tensor<5> {
        let [batch, x, y, z] = self.dims;
        let valid: Vec<f32> = self
            .labels
            .iter()
            .map(|&l| f32::from(u8::from(l != IGNORE_LABEL)))
            .collect();
        Tensor::from_data(TensorData::new(valid, [batch, 1, x, y, z]), device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two samples of 1x1x2 voxels, labels [[0, 255], [2, 2]] with 3 classes: counts [1, 0, 2], 3 valid,
    /// the one-hot of the ignored voxel is all zero.
    #[test]
    fn counts_and_one_hot() {
        let device = Device::flex();
        let t = SscTarget::from_labels(&[0, 255, 2, 2], [2, 1, 1, 2], 3).unwrap();
        assert_eq!(t.class_counts, vec![1, 0, 2]);
        assert_eq!(t.num_valid, 3);
        let oh = t.one_hot(&device).into_data().try_to_vec::<f32>().unwrap();
        // sample 0: class 0 -> [1, 0], class 1 -> [0, 0], class 2 -> [0, 0]; sample 1: class 2 -> [1, 1].
        assert_eq!(oh, vec![1., 0., 0., 0., 0., 0., 0., 0., 0., 0., 1., 1.]);
        let valid = t.valid(&device).into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(valid, vec![1., 0., 1., 1.]);
    }

    #[test]
    fn rejects_bad_labels() {
        let err = SscTarget::from_labels(&[0, 7], [1, 1, 1, 2], 3).unwrap_err();
        assert!(
            matches!(
                err,
                LossError::LabelOutOfRange {
                    label: 7,
                    voxel: 1,
                    ..
                }
            ),
            "{err}"
        );
        let err = SscTarget::from_labels(&[0, 1, 2], [1, 1, 1, 2], 3).unwrap_err();
        assert!(
            matches!(
                err,
                LossError::LabelCount {
                    expected: 2,
                    actual: 3,
                    ..
                }
            ),
            "{err}"
        );
    }
}
