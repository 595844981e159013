//! The coarse MSSC 3D network (MonoMRN Sec. 3.2 and the appendix's Sec. 6, Fig. 8) and the MSSC head.
//!
//! Appendix A: an encoder of two AIC blocks (four AIC modules each) with a 3D channel attention between them,
//! two deconvolutions back to the input resolution, then the SSC head. The paper does not say where the
//! resolution drops; here each block follows a 3x3x3 stride-2 conv (so block 1 runs at 1/2 and block 2 at 1/4 of
//! the grid, which is what makes 4 + 4 AIC modules affordable), and each transposed conv adds the encoder feature
//! of its resolution (a U-Net skip; without it the 1/4 bottleneck would blur thin structures such as walls).
//!
//! Head: `h0 = tanh(W_h f)` (1x1x1), `y0 = MsscHead(h0)`. The GRU starts from h0, so it refines the coarse
//! estimate instead of starting over; tanh matches the range of its candidate state. An [`MsscHead`] of the same
//! shape turns every MRN hidden state `h_t` into `y_t`: this one (`mrn.head = "shared"`), this one plus the
//! MRN's correction head (`"corrected"`, the presets), or the MRN's own (`"own"`).

use burn::nn::conv::{Conv3d, Conv3dConfig, ConvTranspose3d, ConvTranspose3dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Initializer, PaddingConfig3d};
use burn::prelude::*;
use burn::tensor::activation::{relu, tanh};

use super::aic::{AicModule, AicModuleConfig, ChannelAttention3d, ChannelAttention3dConfig};
use super::conv::{conv_transpose3d, conv3d};
use crate::config::CoarseSection;

/// 3x3x3 conv + batch norm + ReLU, optionally strided.
#[derive(Module, Debug)]
pub struct ConvBnRelu3d {
    /// The conv.
    pub conv: Conv3d,
    /// The norm.
    pub bn: BatchNorm,
}

/// A [`ConvBnRelu3d`]: `c_in -> c_out`, kernel 3, padding 1.
#[derive(Config, Debug)]
pub struct ConvBnRelu3dConfig {
    /// Input channels.
    pub c_in: usize,
    /// Output channels.
    pub c_out: usize,
    /// Stride on every axis.
    #[config(default = 1)]
    pub stride: usize,
}

impl ConvBnRelu3dConfig {
    /// A randomly initialised layer.
    pub fn init(&self, device: &Device) -> ConvBnRelu3d {
        let (c_in, c_out, stride) = (self.c_in, self.c_out, self.stride);
        ConvBnRelu3d {
            conv: Conv3dConfig::new([c_in, c_out], [3, 3, 3])
                .with_stride([stride; 3])
                .with_padding(PaddingConfig3d::Explicit(1, 1, 1))
                .with_bias(false)
                .init(device),
            bn: BatchNormConfig::new(c_out).init(device),
        }
    }
}

impl ConvBnRelu3d {
    /// # Shapes
    /// `[b, c_in, X, Y, Z]` -> `[b, c_out, ceil(X / s), ceil(Y / s), ceil(Z / s)]`.
    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        relu(self.bn.forward(conv3d(&self.conv, x)))
    }
}

/// Transposed conv (kernel 4, stride 2, padding 1: exactly doubles each axis) + batch norm + ReLU.
#[derive(Module, Debug)]
pub struct UpBnRelu3d {
    /// The transposed conv.
    pub deconv: ConvTranspose3d,
    /// The norm.
    pub bn: BatchNorm,
}

impl UpBnRelu3d {
    fn new(c_in: usize, c_out: usize, device: &Device) -> Self {
        Self {
            deconv: ConvTranspose3dConfig::new([c_in, c_out], [4, 4, 4])
                .with_stride([2, 2, 2])
                .with_padding([1, 1, 1])
                .with_bias(false)
                .init(device),
            bn: BatchNormConfig::new(c_out).init(device),
        }
    }

    /// Upsamples 2x and crops to `dims` (odd axes were rounded up by the strided conv).
    ///
    /// # Shapes
    /// `[b, c_in, X, Y, Z]` -> `[b, c_out, dims...]` with `dims <= 2 [X, Y, Z]`.
    pub fn forward(&self, x: Tensor<5>, dims: [usize; 3]) -> Tensor<5> {
        let y = relu(self.bn.forward(conv_transpose3d(&self.deconv, x)));
        y.narrow(2, 0, dims[0])
            .narrow(3, 0, dims[1])
            .narrow(4, 0, dims[2])
    }
}

/// The MSSC head: 1x1x1 hidden -> hidden, ReLU, 1x1x1 hidden -> classes.
#[derive(Module, Debug)]
pub struct MsscHead {
    /// First 1x1x1 conv.
    pub fc1: Conv3d,
    /// Classifier.
    pub fc2: Conv3d,
}

/// An [`MsscHead`] for `hidden` channels and `classes` classes.
#[derive(Config, Debug)]
pub struct MsscHeadConfig {
    /// Channels of the hidden state it reads.
    pub hidden: usize,
    /// Semantic classes (empty included).
    pub classes: usize,
}

impl MsscHeadConfig {
    /// A randomly initialised head.
    pub fn init(&self, device: &Device) -> MsscHead {
        self.build(None, device)
    }

    /// A head that reads out zero logits until it has trained: its classifier's weights and bias start at
    /// zero (the first 1x1x1 conv is drawn as usual, so the classifier's gradient is not zero).
    pub fn init_zero_classifier(&self, device: &Device) -> MsscHead {
        self.build(Some(Initializer::Zeros), device)
    }

    /// `classifier` replaces the classifier's default initialisation.
    fn build(&self, classifier: Option<Initializer>, device: &Device) -> MsscHead {
        let (hidden, classes) = (self.hidden, self.classes);
        let fc2 = Conv3dConfig::new([hidden, classes], [1, 1, 1]);
        let fc2 = match classifier {
            Some(initializer) => fc2.with_initializer(initializer),
            None => fc2,
        };
        MsscHead {
            fc1: Conv3dConfig::new([hidden, hidden], [1, 1, 1]).init(device),
            fc2: fc2.init(device),
        }
    }
}

impl MsscHead {
    /// # Shapes
    /// `h`: `[b, hidden, X, Y, Z]` -> logits `[b, classes, X, Y, Z]`.
    pub fn forward(&self, h: Tensor<5>) -> Tensor<5> {
        conv3d(&self.fc2, relu(conv3d(&self.fc1, h)))
    }
}

/// The coarse 3D network up to `h0` (the head is separate, see the module docs).
#[derive(Module, Debug)]
pub struct CoarseMssc {
    /// Full-resolution stem, projected channels -> c1.
    pub stem: ConvBnRelu3d,
    /// First stride-2 stage, c1 -> c2.
    pub down1: ConvBnRelu3d,
    /// First AIC block (on c2).
    pub block1: Vec<AicModule>,
    /// Channel attention between the blocks.
    pub attention: ChannelAttention3d,
    /// Second stride-2 stage, c2 -> c3.
    pub down2: ConvBnRelu3d,
    /// Second AIC block (on c3).
    pub block2: Vec<AicModule>,
    /// Transposed conv c3 -> c2.
    pub up1: UpBnRelu3d,
    /// Transposed conv c2 -> c1.
    pub up2: UpBnRelu3d,
    /// 1x1x1 c1 -> hidden, then tanh: h0.
    pub to_hidden: Conv3d,
}

/// A [`CoarseMssc`]: the `[coarse]` section, the channels of the surface projection it reads and of the hidden
/// state `h0` it hands to the MRN.
#[derive(Debug, Clone)]
pub struct CoarseMsscConfig {
    /// `[coarse]`.
    pub net: CoarseSection,
    /// Channels of the projected image features.
    pub input_channels: usize,
    /// Channels of `h0` (the MRN's hidden state).
    pub hidden_channels: usize,
}

impl CoarseMsscConfig {
    /// A randomly initialised network.
    pub fn init(&self, device: &Device) -> CoarseMssc {
        let config = &self.net;
        let (c_in, hidden) = (self.input_channels, self.hidden_channels);
        let [c1, c2, c3] = config.channels;
        let block = |c: usize| {
            (0..config.aic_modules_per_block)
                .map(|_| AicModuleConfig::new(c, config.aic_kernels.clone()).init(device))
                .collect::<Vec<_>>()
        };
        CoarseMssc {
            stem: ConvBnRelu3dConfig::new(c_in, c1).init(device),
            down1: ConvBnRelu3dConfig::new(c1, c2).with_stride(2).init(device),
            block1: block(c2),
            attention: ChannelAttention3dConfig::new(c2)
                .with_reduction(config.attention_reduction)
                .init(device),
            down2: ConvBnRelu3dConfig::new(c2, c3).with_stride(2).init(device),
            block2: block(c3),
            up1: UpBnRelu3d::new(c3, c2, device),
            up2: UpBnRelu3d::new(c2, c1, device),
            to_hidden: Conv3dConfig::new([c1, hidden], [1, 1, 1]).init(device),
        }
    }
}

impl CoarseMssc {
    /// # Shapes
    /// `x`: `[b, c_in, X, Y, Z]` (the surface projection) -> `h0`: `[b, hidden, X, Y, Z]`.
    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        let f1 = self.stem.forward(x);
        let [_, _, x1, y1, z1] = f1.dims();
        let f2 = self
            .block1
            .iter()
            .fold(self.down1.forward(f1.clone()), |t, m| m.forward(t));
        let f2 = self.attention.forward(f2);
        let [_, _, x2, y2, z2] = f2.dims();
        let f3 = self
            .block2
            .iter()
            .fold(self.down2.forward(f2.clone()), |t, m| m.forward(t));
        let u2 = self.up1.forward(f3, [x2, y2, z2]) + f2;
        let u1 = self.up2.forward(u2, [x1, y1, z1]) + f1;
        tanh(conv3d(&self.to_hidden, u1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Odd grid (7x5x6): stride 2 gives 4x3x3 then 2x2x2; the deconvs crop back to 4x3x3 and 7x5x6.
    #[test]
    fn coarse_net_keeps_odd_grids() {
        let device = Device::flex();
        let cfg = CoarseSection {
            channels: [4, 6, 8],
            aic_modules_per_block: 2,
            aic_kernels: vec![3, 5],
            attention_reduction: 2,
        };
        let net = CoarseMsscConfig {
            net: cfg,
            input_channels: 3,
            hidden_channels: 5,
        }
        .init(&device);
        let h0 = net.forward(Tensor::<5>::zeros([2, 3, 7, 5, 6], &device));
        assert_eq!(h0.dims(), [2, 5, 7, 5, 6]);
        let y = MsscHeadConfig::new(5, 12).init(&device).forward(h0);
        assert_eq!(y.dims(), [2, 12, 7, 5, 6]);
    }
}
