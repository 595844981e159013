//! The fast path: a Burn backend extension whose forward and backward run
//! [`crate::kernels`] on Flex's `f32` buffers, with a hand-written backward for `Autodiff`.
//!
//! Route (Burn 0.22.1, `extension` feature): `#[backend_extension(Flex, Autodiff)]` generates the
//! `Dispatch` routing of [`SparseConvBackend`]; it is implemented for [`Flex`] (the kernels) and
//! for `Autodiff<B, C>` (records the backward step shared with the dense op, `ops::autodiff`,
//! whose gradients come from [`SparseConvGrad`], implemented for `Flex`). Users reach it through
//! `Tensor::from_dispatch(<Dispatch as SparseConvBackend>::sparse_conv3d(..))`.

use std::sync::Arc;

use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::tensor::{Tensor, TensorData};

use super::autodiff::{ConvGradients, record};
use crate::kernels;
use crate::rulebook::Rulebook;

/// The sparse-convolution forward as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait SparseConvBackend: Backend {
    /// # Shapes
    /// `x`: `[n_in, cin]`, `weight`: `[K^3, cin, cout]`, `bias`: `[cout]` -> `[n_out, cout]`.
    fn sparse_conv3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        rulebook: Arc<Rulebook>,
    ) -> FloatTensor<Self>;
}

/// The gradients of [`SparseConvBackend::sparse_conv3d`] on a concrete backend.
pub trait SparseConvGrad: Backend {
    /// `[n_out, cout]`, `[K^3, cin, cout]` -> `[n_in, cin]`.
    fn sparse_conv3d_x_grad(
        grad: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        rulebook: &Rulebook,
    ) -> FloatTensor<Self>;
    /// `[n_in, cin]`, `[n_out, cout]` -> `[K^3, cin, cout]`.
    fn sparse_conv3d_weight_grad(
        x: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        rulebook: &Rulebook,
    ) -> FloatTensor<Self>;
    /// `[n_out, cout]` -> `[cout]`.
    fn sparse_conv3d_bias_grad(grad: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// A contiguous `f32` view of a Flex tensor (copies only when the layout is strided); also serves the other
/// Flex extensions of the workspace.
pub fn contiguous(t: &FlexTensor) -> FlexTensor {
    if t.as_slice::<f32>().is_some() {
        t.clone()
    } else {
        t.to_contiguous()
    }
}

/// The `f32` values of a contiguous Flex tensor.
///
/// # Panics
/// If the tensor is not `f32` or not contiguous (see [`contiguous`]).
pub fn slice_f32(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>()
        .expect("the router sends only f32 tensors to the fast path")
}

pub(crate) fn dims<const D: usize>(t: &impl TensorMetadata) -> [usize; D] {
    let shape = t.shape();
    assert_eq!(
        shape.num_dims(),
        D,
        "expected a rank-{D} tensor, got shape {shape:?}"
    );
    std::array::from_fn(|i| shape[i])
}

pub(crate) fn wrap(values: Vec<f32>, shape: Vec<usize>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape))
}

impl SparseConvBackend for Flex {
    fn sparse_conv3d(
        x: FlexTensor,
        weight: FlexTensor,
        bias: FlexTensor,
        rulebook: Arc<Rulebook>,
    ) -> FlexTensor {
        let [_, cin] = dims::<2>(&x);
        let [_, _, cout] = dims::<3>(&weight);
        let (x, weight, bias) = (contiguous(&x), contiguous(&weight), contiguous(&bias));
        let out = kernels::conv_forward(
            &rulebook,
            slice_f32(&x),
            cin,
            slice_f32(&weight),
            Some(slice_f32(&bias)),
            cout,
        );
        wrap(out, vec![rulebook.output_len(), cout])
    }
}

impl SparseConvGrad for Flex {
    fn sparse_conv3d_x_grad(
        grad: FlexTensor,
        weight: FlexTensor,
        rulebook: &Rulebook,
    ) -> FlexTensor {
        let [_, cin, cout] = dims::<3>(&weight);
        let (grad, weight) = (contiguous(&grad), contiguous(&weight));
        let g =
            kernels::conv_backward_input(rulebook, slice_f32(&grad), slice_f32(&weight), cin, cout);
        wrap(g, vec![rulebook.input_len(), cin])
    }

    fn sparse_conv3d_weight_grad(
        x: FlexTensor,
        grad: FlexTensor,
        rulebook: &Rulebook,
    ) -> FlexTensor {
        let [_, cin] = dims::<2>(&x);
        let [_, cout] = dims::<2>(&grad);
        let (x, grad) = (contiguous(&x), contiguous(&grad));
        let g = kernels::conv_backward_weight(rulebook, slice_f32(&x), slice_f32(&grad), cin, cout);
        wrap(g, vec![rulebook.kernel_volume(), cin, cout])
    }

    fn sparse_conv3d_bias_grad(grad: FlexTensor) -> FlexTensor {
        let [_, cout] = dims::<2>(&grad);
        let grad = contiguous(&grad);
        wrap(
            kernels::conv_backward_bias(slice_f32(&grad), cout),
            vec![cout],
        )
    }
}

/// The gradients of [`SparseConvBackend::sparse_conv3d`], for the recorded step.
#[derive(Debug)]
struct SparseConvGradients;

impl<B: SparseConvGrad> ConvGradients<B> for SparseConvGradients {
    type Geometry = Arc<Rulebook>;

    fn x_grad(
        grad: FloatTensor<B>,
        weight: FloatTensor<B>,
        rulebook: &Arc<Rulebook>,
    ) -> FloatTensor<B> {
        B::sparse_conv3d_x_grad(grad, weight, rulebook)
    }

    fn weight_grad(
        x: FloatTensor<B>,
        grad: FloatTensor<B>,
        rulebook: &Arc<Rulebook>,
    ) -> FloatTensor<B> {
        B::sparse_conv3d_weight_grad(x, grad, rulebook)
    }

    fn bias_grad(grad: FloatTensor<B>) -> FloatTensor<B> {
        B::sparse_conv3d_bias_grad(grad)
    }
}

impl<B: SparseConvBackend + SparseConvGrad, C: CheckpointStrategy> SparseConvBackend
    for Autodiff<B, C>
{
    fn sparse_conv3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        rulebook: Arc<Rulebook>,
    ) -> FloatTensor<Self> {
        record::<B, C, SparseConvGradients>(x, weight, bias, rulebook, B::sparse_conv3d)
    }
}

/// The fast op on `Tensor`s; a missing bias is a zero constant (no gradient is tracked for it).
///
/// # Shapes
/// As [`crate::ops::sparse_conv3d`].
pub fn sparse_conv3d(
    x: Tensor<2>,
    weight: Tensor<3>,
    bias: Option<Tensor<1>>,
    rulebook: &Arc<Rulebook>,
) -> Tensor<2> {
    let [_, _, cout] = weight.dims();
    let bias = bias.unwrap_or_else(|| Tensor::<1>::zeros([cout], &x.device()));
    Tensor::from_dispatch(<Dispatch as SparseConvBackend>::sparse_conv3d(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
        rulebook.clone(),
    ))
}
