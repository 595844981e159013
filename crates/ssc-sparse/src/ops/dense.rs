//! Dense stride-1 3D convolution on Burn tensors: on Flex `f32` tensors the kernels of
//! [`crate::kernels`] (a backend extension with a hand-written backward, routed as [`super::fast`]
//! is), elsewhere Burn's own `conv3d`.

use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, Flex, backend_extension};
use burn::tensor::Tensor;
use burn::tensor::module::conv3d;
use burn::tensor::ops::ConvOptions;

use super::autodiff::{ConvGradients, record};
use super::conv_fast_path_available;
use super::fast::{contiguous, dims, slice_f32, wrap};
use crate::kernels::{self, DenseConvShape};

/// The dense-convolution forward as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait DenseConvBackend: Backend {
    /// # Shapes
    /// `x`: `[B, cin, X, Y, Z]`, `weight`: `[cout, cin, k0, k1, k2]`, `bias`: `[cout]` ->
    /// `[B, cout, X + 2 p0 - k0 + 1, ...]`.
    fn dense_conv3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        padding: [usize; 3],
    ) -> FloatTensor<Self>;
}

/// The gradients of [`DenseConvBackend::dense_conv3d`] on a concrete backend.
pub trait DenseConvGrad: Backend {
    /// `grad`: `[B, cout, output]`, `weight`: `[cout, cin, kernel]` -> `[B, cin, input]`.
    fn dense_conv3d_x_grad(
        grad: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        padding: [usize; 3],
    ) -> FloatTensor<Self>;
    /// `x`: `[B, cin, input]`, `grad`: `[B, cout, output]` -> `[cout, cin, kernel]`.
    fn dense_conv3d_weight_grad(
        x: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        padding: [usize; 3],
    ) -> FloatTensor<Self>;
    /// `[B, cout, output]` -> `[cout]`.
    fn dense_conv3d_bias_grad(grad: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// The shape of a convolution from its input and weight dims.
fn shape_of(x: [usize; 5], weight: [usize; 5], padding: [usize; 3]) -> DenseConvShape {
    DenseConvShape {
        batch: x[0],
        cin: x[1],
        cout: weight[0],
        input: [x[2], x[3], x[4]],
        kernel: [weight[2], weight[3], weight[4]],
        padding,
    }
}

impl DenseConvBackend for Flex {
    fn dense_conv3d(
        x: FlexTensor,
        weight: FlexTensor,
        bias: FlexTensor,
        padding: [usize; 3],
    ) -> FlexTensor {
        let shape = shape_of(dims(&x), dims(&weight), padding);
        let (x, weight, bias) = (contiguous(&x), contiguous(&weight), contiguous(&bias));
        let out = kernels::dense_conv_forward(
            &shape,
            slice_f32(&x),
            slice_f32(&weight),
            Some(slice_f32(&bias)),
        );
        let [o0, o1, o2] = shape.output();
        wrap(out, vec![shape.batch, shape.cout, o0, o1, o2])
    }
}

impl DenseConvGrad for Flex {
    fn dense_conv3d_x_grad(
        grad: FlexTensor,
        weight: FlexTensor,
        padding: [usize; 3],
    ) -> FlexTensor {
        let [b, _, o0, o1, o2] = dims::<5>(&grad);
        let w = dims::<5>(&weight);
        // input = output - 2 padding + kernel - 1 per axis
        let input = [o0, o1, o2];
        let input: [usize; 3] = std::array::from_fn(|i| input[i] + w[i + 2] - 1 - 2 * padding[i]);
        let shape = shape_of([b, w[1], input[0], input[1], input[2]], w, padding);
        let (grad, weight) = (contiguous(&grad), contiguous(&weight));
        let g = kernels::dense_conv_backward_input(&shape, slice_f32(&grad), slice_f32(&weight));
        wrap(g, vec![b, shape.cin, input[0], input[1], input[2]])
    }

    fn dense_conv3d_weight_grad(
        x: FlexTensor,
        grad: FlexTensor,
        padding: [usize; 3],
    ) -> FlexTensor {
        let xd = dims::<5>(&x);
        let [_, cout, o0, o1, o2] = dims::<5>(&grad);
        let output = [o0, o1, o2];
        let kernel: [usize; 3] =
            std::array::from_fn(|i| xd[i + 2] + 2 * padding[i] + 1 - output[i]);
        let shape = shape_of(xd, [cout, xd[1], kernel[0], kernel[1], kernel[2]], padding);
        let (x, grad) = (contiguous(&x), contiguous(&grad));
        let g = kernels::dense_conv_backward_weight(&shape, slice_f32(&x), slice_f32(&grad));
        wrap(g, vec![cout, xd[1], kernel[0], kernel[1], kernel[2]])
    }

    fn dense_conv3d_bias_grad(grad: FlexTensor) -> FlexTensor {
        let [b, cout, ..] = dims::<5>(&grad);
        let grad = contiguous(&grad);
        wrap(
            kernels::dense_conv_backward_bias(slice_f32(&grad), b, cout),
            vec![cout],
        )
    }
}

/// The gradients of [`DenseConvBackend::dense_conv3d`], for the recorded step.
#[derive(Debug)]
struct DenseConvGradients;

impl<B: DenseConvGrad> ConvGradients<B> for DenseConvGradients {
    type Geometry = [usize; 3];

    fn x_grad(
        grad: FloatTensor<B>,
        weight: FloatTensor<B>,
        padding: &[usize; 3],
    ) -> FloatTensor<B> {
        B::dense_conv3d_x_grad(grad, weight, *padding)
    }

    fn weight_grad(
        x: FloatTensor<B>,
        grad: FloatTensor<B>,
        padding: &[usize; 3],
    ) -> FloatTensor<B> {
        B::dense_conv3d_weight_grad(x, grad, *padding)
    }

    fn bias_grad(grad: FloatTensor<B>) -> FloatTensor<B> {
        B::dense_conv3d_bias_grad(grad)
    }
}

impl<B: DenseConvBackend + DenseConvGrad, C: CheckpointStrategy> DenseConvBackend
    for Autodiff<B, C>
{
    fn dense_conv3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        padding: [usize; 3],
    ) -> FloatTensor<Self> {
        record::<B, C, DenseConvGradients>(x, weight, bias, padding, B::dense_conv3d)
    }
}

/// Stride-1, undilated, single-group 3D convolution (Burn's `conv3d` with zero padding `padding`),
/// differentiable in all inputs: the kernels of [`crate::kernels`] on Flex `f32` tensors when they
/// support the shape ([`DenseConvShape::unsupported`]), Burn's `conv3d` otherwise.
///
/// # Shapes
/// `x`: `[B, cin, X, Y, Z]`, `weight`: `[cout, cin, k0, k1, k2]`, `bias`: `[cout]` ->
/// `[B, cout, X + 2 p0 - k0 + 1, ...]`.
///
/// # Panics
/// If the channel counts of `x`, `weight` and `bias` disagree.
pub fn dense_conv3d(
    x: Tensor<5>,
    weight: Tensor<5>,
    bias: Option<Tensor<1>>,
    padding: [usize; 3],
) -> Tensor<5> {
    let shape = shape_of(x.dims(), weight.dims(), padding);
    assert_eq!(
        weight.dims()[1],
        shape.cin,
        "weight expects {} input channels, x has {}",
        weight.dims()[1],
        shape.cin
    );
    if let Some(b) = &bias {
        assert_eq!(
            b.dims(),
            [shape.cout],
            "bias must have {} elements",
            shape.cout
        );
    }
    let fast =
        shape.unsupported().is_none() && conv_fast_path_available(&x, &weight, bias.as_ref());
    if !fast {
        return conv3d(
            x,
            weight,
            bias,
            ConvOptions::new([1; 3], padding, [1; 3], 1),
        );
    }
    let bias = bias.unwrap_or_else(|| Tensor::<1>::zeros([shape.cout], &x.device()));
    Tensor::from_dispatch(<Dispatch as DenseConvBackend>::dense_conv3d(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
        padding,
    ))
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Device, Distribution};

    use super::*;

    fn values(t: Tensor<5>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// Against Burn's `conv3d` (forward, and the input, weight and bias gradients of a weighted
    /// sum), and the input gradient against a central finite difference, for the model's kernel
    /// shapes and an unpadded one.
    #[test]
    fn matches_burn_conv3d_and_finite_differences() {
        let device = Device::flex().autodiff();
        let cases = [
            ([2, 5, 6, 4, 7], 6, [3, 1, 1], [1, 0, 0]),
            ([1, 4, 5, 6, 4], 3, [1, 5, 1], [0, 2, 0]),
            ([2, 3, 4, 3, 9], 8, [1, 1, 7], [0, 0, 3]),
            ([1, 6, 5, 4, 6], 9, [3, 3, 3], [1, 1, 1]),
            ([1, 2, 5, 5, 5], 3, [2, 3, 3], [0, 1, 0]),
        ];
        for (dims, cout, kernel, padding) in cases {
            let x = Tensor::<5>::random(dims, Distribution::Default, &device).require_grad();
            let w = Tensor::<5>::random(
                [cout, dims[1], kernel[0], kernel[1], kernel[2]],
                Distribution::Default,
                &device,
            )
            .require_grad();
            let b = Tensor::<1>::random([cout], Distribution::Default, &device).require_grad();
            let ours = dense_conv3d(x.clone(), w.clone(), Some(b.clone()), padding);
            let theirs = conv3d(
                x.clone(),
                w.clone(),
                Some(b.clone()),
                ConvOptions::new([1; 3], padding, [1; 3], 1),
            );
            assert_eq!(ours.dims(), theirs.dims());
            let tol = Default::default();
            ours.clone()
                .into_data()
                .assert_approx_eq::<f32>(&theirs.clone().into_data(), tol);
            let target = Tensor::<5>::random(ours.dims(), Distribution::Default, &device);
            let g_ours = (ours * target.clone()).sum().backward();
            let g_theirs = (theirs * target.clone()).sum().backward();
            for (ours, theirs) in [
                (
                    x.grad(&g_ours).unwrap().into_data(),
                    x.grad(&g_theirs).unwrap().into_data(),
                ),
                (
                    w.grad(&g_ours).unwrap().into_data(),
                    w.grad(&g_theirs).unwrap().into_data(),
                ),
                (
                    b.grad(&g_ours).unwrap().into_data(),
                    b.grad(&g_theirs).unwrap().into_data(),
                ),
            ] {
                ours.assert_approx_eq::<f32>(&theirs, tol);
            }
            // d/de loss(x + e v) at 0 = <dL/dx, v>; the loss is linear in x, so the central difference
            // is exact up to rounding.
            let v = Tensor::<5>::random(dims, Distribution::Default, &device);
            let loss = |x: Tensor<5>| -> f64 {
                let y = dense_conv3d(x, w.clone(), Some(b.clone()), padding);
                f64::from((y * target.clone()).sum().into_scalar::<f32>())
            };
            let eps = 0.5;
            let fd = (loss(x.clone() + v.clone() * eps) - loss(x.clone() - v.clone() * eps))
                / (2.0 * eps);
            let analytic: f64 = values(x.grad(&g_ours).unwrap())
                .iter()
                .zip(values(v))
                .map(|(g, v)| f64::from(*g) * f64::from(v))
                .sum();
            assert!(
                (fd - analytic).abs() < 1e-3 * (1.0 + analytic.abs()),
                "{kernel:?}: {fd} vs {analytic}"
            );
        }
    }

    /// Shapes the kernels do not take (a padding of `k` or more) run through Burn's `conv3d`.
    #[test]
    fn unsupported_shapes_fall_back_to_burn() {
        let device = Device::flex();
        let x = Tensor::<5>::random([1, 2, 3, 3, 3], Distribution::Default, &device);
        let w = Tensor::<5>::random([4, 2, 1, 1, 1], Distribution::Default, &device);
        let ours = dense_conv3d(x.clone(), w.clone(), None, [1, 1, 1]);
        let theirs = conv3d(x, w, None, ConvOptions::new([1; 3], [1, 1, 1], [1; 3], 1));
        assert_eq!(ours.dims(), [1, 4, 5, 5, 5]);
        ours.into_data()
            .assert_approx_eq::<f32>(&theirs.into_data(), Default::default());
    }
}
