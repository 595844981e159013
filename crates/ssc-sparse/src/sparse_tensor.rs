//! Sparse voxel tensors: feature rows (channels last) on an [`ActiveSet`], with differentiable
//! conversion from and to dense `[B, C, X, Y, Z]` Burn tensors.

use std::sync::Arc;

use burn::tensor::{Bool, Device, IndexingUpdateOp, Int, Tensor, TensorData};

use crate::active_set::ActiveSet;
use crate::error::SparseError;

/// Features on the active sites of a batch of grids.
///
/// **Invariant**: `features` has one row per site of `active`, in the same order.
#[derive(Debug, Clone)]
pub struct SparseTensor {
    active: Arc<ActiveSet>,
    features: Tensor<2>,
}

impl SparseTensor {
    /// Pairs feature rows with their sites.
    ///
    /// # Shapes
    /// `features`: `[active.len(), C]`.
    ///
    /// # Errors
    /// [`SparseError::ShapeMismatch`] when the row count differs from the number of sites.
    pub fn new(active: Arc<ActiveSet>, features: Tensor<2>) -> Result<Self, SparseError> {
        let [rows, c] = features.dims();
        if rows != active.len() {
            return Err(SparseError::ShapeMismatch {
                what: "sparse features",
                expected: vec![active.len(), c],
                actual: vec![rows, c],
            });
        }
        Ok(Self { active, features })
    }

    /// Gathers the rows of `dense` at the sites of `active` (differentiable: the gradient
    /// flows back to those voxels of `dense`).
    ///
    /// # Shapes
    /// `dense`: `[B, C, X, Y, Z]` with `B`, `X, Y, Z` those of `active` -> features `[N, C]`.
    ///
    /// # Errors
    /// [`SparseError::ShapeMismatch`] when the batch or grid size differs from the set's.
    pub fn from_dense(dense: Tensor<5>, active: Arc<ActiveSet>) -> Result<Self, SparseError> {
        let [b, c, x, y, z] = dense.dims();
        check_grid(&active, [b, x, y, z], "dense tensor [B, C, X, Y, Z]", c)?;
        let idx = linear_rows(&active, &dense.device());
        let flat = dense.permute([0, 2, 3, 4, 1]).reshape([b * x * y * z, c]);
        Ok(Self {
            features: flat.select(0, idx),
            active,
        })
    }

    /// Gathers `dense` where `mask` is true (sites in raster order).
    ///
    /// # Shapes
    /// `dense`: `[B, C, X, Y, Z]`, `mask`: `[B, 1, X, Y, Z]`.
    ///
    /// # Errors
    /// [`SparseError::ShapeMismatch`] when the shapes disagree.
    pub fn from_dense_mask(dense: Tensor<5>, mask: &Tensor<5, Bool>) -> Result<Self, SparseError> {
        let active = Arc::new(active_set_from_mask(mask)?);
        Self::from_dense(dense, active)
    }

    /// Scatters the features into a zero-filled dense tensor (differentiable).
    ///
    /// # Shapes
    /// -> `[B, C, X, Y, Z]`.
    pub fn to_dense(&self) -> Tensor<5> {
        let [b, c, x, y, z] = self.dense_shape();
        let device = self.features.device();
        let flat = Tensor::<2>::zeros([b * x * y * z, c], &device);
        let idx = linear_rows(&self.active, &device);
        flat.select_assign(0, idx, self.features.clone(), IndexingUpdateOp::Add)
            .reshape([b, x, y, z, c])
            .permute([0, 4, 1, 2, 3])
    }

    /// `base` with its voxels at the active sites replaced by the features (differentiable in
    /// both; `base` gets no gradient at the replaced voxels). This is the MS-GRU's "update only
    /// the masked voxels, keep the rest".
    ///
    /// # Shapes
    /// `base`: `[B, C, X, Y, Z]` -> `[B, C, X, Y, Z]`.
    ///
    /// # Errors
    /// [`SparseError::ShapeMismatch`] when `base` does not match the set and channel count.
    pub fn scatter_onto(&self, base: Tensor<5>) -> Result<Tensor<5>, SparseError> {
        let [b, c, x, y, z] = base.dims();
        check_grid(&self.active, [b, x, y, z], "base tensor [B, C, X, Y, Z]", c)?;
        if c != self.channels() {
            return Err(SparseError::ShapeMismatch {
                what: "base tensor channels",
                expected: vec![self.channels()],
                actual: vec![c],
            });
        }
        let idx = linear_rows(&self.active, &base.device());
        let flat = base.permute([0, 2, 3, 4, 1]).reshape([b * x * y * z, c]);
        let old = flat.clone().select(0, idx.clone());
        Ok(flat
            .select_assign(0, idx, self.features.clone() - old, IndexingUpdateOp::Add)
            .reshape([b, x, y, z, c])
            .permute([0, 4, 1, 2, 3]))
    }

    /// The same sites with other features (e.g. after an element-wise op).
    ///
    /// # Shapes
    /// `features`: `[N, C']`.
    ///
    /// # Errors
    /// As [`SparseTensor::new`].
    pub fn with_features(&self, features: Tensor<2>) -> Result<Self, SparseError> {
        Self::new(self.active.clone(), features)
    }

    /// The active sites.
    pub fn active(&self) -> &Arc<ActiveSet> {
        &self.active
    }

    /// The feature rows `[N, C]`.
    pub fn features(&self) -> &Tensor<2> {
        &self.features
    }

    /// The feature rows `[N, C]`, by value.
    pub fn into_features(self) -> Tensor<2> {
        self.features
    }

    /// Number of channels `C`.
    pub fn channels(&self) -> usize {
        self.features.dims()[1]
    }

    /// `[B, C, X, Y, Z]` of the dense equivalent.
    pub fn dense_shape(&self) -> [usize; 5] {
        let [x, y, z] = self.active.grid();
        [self.active.batch_size(), self.channels(), x, y, z]
    }
}

/// The active set of a boolean `[B, 1, X, Y, Z]` mask (raster order). Reads the mask to the host.
///
/// # Errors
/// [`SparseError::ShapeMismatch`] when the channel axis is not 1.
pub fn active_set_from_mask(mask: &Tensor<5, Bool>) -> Result<ActiveSet, SparseError> {
    let [b, one, x, y, z] = mask.dims();
    if one != 1 {
        return Err(SparseError::ShapeMismatch {
            what: "mask [B, 1, X, Y, Z]",
            expected: vec![b, 1, x, y, z],
            actual: vec![b, one, x, y, z],
        });
    }
    ActiveSet::from_mask(&host_bools(mask), b, [x, y, z])
}

/// A boolean tensor's values on the host, in C order, whatever the backend stores booleans as (Flex natively,
/// wgpu as `u32`).
pub fn host_bools<const D: usize>(t: &Tensor<D, Bool>) -> Vec<bool> {
    t.to_data()
        .convert::<bool>()
        .try_into_vec::<bool>()
        .expect("converted to bool")
}

/// The row of every site in the dense tensor flattened to `[B*X*Y*Z, C]`.
fn linear_rows(active: &ActiveSet, device: &Device) -> Tensor<1, Int> {
    let rows = active.linear_indices();
    let len = rows.len();
    Tensor::<1, Int>::from_data(TensorData::new(rows, [len]), device)
}

fn check_grid(
    active: &ActiveSet,
    bxyz: [usize; 4],
    what: &'static str,
    c: usize,
) -> Result<(), SparseError> {
    let [gx, gy, gz] = active.grid();
    let expected = [active.batch_size(), gx, gy, gz];
    if bxyz != expected {
        return Err(SparseError::ShapeMismatch {
            what,
            expected: vec![expected[0], c, gx, gy, gz],
            actual: vec![bxyz[0], c, bxyz[1], bxyz[2], bxyz[3]],
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// A 1 x 2 x 2 x 1 x 2 grid (B, C, X, Y, Z): channel 0 holds 1..4, channel 1 holds 10..40.
    /// The mask selects (x, y, z) = (0, 0, 1) and (1, 0, 0), raster order gives rows
    /// [ch0, ch1] = [2, 20] and [3, 30].
    #[test]
    fn gather_scatter_round_trip_on_a_hand_checked_grid() {
        let device = Device::flex().autodiff();
        let dense = Tensor::<5>::from_data(
            TensorData::new(
                vec![1.0f32, 2.0, 3.0, 4.0, 10.0, 20.0, 30.0, 40.0],
                [1, 2, 2, 1, 2],
            ),
            &device,
        )
        .require_grad();
        let mask = Tensor::<5, Bool>::from_data(
            TensorData::new(vec![false, true, true, false], [1, 1, 2, 1, 2]),
            &device,
        );
        let sparse = SparseTensor::from_dense_mask(dense.clone(), &mask).unwrap();
        assert_eq!(sparse.active().coords(), &[[0, 0, 0, 1], [0, 1, 0, 0]]);
        assert_eq!(
            values(sparse.features().clone()),
            vec![2.0, 20.0, 3.0, 30.0]
        );
        assert_eq!(
            values(sparse.to_dense()),
            vec![0.0, 2.0, 3.0, 0.0, 0.0, 20.0, 30.0, 0.0]
        );
        // Replace the active voxels of a base of -1 by the features doubled.
        let doubled = sparse
            .with_features(sparse.features().clone() * 2.0)
            .unwrap();
        let base = Tensor::<5>::ones([1, 2, 2, 1, 2], &device).neg();
        let merged = doubled.scatter_onto(base).unwrap();
        assert_eq!(
            values(merged.clone()),
            vec![-1.0, 4.0, 6.0, -1.0, -1.0, 40.0, 60.0, -1.0]
        );
        // d(sum merged)/d(dense) = 2 at the active voxels, 0 elsewhere.
        let grads = merged.sum().backward();
        let g = values(dense.grad(&grads).unwrap());
        assert_eq!(g, vec![0.0, 2.0, 2.0, 0.0, 0.0, 2.0, 2.0, 0.0]);
    }

    #[test]
    fn shape_mismatches_are_errors() {
        let device = Device::flex();
        let set = Arc::new(ActiveSet::new(1, [2, 2, 2], vec![[0, 0, 0, 0]]).unwrap());
        let err = SparseTensor::new(set.clone(), Tensor::<2>::zeros([2, 3], &device)).unwrap_err();
        assert!(matches!(
            err,
            SparseError::ShapeMismatch {
                what: "sparse features",
                ..
            }
        ));
        let err =
            SparseTensor::from_dense(Tensor::<5>::zeros([1, 3, 2, 2, 3], &device), set.clone())
                .unwrap_err();
        assert!(matches!(err, SparseError::ShapeMismatch { .. }), "{err}");
        let ok = SparseTensor::new(set, Tensor::<2>::zeros([1, 3], &device)).unwrap();
        assert!(
            ok.scatter_onto(Tensor::<5>::zeros([1, 4, 2, 2, 2], &device))
                .is_err()
        );
        let mask = Tensor::<5, Bool>::empty([1, 2, 2, 2, 2], &device);
        assert!(
            active_set_from_mask(&mask).is_err(),
            "mask needs one channel"
        );
    }
}
