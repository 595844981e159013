//! How the model's `Conv3d`s run: [`conv3d`] picks, per layer, the fastest implementation that computes
//! exactly what `Conv3d::forward` computes; the parameters (and so the checkpoints) stay `Conv3d`'s.
//!
//! - 1x1x1 kernels ([`pointwise`]): batched matrix products. Flex's `conv3d` runs them through its im2col path
//!   and its generic convolution backward; `cargo bench -p monomrn --bench conv3d_shapes` on the 2-core AMD
//!   EPYC (16 -> 16 channels, a `[2, 16, 30, 18, 30]` input, training jobs beside it): forward + backward
//!   23.5 ms as a `Conv3d`, 3.7 ms as the product. The model has dozens (every AIC module's modulation, every
//!   bottleneck's reduce and expand, the heads).
//! - Other stride-1 kernels (the AIC modules' `k x 1 x 1`, the 3x3x3 convs of the dense GRU, the mask updater
//!   and the coarse network's full-resolution stages): [`ssc_sparse::dense_conv3d`], ssc-sparse's dense kernels
//!   with their own backward, which build no im2col matrix (the same bench has the numbers).
//! - Strided convolutions: Flex's `conv3d`.

use burn::nn::PaddingConfig3d;
use burn::nn::conv::Conv3d;
use burn::prelude::*;

/// `conv.forward(x)`, on the fastest path that computes it (see the module docs).
///
/// # Shapes
/// `x`: `[batch, cin, X, Y, Z]` -> `[batch, cout, X', Y', Z']`, as `Conv3d::forward`.
pub fn conv3d(conv: &Conv3d, x: Tensor<5>) -> Tensor<5> {
    let simple = conv.stride == [1, 1, 1] && conv.dilation == [1, 1, 1] && conv.groups == 1;
    match (simple, symmetric_padding(conv)) {
        (true, Some([0, 0, 0])) if conv.kernel_size == [1, 1, 1] => pointwise(conv, x),
        (true, Some(padding)) => ssc_sparse::dense_conv3d(
            x,
            conv.weight.val(),
            conv.bias.as_ref().map(|b| b.val()),
            padding,
        ),
        _ => conv.forward(x),
    }
}

/// The zero padding per axis, where it is the same on both sides: `Same` is that only for odd kernels.
fn symmetric_padding(conv: &Conv3d) -> Option<[usize; 3]> {
    match conv.padding {
        PaddingConfig3d::Valid => Some([0; 3]),
        PaddingConfig3d::Explicit(a, b, c) => Some([a, b, c]),
        PaddingConfig3d::Same => conv
            .kernel_size
            .iter()
            .all(|k| k % 2 == 1)
            .then(|| conv.kernel_size.map(|k| k / 2)),
    }
}

/// `conv.forward(x)` for a 1x1x1 convolution (stride 1, no padding, one group): `W [cout, cin] @ x [b, cin,
/// n]` plus the bias.
///
/// # Shapes
/// `x`: `[batch, cin, X, Y, Z]` -> `[batch, cout, X, Y, Z]`.
///
/// # Panics
/// If `conv` is not a 1x1x1, stride-1, unpadded, single-group convolution.
pub fn pointwise(conv: &Conv3d, x: Tensor<5>) -> Tensor<5> {
    assert!(
        conv.kernel_size == [1, 1, 1]
            && conv.stride == [1, 1, 1]
            && conv.groups == 1
            && symmetric_padding(conv) == Some([0; 3]),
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
    use burn::nn::PaddingConfig3d;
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

    /// `conv3d` equals `Conv3d::forward`, and its input and weight gradients the convolution's, on every path:
    /// 1x1x1, the AIC's anisotropic kernels, 3x3x3 with `Same` padding, and a strided kernel (Flex's).
    #[test]
    fn conv3d_matches_conv3d_forward_on_every_path() {
        let device = crate::compute::Compute::Flex
            .open()
            .unwrap()
            .device
            .autodiff();
        let layers = [
            Conv3dConfig::new([5, 7], [1, 1, 1]),
            Conv3dConfig::new([5, 7], [1, 1, 7]).with_padding(PaddingConfig3d::Explicit(0, 0, 3)),
            Conv3dConfig::new([5, 7], [3, 1, 1]).with_padding(PaddingConfig3d::Explicit(1, 0, 0)),
            Conv3dConfig::new([5, 7], [3, 3, 3]).with_padding(PaddingConfig3d::Same),
            Conv3dConfig::new([5, 7], [3, 3, 3])
                .with_stride([2, 2, 2])
                .with_padding(PaddingConfig3d::Explicit(1, 1, 1)),
        ];
        for config in layers {
            let conv = config.init(&device);
            let x =
                Tensor::<5>::random([2, 5, 4, 3, 6], Distribution::Default, &device).require_grad();
            let (ours, theirs) = (conv3d(&conv, x.clone()), conv.forward(x.clone()));
            ours.clone()
                .into_data()
                .assert_approx_eq::<f32>(&theirs.clone().into_data(), Default::default());
            let target = Tensor::<5>::random(ours.dims(), Distribution::Default, &device);
            let grads_ours = (ours * target.clone()).sum().backward();
            let grads_theirs = (theirs * target).sum().backward();
            for (a, b) in [
                (x.grad(&grads_ours), x.grad(&grads_theirs)),
                (
                    conv.weight.grad(&grads_ours),
                    conv.weight.grad(&grads_theirs),
                ),
            ] {
                a.unwrap()
                    .into_data()
                    .assert_approx_eq::<f32>(&b.unwrap().into_data(), Default::default());
            }
        }
    }
}
