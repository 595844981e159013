//! Dense 3D convolutions on Burn tensors, strided and transposed ones included: on Flex `f32`
//! tensors the kernels of [`crate::kernels`] (a backend extension with a hand-written backward,
//! routed as [`super::fast`] is), elsewhere Burn's own `conv3d` / `conv_transpose3d`.
//!
//! A transposed convolution is the adjoint of a convolution, so it needs no kernel of its own: its
//! forward is that convolution's input gradient, its input gradient that convolution's forward,
//! and its weight gradient the convolution's weight gradient with the two tensors swapped.

use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, Flex, backend_extension};
use burn::tensor::Tensor;
use burn::tensor::module::{conv_transpose3d, conv3d};
use burn::tensor::ops::{ConvOptions, ConvTransposeOptions};

use super::autodiff::{ConvGradients, record};
use super::conv_fast_path_available;
use super::fast::{contiguous, dims, slice_f32, wrap};
use crate::kernels::{self, DenseConvShape};

/// The dense convolutions' forwards as backend operations.
#[backend_extension(Flex, Autodiff)]
pub trait DenseConvBackend: Backend {
    /// # Shapes
    /// `x`: `[B, cin, X, Y, Z]`, `weight`: `[cout, cin, k0, k1, k2]`, `bias`: `[cout]` ->
    /// `[B, cout, (X + 2 p0 - k0) / s0 + 1, ...]`.
    fn dense_conv3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: [usize; 3],
        padding: [usize; 3],
    ) -> FloatTensor<Self>;

    /// The transposed convolution with output grid `output`.
    ///
    /// # Shapes
    /// `x`: `[B, cin, X, Y, Z]`, `weight`: `[cin, cout, k0, k1, k2]`, `bias`: `[cout]` ->
    /// `[B, cout, output]`.
    fn dense_conv_transpose3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: [usize; 3],
        padding: [usize; 3],
        output: [usize; 3],
    ) -> FloatTensor<Self>;
}

/// The kernels behind both ops' gradients, on a concrete backend; `shape` is the convolution's
/// (for a transposed convolution, that of the convolution whose adjoint it is).
pub trait DenseConvGrad: Backend {
    /// The convolution without bias: `x`: `[B, cin, input]` -> `[B, cout, output]`.
    fn dense_conv3d_apply(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        shape: &DenseConvShape,
    ) -> FloatTensor<Self>;
    /// `grad`: `[B, cout, output]`, `weight`: `[cout, cin, kernel]` -> `[B, cin, input]`.
    fn dense_conv3d_x_grad(
        grad: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        shape: &DenseConvShape,
    ) -> FloatTensor<Self>;
    /// `x`: `[B, cin, input]`, `grad`: `[B, cout, output]` -> `[cout, cin, kernel]`.
    fn dense_conv3d_weight_grad(
        x: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        shape: &DenseConvShape,
    ) -> FloatTensor<Self>;
    /// `[B, C, cells...]` -> `[C]`.
    fn dense_conv3d_bias_grad(grad: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// The shape of a convolution from its input and weight dims.
fn shape_of(
    x: [usize; 5],
    weight: [usize; 5],
    stride: [usize; 3],
    padding: [usize; 3],
) -> DenseConvShape {
    DenseConvShape {
        batch: x[0],
        cin: x[1],
        cout: weight[0],
        input: [x[2], x[3], x[4]],
        kernel: [weight[2], weight[3], weight[4]],
        padding,
        stride,
    }
}

/// The convolution whose adjoint is the transposed convolution of `x` by `weight` (`[in, out,
/// kernel]`) onto the grid `output`.
fn adjoint_of_transposed(
    x: [usize; 5],
    weight: [usize; 5],
    stride: [usize; 3],
    padding: [usize; 3],
    output: [usize; 3],
) -> DenseConvShape {
    DenseConvShape {
        cin: weight[1],
        input: output,
        ..shape_of(x, weight, stride, padding)
    }
}

/// `[B, C, shape.input]` or `[B, C, shape.output()]`.
fn grid_dims(batch: usize, channels: usize, cells: [usize; 3]) -> Vec<usize> {
    vec![batch, channels, cells[0], cells[1], cells[2]]
}

impl DenseConvBackend for Flex {
    fn dense_conv3d(
        x: FlexTensor,
        weight: FlexTensor,
        bias: FlexTensor,
        stride: [usize; 3],
        padding: [usize; 3],
    ) -> FlexTensor {
        let shape = shape_of(dims(&x), dims(&weight), stride, padding);
        let (x, weight, bias) = (contiguous(&x), contiguous(&weight), contiguous(&bias));
        let out = kernels::dense_conv_forward(
            &shape,
            slice_f32(&x),
            slice_f32(&weight),
            Some(slice_f32(&bias)),
        );
        wrap(out, grid_dims(shape.batch, shape.cout, shape.output()))
    }

    fn dense_conv_transpose3d(
        x: FlexTensor,
        weight: FlexTensor,
        bias: FlexTensor,
        stride: [usize; 3],
        padding: [usize; 3],
        output: [usize; 3],
    ) -> FlexTensor {
        let shape = adjoint_of_transposed(dims(&x), dims(&weight), stride, padding, output);
        let (x, weight, bias) = (contiguous(&x), contiguous(&weight), contiguous(&bias));
        let out = kernels::dense_conv_transpose_forward(
            &shape,
            slice_f32(&x),
            slice_f32(&weight),
            Some(slice_f32(&bias)),
        );
        wrap(out, grid_dims(shape.batch, shape.cin, output))
    }
}

impl DenseConvGrad for Flex {
    fn dense_conv3d_apply(x: FlexTensor, weight: FlexTensor, shape: &DenseConvShape) -> FlexTensor {
        let (x, weight) = (contiguous(&x), contiguous(&weight));
        let y = kernels::dense_conv_forward(shape, slice_f32(&x), slice_f32(&weight), None);
        wrap(y, grid_dims(shape.batch, shape.cout, shape.output()))
    }

    fn dense_conv3d_x_grad(
        grad: FlexTensor,
        weight: FlexTensor,
        shape: &DenseConvShape,
    ) -> FlexTensor {
        let (grad, weight) = (contiguous(&grad), contiguous(&weight));
        let g = kernels::dense_conv_backward_input(shape, slice_f32(&grad), slice_f32(&weight));
        wrap(g, grid_dims(shape.batch, shape.cin, shape.input))
    }

    fn dense_conv3d_weight_grad(
        x: FlexTensor,
        grad: FlexTensor,
        shape: &DenseConvShape,
    ) -> FlexTensor {
        let (x, grad) = (contiguous(&x), contiguous(&grad));
        let g = kernels::dense_conv_backward_weight(shape, slice_f32(&x), slice_f32(&grad));
        let [k0, k1, k2] = shape.kernel;
        wrap(g, vec![shape.cout, shape.cin, k0, k1, k2])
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
    type Geometry = DenseConvShape;

    fn x_grad(
        grad: FloatTensor<B>,
        weight: FloatTensor<B>,
        shape: &DenseConvShape,
    ) -> FloatTensor<B> {
        B::dense_conv3d_x_grad(grad, weight, shape)
    }

    fn weight_grad(
        x: FloatTensor<B>,
        grad: FloatTensor<B>,
        shape: &DenseConvShape,
    ) -> FloatTensor<B> {
        B::dense_conv3d_weight_grad(x, grad, shape)
    }

    fn bias_grad(grad: FloatTensor<B>) -> FloatTensor<B> {
        B::dense_conv3d_bias_grad(grad)
    }
}

/// The gradients of [`DenseConvBackend::dense_conv_transpose3d`]: the adjoint convolution's
/// kernels, the other way round.
#[derive(Debug)]
struct DenseConvTransposeGradients;

impl<B: DenseConvGrad> ConvGradients<B> for DenseConvTransposeGradients {
    type Geometry = DenseConvShape;

    fn x_grad(
        grad: FloatTensor<B>,
        weight: FloatTensor<B>,
        shape: &DenseConvShape,
    ) -> FloatTensor<B> {
        B::dense_conv3d_apply(grad, weight, shape)
    }

    fn weight_grad(
        x: FloatTensor<B>,
        grad: FloatTensor<B>,
        shape: &DenseConvShape,
    ) -> FloatTensor<B> {
        B::dense_conv3d_weight_grad(grad, x, shape)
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
        stride: [usize; 3],
        padding: [usize; 3],
    ) -> FloatTensor<Self> {
        let shape = shape_of(dims(&x), dims(&weight), stride, padding);
        record::<B, C, DenseConvGradients>(x, weight, bias, shape, |x, w, b, shape| {
            B::dense_conv3d(x, w, b, shape.stride, shape.padding)
        })
    }

    fn dense_conv_transpose3d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: [usize; 3],
        padding: [usize; 3],
        output: [usize; 3],
    ) -> FloatTensor<Self> {
        let shape = adjoint_of_transposed(dims(&x), dims(&weight), stride, padding, output);
        record::<B, C, DenseConvTransposeGradients>(x, weight, bias, shape, |x, w, b, shape| {
            B::dense_conv_transpose3d(x, w, b, shape.stride, shape.padding, shape.input)
        })
    }
}

/// Undilated, single-group 3D convolution (Burn's `conv3d` with `stride` and zero padding
/// `padding`), differentiable in all inputs: the kernels of [`crate::kernels`] on Flex `f32`
/// tensors when they support the shape ([`DenseConvShape::unsupported`]), Burn's `conv3d`
/// otherwise.
///
/// # Shapes
/// `x`: `[B, cin, X, Y, Z]`, `weight`: `[cout, cin, k0, k1, k2]`, `bias`: `[cout]` ->
/// `[B, cout, (X + 2 p0 - k0) / s0 + 1, ...]`.
///
/// # Panics
/// If the channel counts of `x`, `weight` and `bias` disagree.
pub fn dense_conv3d(
    x: Tensor<5>,
    weight: Tensor<5>,
    bias: Option<Tensor<1>>,
    stride: [usize; 3],
    padding: [usize; 3],
) -> Tensor<5> {
    let shape = shape_of(x.dims(), weight.dims(), stride, padding);
    assert_eq!(
        weight.dims()[1],
        shape.cin,
        "weight expects {} input channels, x has {}",
        weight.dims()[1],
        shape.cin
    );
    check_bias(bias.as_ref(), shape.cout);
    let fast =
        shape.unsupported().is_none() && conv_fast_path_available(&x, &weight, bias.as_ref());
    if !fast {
        return conv3d(
            x,
            weight,
            bias,
            ConvOptions::new(stride, padding, [1; 3], 1),
        );
    }
    let bias = bias.unwrap_or_else(|| Tensor::<1>::zeros([shape.cout], &x.device()));
    Tensor::from_dispatch(<Dispatch as DenseConvBackend>::dense_conv3d(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
        stride,
        padding,
    ))
}

/// Undilated, single-group transposed 3D convolution (Burn's `conv_transpose3d`), differentiable in
/// all inputs: on Flex `f32` tensors the adjoint of [`dense_conv3d`]'s kernels, Burn's op
/// otherwise.
///
/// # Shapes
/// `x`: `[B, cin, X, Y, Z]`, `weight`: `[cin, cout, k0, k1, k2]`, `bias`: `[cout]` ->
/// `[B, cout, (X - 1) s0 + k0 - 2 p0 + op0, ...]`.
///
/// # Panics
/// If the channel counts of `x`, `weight` and `bias` disagree.
pub fn dense_conv_transpose3d(
    x: Tensor<5>,
    weight: Tensor<5>,
    bias: Option<Tensor<1>>,
    stride: [usize; 3],
    padding: [usize; 3],
    output_padding: [usize; 3],
) -> Tensor<5> {
    let (xd, wd) = (x.dims(), weight.dims());
    assert_eq!(
        wd[0], xd[1],
        "weight expects {} input channels, x has {}",
        wd[0], xd[1]
    );
    check_bias(bias.as_ref(), wd[1]);
    let output: [Option<usize>; 3] = std::array::from_fn(|i| {
        (xd[2 + i].checked_sub(1)? * stride[i] + wd[2 + i] + output_padding[i])
            .checked_sub(2 * padding[i])
            .filter(|&o| o > 0)
    });
    // The adjoint convolution must map the output grid back onto x's grid exactly (which also
    // rules out an output padding of the stride or more).
    let output = match output {
        [Some(o0), Some(o1), Some(o2)] => Some([o0, o1, o2]),
        _ => None,
    }
    .filter(|&output| {
        let adjoint = adjoint_of_transposed(xd, wd, stride, padding, output);
        adjoint.unsupported().is_none() && adjoint.output() == [xd[2], xd[3], xd[4]]
    });
    let (Some(output), true) = (output, conv_fast_path_available(&x, &weight, bias.as_ref()))
    else {
        return conv_transpose3d(
            x,
            weight,
            bias,
            ConvTransposeOptions::new(stride, padding, output_padding, [1; 3], 1),
        );
    };
    let bias = bias.unwrap_or_else(|| Tensor::<1>::zeros([wd[1]], &x.device()));
    Tensor::from_dispatch(<Dispatch as DenseConvBackend>::dense_conv_transpose3d(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
        stride,
        padding,
        output,
    ))
}

fn check_bias(bias: Option<&Tensor<1>>, channels: usize) {
    if let Some(b) = bias {
        assert_eq!(b.dims(), [channels], "bias must have {channels} elements");
    }
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Device, Distribution};

    use super::*;

    fn values(t: Tensor<5>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    type Op = dyn Fn(Tensor<5>, Tensor<5>, Tensor<1>) -> Tensor<5>;

    /// `ours` against `theirs` (Burn's op): the forward, and the input, weight and bias gradients of
    /// a weighted sum; and our input gradient against a central finite difference.
    fn assert_matches(
        x: Tensor<5>,
        w: Tensor<5>,
        b: Tensor<1>,
        ours: &Op,
        theirs: &Op,
        what: &str,
    ) {
        let device = x.device();
        let (x, w, b) = (x.require_grad(), w.require_grad(), b.require_grad());
        let y_ours = ours(x.clone(), w.clone(), b.clone());
        let y_theirs = theirs(x.clone(), w.clone(), b.clone());
        assert_eq!(y_ours.dims(), y_theirs.dims(), "{what}");
        let tol = Default::default();
        y_ours
            .clone()
            .into_data()
            .assert_approx_eq::<f32>(&y_theirs.clone().into_data(), tol);
        let target = Tensor::<5>::random(y_ours.dims(), Distribution::Default, &device);
        let g_ours = (y_ours * target.clone()).sum().backward();
        let g_theirs = (y_theirs * target.clone()).sum().backward();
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
        let v = Tensor::<5>::random(x.dims(), Distribution::Default, &device);
        let loss = |x: Tensor<5>| -> f64 {
            let y = ours(x, w.clone(), b.clone());
            f64::from((y * target.clone()).sum().into_scalar::<f32>())
        };
        let eps = 0.5;
        let fd =
            (loss(x.clone() + v.clone() * eps) - loss(x.clone() - v.clone() * eps)) / (2.0 * eps);
        let analytic: f64 = values(x.grad(&g_ours).unwrap())
            .iter()
            .zip(values(v))
            .map(|(g, v)| f64::from(*g) * f64::from(v))
            .sum();
        assert!(
            (fd - analytic).abs() < 1e-3 * (1.0 + analytic.abs()),
            "{what}: {fd} vs {analytic}"
        );
    }

    /// Against Burn's `conv3d` and finite differences: the model's stride-1 kernel shapes and an
    /// unpadded one; the coarse network's 3x3x3 stride 2 (odd and even axes), ResNet's 7x7 stride-2
    /// stem and 1x1 stride-2 shortcut as grids one voxel deep, a kernel shorter than its stride,
    /// mixed strides.
    #[test]
    fn matches_burn_conv3d_and_finite_differences() {
        let device = Device::flex().autodiff();
        // (x, cout, kernel, stride, padding)
        let cases = [
            ([2, 5, 6, 4, 7], 6, [3, 1, 1], [1; 3], [1, 0, 0]),
            ([1, 4, 5, 6, 4], 3, [1, 5, 1], [1; 3], [0, 2, 0]),
            ([2, 3, 4, 3, 9], 8, [1, 1, 7], [1; 3], [0, 0, 3]),
            ([1, 6, 5, 4, 6], 9, [3, 3, 3], [1; 3], [1, 1, 1]),
            ([1, 2, 5, 5, 5], 3, [2, 3, 3], [1; 3], [0, 1, 0]),
            ([2, 5, 9, 6, 7], 7, [3, 3, 3], [2; 3], [1, 1, 1]),
            ([1, 3, 1, 13, 10], 4, [1, 7, 7], [1, 2, 2], [0, 3, 3]),
            ([2, 6, 1, 8, 9], 5, [1, 1, 1], [1, 2, 2], [0; 3]),
            ([1, 4, 7, 8, 5], 3, [1, 2, 1], [3, 3, 2], [0, 1, 0]),
            ([2, 3, 10, 5, 6], 6, [4, 3, 2], [3, 1, 2], [1, 1, 0]),
        ];
        for (dims, cout, kernel, stride, padding) in cases {
            let x = Tensor::<5>::random(dims, Distribution::Default, &device);
            let w = Tensor::<5>::random(
                [cout, dims[1], kernel[0], kernel[1], kernel[2]],
                Distribution::Default,
                &device,
            );
            let b = Tensor::<1>::random([cout], Distribution::Default, &device);
            assert_matches(
                x,
                w,
                b,
                &move |x, w, b| dense_conv3d(x, w, Some(b), stride, padding),
                &move |x, w, b| conv3d(x, w, Some(b), ConvOptions::new(stride, padding, [1; 3], 1)),
                &format!("conv {kernel:?} stride {stride:?}"),
            );
        }
    }

    /// Against Burn's `conv_transpose3d` and finite differences: the coarse network's 4x4x4
    /// stride-2 up-sampling (padding 1), an odd kernel with an output padding, a kernel shorter than
    /// its stride (phases without taps), mixed strides.
    #[test]
    fn transposed_matches_burn_conv_transpose3d_and_finite_differences() {
        let device = Device::flex().autodiff();
        // (x, cout, kernel, stride, padding, output padding)
        let cases = [
            ([2, 6, 4, 3, 5], 4, [4, 4, 4], [2; 3], [1; 3], [0; 3]),
            ([1, 3, 3, 4, 2], 5, [3, 3, 3], [2; 3], [1; 3], [1, 0, 1]),
            ([2, 4, 3, 2, 4], 3, [1, 2, 1], [3, 2, 2], [0; 3], [0; 3]),
            ([1, 2, 5, 3, 4], 3, [5, 3, 2], [3, 1, 2], [2, 1, 0], [0; 3]),
        ];
        for (dims, cout, kernel, stride, padding, output_padding) in cases {
            let x = Tensor::<5>::random(dims, Distribution::Default, &device);
            let w = Tensor::<5>::random(
                [dims[1], cout, kernel[0], kernel[1], kernel[2]],
                Distribution::Default,
                &device,
            );
            let b = Tensor::<1>::random([cout], Distribution::Default, &device);
            let options = ConvTransposeOptions::new(stride, padding, output_padding, [1; 3], 1);
            assert_matches(
                x,
                w,
                b,
                &move |x, w, b| {
                    dense_conv_transpose3d(x, w, Some(b), stride, padding, output_padding)
                },
                &move |x, w, b| conv_transpose3d(x, w, Some(b), options.clone()),
                &format!("transposed {kernel:?} stride {stride:?}"),
            );
        }
    }

    /// Shapes the kernels do not take (a stride-1 padding of `k` or more) run through Burn's
    /// `conv3d`.
    #[test]
    fn unsupported_shapes_fall_back_to_burn() {
        let device = Device::flex();
        let x = Tensor::<5>::random([1, 2, 3, 3, 3], Distribution::Default, &device);
        let w = Tensor::<5>::random([4, 2, 1, 1, 1], Distribution::Default, &device);
        let ours = dense_conv3d(x.clone(), w.clone(), None, [1; 3], [1, 1, 1]);
        let theirs = conv3d(x, w, None, ConvOptions::new([1; 3], [1, 1, 1], [1; 3], 1));
        assert_eq!(ours.dims(), [1, 4, 5, 5, 5]);
        ours.into_data()
            .assert_approx_eq::<f32>(&theirs.into_data(), Default::default());
    }
}
