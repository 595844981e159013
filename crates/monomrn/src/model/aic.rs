//! AIC module (anisotropic convolution, AICNet CVPR'20 `BasicAIC3d` / `BottleneckAIC3d`) and the 3D channel
//! attention placed between the coarse network's two AIC blocks. MonoMRN Sec. 6 (appendix), Sec. 3.3.2 (the DAP's
//! AIC module); the layer follows docs/data-formats.md §1e, which was read from `waterljwant/SSC@0a347ca`
//! `models/AICNet.py`.

use burn::nn::conv::{Conv3d, Conv3dConfig};
use burn::nn::{Linear, LinearConfig, PaddingConfig3d};
use burn::prelude::*;
use burn::tensor::activation::{relu, sigmoid, softmax};

use super::conv::conv3d;

/// Number of anisotropic axes (k×1×1, 1×k×1, 1×1×k).
const AXES: usize = 3;

/// Config of [`AicModule`].
#[derive(Config, Debug)]
pub struct AicModuleConfig {
    /// Channels in = channels out.
    pub channels: usize,
    /// Kernel sizes mixed per voxel (AICNet: 3, 5, 7); each odd.
    pub kernels: Vec<usize>,
    /// Add the input before the final ReLU (AICNet's default).
    #[config(default = true)]
    pub residual: bool,
}

/// An AIC module: per voxel, a softmax-modulated mixture of anisotropic convolutions of several kernel sizes,
/// applied along the last, middle and first spatial axes in turn.
///
/// The modulation weights are computed once from the module input and shared by all channels (AICNet does the
/// same; it keeps the module's cost dominated by the convolutions).
#[derive(Module, Debug)]
pub struct AicModule {
    /// 1x1x1 conv `c -> 3 n` without bias; output channel `axis * n + i` weighs kernel `i` on `axis`.
    pub modulation: Conv3d,
    /// `k_i x 1 x 1` convs (first spatial axis, AICNet's "z").
    pub conv_first: Vec<Conv3d>,
    /// `1 x k_i x 1` convs.
    pub conv_middle: Vec<Conv3d>,
    /// `1 x 1 x k_i` convs (last spatial axis).
    pub conv_last: Vec<Conv3d>,
    /// Residual connection on.
    pub residual: bool,
}

fn aniso_conv(channels: usize, k: usize, axis: usize, device: &Device) -> Conv3d {
    let mut kernel = [1; 3];
    kernel[axis] = k;
    let mut pad = [0; 3];
    pad[axis] = k / 2;
    Conv3dConfig::new([channels, channels], kernel)
        .with_padding(PaddingConfig3d::Explicit(pad[0], pad[1], pad[2]))
        .init(device)
}

impl AicModuleConfig {
    /// Builds the module.
    ///
    /// # Panics
    /// If a kernel size is even or `kernels` is empty (validated earlier by [`crate::config`]).
    pub fn init(&self, device: &Device) -> AicModule {
        assert!(
            !self.kernels.is_empty(),
            "AIC needs at least one kernel size"
        );
        assert!(
            self.kernels.iter().all(|k| k % 2 == 1),
            "AIC kernels must be odd: {:?}",
            self.kernels
        );
        let c = self.channels;
        let n = self.kernels.len();
        let per_axis = |axis| {
            self.kernels
                .iter()
                .map(|&k| aniso_conv(c, k, axis, device))
                .collect::<Vec<_>>()
        };
        AicModule {
            modulation: Conv3dConfig::new([c, AXES * n], [1, 1, 1])
                .with_bias(false)
                .init(device),
            conv_first: per_axis(0),
            conv_middle: per_axis(1),
            conv_last: per_axis(2),
            residual: self.residual,
        }
    }
}

impl AicModule {
    /// Applies the module.
    ///
    /// # Shapes
    /// `x`: `[batch, channels, X, Y, Z]` -> same.
    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        let [b, _, d1, d2, d3] = x.dims();
        let n = self.conv_first.len();
        // [B, 3n, ...] -> [B, 3, n, ...], softmax over the n kernel sizes per axis and voxel.
        let m = conv3d(&self.modulation, x.clone()).reshape([b, AXES, n, d1, d2, d3]);
        let m = softmax(m, 2);
        let weight = |axis: usize, i: usize| -> Tensor<5> {
            m.clone()
                .narrow(1, axis, 1)
                .narrow(2, i, 1)
                .reshape([b, 1, d1, d2, d3])
        };
        let stage = |input: Tensor<5>, convs: &[Conv3d], axis: usize| -> Tensor<5> {
            convs
                .iter()
                .enumerate()
                .map(|(i, conv)| relu(conv3d(conv, input.clone())) * weight(axis, i))
                .reduce(|a, b| a + b)
                .expect("at least one kernel")
        };
        // AICNet order: 1x1xk, then 1xkx1, then kx1x1; modulation axis index = the conv's kernel axis.
        let y = stage(x.clone(), &self.conv_last, 2);
        let y = stage(y, &self.conv_middle, 1);
        let y = stage(y, &self.conv_first, 0);
        if self.residual { relu(y + x) } else { relu(y) }
    }
}

/// Config of [`BottleneckAic`].
#[derive(Config, Debug)]
pub struct BottleneckAicConfig {
    /// Input channels.
    pub channels_in: usize,
    /// Inner channels of the AIC module.
    pub channels_inner: usize,
    /// Output channels.
    pub channels_out: usize,
    /// AIC kernel sizes.
    pub kernels: Vec<usize>,
}

/// AICNet's `BottleneckAIC3d`: 1x1x1 in -> AIC (residual) -> 1x1x1 out, plus a residual when `in == out`
/// (AICNet always has `in == out`; the projection here changes the width, and then the shortcut is a 1x1x1 conv).
#[derive(Module, Debug)]
pub struct BottleneckAic {
    /// 1x1x1 `c_in -> c` (no bias) + ReLU.
    pub reduce: Conv3d,
    /// The AIC module on `c` channels.
    pub aic: AicModule,
    /// 1x1x1 `c -> c_out` (no bias).
    pub expand: Conv3d,
    /// 1x1x1 `c_in -> c_out` shortcut when the widths differ.
    pub shortcut: Option<Conv3d>,
}

impl BottleneckAicConfig {
    /// Builds the module.
    pub fn init(&self, device: &Device) -> BottleneckAic {
        let conv1 = |a, b| {
            Conv3dConfig::new([a, b], [1, 1, 1])
                .with_bias(false)
                .init(device)
        };
        BottleneckAic {
            reduce: conv1(self.channels_in, self.channels_inner),
            aic: AicModuleConfig::new(self.channels_inner, self.kernels.clone()).init(device),
            expand: conv1(self.channels_inner, self.channels_out),
            shortcut: (self.channels_in != self.channels_out)
                .then(|| conv1(self.channels_in, self.channels_out)),
        }
    }
}

impl BottleneckAic {
    /// # Shapes
    /// `x`: `[batch, c_in, X, Y, Z]` -> `[batch, c_out, X, Y, Z]`.
    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        let y = relu(conv3d(&self.reduce, x.clone()));
        let y = conv3d(&self.expand, self.aic.forward(y));
        let skip = match &self.shortcut {
            Some(conv) => conv3d(conv, x),
            None => x,
        };
        relu(y + skip)
    }
}

/// Config of [`ChannelAttention3d`].
#[derive(Config, Debug)]
pub struct ChannelAttention3dConfig {
    /// Channels.
    pub channels: usize,
    /// Reduction ratio r of the squeeze (the hidden width is `max(channels / r, 1)`).
    #[config(default = 16)]
    pub reduction: usize,
}

/// 3D channel attention (squeeze-excite): `x * sigmoid(W2 relu(W1 mean_XYZ(x)))`, the "CA" module of the appendix's
/// Sec. 6. The paper cites channel attention without details; this is the standard SE form of docs/data-formats.md §1e.
#[derive(Module, Debug)]
pub struct ChannelAttention3d {
    /// `C -> C / r`.
    pub squeeze: Linear,
    /// `C / r -> C`.
    pub excite: Linear,
}

impl ChannelAttention3dConfig {
    /// Builds the module.
    pub fn init(&self, device: &Device) -> ChannelAttention3d {
        let hidden = (self.channels / self.reduction.max(1)).max(1);
        ChannelAttention3d {
            squeeze: LinearConfig::new(self.channels, hidden).init(device),
            excite: LinearConfig::new(hidden, self.channels).init(device),
        }
    }
}

impl ChannelAttention3d {
    /// # Shapes
    /// `x`: `[batch, C, X, Y, Z]` -> same.
    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        let [b, c, _, _, _] = x.dims();
        let s: Tensor<2> = x.clone().flatten::<3>(2, 4).mean_dim(2).reshape([b, c]);
        let e = sigmoid(self.excite.forward(relu(self.squeeze.forward(s))));
        x * e.reshape([b, c, 1, 1, 1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(t: &Tensor<5>) -> Vec<f32> {
        t.to_data().try_to_vec::<f32>().unwrap()
    }

    /// Direct evaluation of an anisotropic conv with zero padding, on host arrays:
    /// `out[o, p] = b[o] + sum_{i, t} w[o, i, t] * x[i, p + (t - k/2) e_axis]`.
    fn direct_conv(x: &[f32], dims: [usize; 4], conv: &Conv3d, axis: usize) -> Vec<f32> {
        let [c, d1, d2, d3] = dims;
        let w = conv.weight.val().to_data().try_to_vec::<f32>().unwrap();
        let bias = conv
            .bias
            .as_ref()
            .unwrap()
            .val()
            .to_data()
            .try_to_vec::<f32>()
            .unwrap();
        let k = conv.weight.dims()[2 + axis];
        let mut out = vec![0.0f32; c * d1 * d2 * d3];
        for o in 0..c {
            for p0 in 0..d1 {
                for p1 in 0..d2 {
                    for p2 in 0..d3 {
                        let mut acc = bias[o];
                        for i in 0..c {
                            for t in 0..k {
                                let mut p = [p0 as isize, p1 as isize, p2 as isize];
                                p[axis] += t as isize - (k / 2) as isize;
                                let n = [d1, d2, d3];
                                if (0..3).any(|a| p[a] < 0 || p[a] >= n[a] as isize) {
                                    continue;
                                }
                                let xi = ((i * d1 + p[0] as usize) * d2 + p[1] as usize) * d3
                                    + p[2] as usize;
                                acc += w[o * c * k + i * k + t] * x[xi];
                            }
                        }
                        out[((o * d1 + p0) * d2 + p1) * d3 + p2] = acc;
                    }
                }
            }
        }
        out
    }

    /// The module equals a direct host evaluation of docs/data-formats.md §1e on a random 1x3x4x5x6 input
    /// (every axis a different length, so a swapped axis or padding shows).
    #[test]
    fn aic_matches_direct_dense_evaluation() {
        let device = Device::flex();
        device.seed(7);
        let (c, dims) = (3, [4, 5, 6]);
        let module = AicModuleConfig::new(c, vec![3, 5]).init(&device);
        let x = Tensor::<5>::random(
            [1, c, dims[0], dims[1], dims[2]],
            burn::tensor::Distribution::Normal(0.0, 1.0),
            &device,
        );
        let got = data(&module.forward(x.clone()));

        let nv = dims.iter().product::<usize>();
        let xs = data(&x);
        let wm = module
            .modulation
            .weight
            .val()
            .to_data()
            .try_to_vec::<f32>()
            .unwrap(); // [6, 3, 1, 1, 1]
        let n = 2;
        // Modulation m[axis][i][p] = softmax_i(sum_c wm[axis*n+i, c] x[c, p]).
        let mut m = vec![0.0f32; AXES * n * nv];
        for p in 0..nv {
            for axis in 0..AXES {
                let logits: Vec<f32> = (0..n)
                    .map(|i| {
                        (0..c)
                            .map(|ch| wm[(axis * n + i) * c + ch] * xs[ch * nv + p])
                            .sum()
                    })
                    .collect();
                let mx = logits.iter().cloned().fold(f32::MIN, f32::max);
                let z: f32 = logits.iter().map(|l| (l - mx).exp()).sum();
                for i in 0..n {
                    m[(axis * n + i) * nv + p] = (logits[i] - mx).exp() / z;
                }
            }
        }
        let stage = |input: &[f32], convs: &[Conv3d], axis: usize| -> Vec<f32> {
            let mut out = vec![0.0f32; c * nv];
            for (i, conv) in convs.iter().enumerate() {
                let y = direct_conv(input, [c, dims[0], dims[1], dims[2]], conv, axis);
                for ch in 0..c {
                    for p in 0..nv {
                        out[ch * nv + p] += y[ch * nv + p].max(0.0) * m[(axis * n + i) * nv + p];
                    }
                }
            }
            out
        };
        let y = stage(&xs, &module.conv_last, 2);
        let y = stage(&y, &module.conv_middle, 1);
        let y = stage(&y, &module.conv_first, 0);
        let want: Vec<f32> = y.iter().zip(&xs).map(|(a, b)| (a + b).max(0.0)).collect();
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-4, "{g} vs {w}");
        }
    }

    /// Channel attention rescales each channel by one factor in (0, 1), the same at every voxel.
    #[test]
    fn channel_attention_scales_channels_uniformly() {
        let device = Device::flex();
        let ca = ChannelAttention3dConfig::new(4)
            .with_reduction(2)
            .init(&device);
        let x = Tensor::<5>::ones([2, 4, 2, 3, 2], &device);
        let y = data(&ca.forward(x));
        for chunk in y.chunks(12) {
            assert!(
                chunk
                    .iter()
                    .all(|v| (v - chunk[0]).abs() < 1e-7 && *v > 0.0 && *v < 1.0)
            );
        }
    }

    /// The bottleneck keeps the spatial shape and maps the channel width.
    #[test]
    fn bottleneck_shapes() {
        let device = Device::flex();
        let m = BottleneckAicConfig::new(5, 2, 7, vec![3, 5, 7]).init(&device);
        let y = m.forward(Tensor::<5>::zeros([1, 5, 3, 4, 2], &device));
        assert_eq!(y.dims(), [1, 7, 3, 4, 2]);
    }
}
