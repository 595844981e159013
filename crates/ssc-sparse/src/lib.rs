//! Sparse voxel tensors and sparse 3D convolution (submanifold and regular) on Burn, with fast,
//! deterministic multithreaded CPU kernels and autodiff.
//!
//! MonoMRN's MS-GRU (arXiv:2507.17661, Sec. 3.3, Eqs. 1-4) updates only the voxels of the mask
//! `A`: its gates are submanifold convolutions on `A`, its candidate state a regular sparse
//! convolution from `A` onto `D(A)`, `A` dilated by the kernel.
//!
//! - [`ActiveSet`]: the active sites `(batch, x, y, z)` with a coordinate index (a dense grid of
//!   rows for bounded grids, a hash map for huge ones) and a cache of rulebooks.
//! - [`Rulebook`]: `Rulebook::submanifold` / `Rulebook::regular` (cached, `Arc`-shared, so the
//!   three GRU convolutions over both iterations build one of each); exposes `D(A)`
//!   ([`Rulebook::output_set`]) and where `A` sits in it ([`Rulebook::input_positions_in_output`]),
//!   and [`MacCount`]s.
//! - [`SparseTensor`]: feature rows on a set; differentiable gather from a dense
//!   `[B, C, X, Y, Z]` tensor and scatter back.
//! - [`SubmConv3d`] / [`SparseConv3d`]: Burn modules (`Conv3d` weight layout). On Flex they run
//!   the hand-written kernels of [`kernels`] with a custom backward ([`ops::fast`]); on any other
//!   backend the same maths is composed from Burn ops ([`ops::composed`]).
//! - [`dense_conv3d`] / [`dense_conv_transpose3d`]: dense 3D convolution of any kernel shape and
//!   stride, and its transpose, on the same micro-kernel ([`kernels`]; strided ones over their
//!   stride phases), with their own backward ([`ops::dense`]): MonoMRN runs its dense
//!   convolutions through them instead of Flex's im2col.
//! - [`reference`](mod@reference): the dense, slow oracle every test compares against.
//!
//! # Example: one MS-GRU-like step
//! ```
//! use std::sync::Arc;
//! use burn::tensor::{Device, Distribution, IndexingUpdateOp, Tensor, activation};
//! use ssc_sparse::{Rulebook, SparseConv3dConfig, SparseTensor, SubmConv3dConfig};
//! use ssc_sparse::{active_set_from_mask, index_tensor};
//!
//! # fn main() -> Result<(), ssc_sparse::SparseError> {
//! let device = Device::flex().autodiff();
//! let (hidden, input) = (8, 4);
//! let h = Tensor::<5>::random([1, hidden, 6, 5, 4], Distribution::Normal(0.0, 1.0), &device);
//! let x = Tensor::<5>::random([1, input, 6, 5, 4], Distribution::Normal(0.0, 1.0), &device);
//! let mask = h.clone().narrow(1, 0, 1).greater_elem(0.5); // [B, 1, X, Y, Z]
//! let a = Arc::new(active_set_from_mask(&mask)?);
//!
//! // z, r = sigmoid(SubConv_A([h, x])): both gates fused into one conv with 2 * hidden outputs.
//! let gates = SubmConv3dConfig::new([hidden + input, 2 * hidden]).init(&device);
//! let h_a = SparseTensor::from_dense(h.clone(), a.clone())?.into_features();
//! let x_a = SparseTensor::from_dense(x, a.clone())?.into_features();
//! let hx = SparseTensor::new(a.clone(), Tensor::cat(vec![h_a.clone(), x_a.clone()], 1))?;
//! let zr = activation::sigmoid(gates.forward(&hx).into_features());
//! let (z, r) = (zr.clone().narrow(1, 0, hidden), zr.narrow(1, hidden, hidden));
//!
//! // h' = tanh(SConv from A onto D(A) of [r * h, x]).
//! let candidate = SparseConv3dConfig::new([hidden + input, hidden]).init(&device);
//! let rx = SparseTensor::new(a.clone(), Tensor::cat(vec![r * h_a.clone(), x_a], 1))?;
//! let h_cand = candidate.forward(&rx); // its set is D(A)
//! let h_cand_f = activation::tanh(h_cand.features().clone());
//!
//! // On A: (1 - z) h + z h'; on D(A) \ A: h'; elsewhere the old h.
//! let rulebook = Rulebook::regular(&a, 3)?; // cached: the conv above built it
//! let in_d = index_tensor(rulebook.input_positions_in_output(), &device);
//! let h_cand_a = h_cand_f.clone().select(0, in_d.clone());
//! let blend = (z.clone().neg() + 1.0) * h_a + z * h_cand_a.clone();
//! let on_d = h_cand_f.select_assign(0, in_d, blend - h_cand_a, IndexingUpdateOp::Add);
//! let h_t = h_cand.with_features(on_d)?.scatter_onto(h)?;
//! assert_eq!(h_t.dims(), [1, hidden, 6, 5, 4]);
//! let _grads = h_t.sum().backward();
//! # Ok(())
//! # }
//! ```
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod active_set;
pub mod bench;
pub mod conv3d;
pub mod error;
pub mod kernels;
pub mod ops;
pub mod reference;
pub mod rulebook;
pub mod sparse_tensor;
#[cfg(test)]
mod testutil;

pub use active_set::{ActiveSet, IndexKind};
pub use conv3d::{SparseConv3d, SparseConv3dConfig, SubmConv3d, SubmConv3dConfig, offset_major};
pub use error::SparseError;
pub use ops::composed::index_tensor;
pub use ops::dense::{dense_conv_transpose3d, dense_conv3d};
pub use ops::{ConvPath, sparse_conv3d};
pub use rulebook::{MacCount, Rulebook, RulebookKind};
pub use sparse_tensor::{SparseTensor, active_set_from_mask, host_bools};
