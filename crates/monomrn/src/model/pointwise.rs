//! 1x1x1 convolutions as batched matrix products.
//!
//! Flex's `conv3d` runs a 1x1x1 kernel through its im2col path, and its backward through the generic
//! convolution backward. `cargo bench -p monomrn --bench conv3d_shapes` on the 2-core AMD EPYC (16 -> 16
//! channels, a `[2, 16, 30, 18, 30]` input, training jobs beside it): forward + backward 23.5 ms as a `Conv3d`,
//! 3.7 ms as the matrix product below. The model has
//! dozens of these convolutions (every AIC module's modulation, every bottleneck's reduce and expand, the
//! heads), so they keep `Conv3d`'s parameters, and with them the checkpoint format, and only compute
//! differently.

use burn::nn::PaddingConfig3d;
use burn::nn::conv::Conv3d;
use burn::prelude::*;

/// `conv.forward(x)` for a 1x1x1 convolution (stride 1, no padding, one group): `W [cout, cin] @ x [b, cin,
/// n]` plus the bias.
///
/// # Shapes
/// `x`: `[batch, cin, X, Y, Z]` -> `[batch, cout, X, Y, Z]`.
///
/// # Panics
/// If `conv` is not a 1x1x1, stride-1, unpadded, single-group convolution.
pub fn pointwise(conv: &Conv3d, x: Tensor<5>) -> Tensor<5> {
    let unpadded = matches!(
        conv.padding,
        PaddingConfig3d::Valid | PaddingConfig3d::Same | PaddingConfig3d::Explicit(0, 0, 0)
    );
    assert!(
        conv.kernel_size == [1, 1, 1] && conv.stride == [1, 1, 1] && conv.groups == 1 && unpadded,
        "pointwise needs a 1x1x1 stride-1 unpadded convolution, got kernel {:?} stride {:?} groups {} padding {:?}",
        conv.kernel_size,
        conv.stride,
        conv.groups,
        conv.padding
    );
    let [b, cin, d1, d2, d3] = x.dims();
    let [cout, ..] = conv.weight.dims();
    let w = conv.weight.val().reshape([1, cout, cin]);
    let y = w.matmul(x.reshape([b, cin, d1 * d2 * d3]));
    let y = match &conv.bias {
        Some(bias) => y + bias.val().reshape([1, cout, 1]),
        None => y,
    };
    y.reshape([b, cout, d1, d2, d3])
}

#[cfg(test)]
mod tests {
    use burn::nn::conv::Conv3dConfig;
    use burn::tensor::Distribution;

    use super::*;

    /// Equal to `Conv3d::forward` (to float rounding) with and without bias, for a batch of 2 and unequal
    /// channel counts, and its input and weight gradients equal the convolution's.
    #[test]
    fn matches_conv3d_forward_and_gradients() {
        let device = crate::compute::Compute::Flex
            .open()
            .unwrap()
            .device
            .autodiff();
        for bias in [true, false] {
            let conv = Conv3dConfig::new([5, 7], [1, 1, 1])
                .with_bias(bias)
                .init(&device);
            let x =
                Tensor::<5>::random([2, 5, 4, 3, 6], Distribution::Default, &device).require_grad();
            let ours = pointwise(&conv, x.clone());
            let theirs = conv.forward(x.clone());
            ours.clone()
                .into_data()
                .assert_approx_eq::<f32>(&theirs.clone().into_data(), Default::default());
            let target = Tensor::<5>::random([2, 7, 4, 3, 6], Distribution::Default, &device);
            let grads_ours = (ours * target.clone()).sum().backward();
            let grads_theirs = (theirs * target).sum().backward();
            x.grad(&grads_ours)
                .unwrap()
                .into_data()
                .assert_approx_eq::<f32>(
                    &x.grad(&grads_theirs).unwrap().into_data(),
                    Default::default(),
                );
            conv.weight
                .grad(&grads_ours)
                .unwrap()
                .into_data()
                .assert_approx_eq::<f32>(
                    &conv.weight.grad(&grads_theirs).unwrap().into_data(),
                    Default::default(),
                );
        }
    }
}
