//! Image encoder: a torchvision-shaped ResNet (ResNet-50 by default, MonoMRN Sec. 3.2 "pre-trained ResNet-50")
//! and a light FPN decoder to one 2D feature map at output stride 4.
//!
//! Field names follow torchvision's `state_dict` keys (`conv1`, `bn1`, `layer1.0.conv2`, ...), so that
//! [`super::weights`] loads ImageNet checkpoints with two remapping rules (`downsample.0/1`). Width and depth are
//! configurable ([`crate::config::EncoderSection`]): `base_width = 64` with `layers = [3, 4, 6, 3]` and bottleneck
//! blocks is ResNet-50 exactly; `basic` blocks with `[2, 2, 2, 2]` is ResNet-18; narrow widths give tiny CPU
//! encoders. The decoder is not in the paper (it only says "a backbone"); an FPN top-down path (1x1 laterals,
//! nearest upsampling, sum, one 3x3 conv) is the lightest decoder that gives every voxel a feature that has seen
//! all four stages. The depth stage, whose features feed a 2D head alone, can add a 3x3 conv + BN + ReLU after
//! each sum ([`DecoderKind::Refined`]).

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::AvgPool2dConfig;
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::relu;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};

use super::conv::conv2d;
use crate::config::{BlockKind, DecoderKind, EncoderSection};

/// Output stride of the deepest ResNet stage (conv1 2 x maxpool 2 x stages 2, 2, 2).
pub const ENCODER_STRIDE: usize = 32;
/// Output stride of the decoder's feature map w.r.t. the encoder input (the stage-1 resolution).
pub const DECODER_STRIDE: usize = 4;
/// Channels of an RGB image: the stem's input unless more are asked for.
pub const RGB_CHANNELS: usize = 3;
/// Channel expansion of a bottleneck block (torchvision `Bottleneck.expansion`).
const BOTTLENECK_EXPANSION: usize = 4;

fn conv2d_layer(c_in: usize, c_out: usize, k: usize, stride: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([c_in, c_out], [k, k])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(k / 2, k / 2, k / 2, k / 2))
        .with_bias(false)
        .init(device)
}

fn bn(c: usize, device: &Device) -> BatchNorm {
    BatchNormConfig::new(c).init(device)
}

/// torchvision `downsample = Sequential(conv1x1(stride), BatchNorm2d)`; named `conv`/`bn` here (remapped from
/// `downsample.0` / `downsample.1` when loading).
#[derive(Module, Debug)]
pub struct Downsample {
    /// 1x1 conv with the block's stride.
    pub conv: Conv2d,
    /// Batch norm.
    pub bn: BatchNorm,
}

/// A residual block: torchvision `BasicBlock` (`conv3` absent) or `Bottleneck` (stride on the 3x3, "v1.5").
#[derive(Module, Debug)]
pub struct ResidualBlock {
    /// Bottleneck: 1x1 reduce; basic: 3x3 with the stride.
    pub conv1: Conv2d,
    /// Batch norm after conv1.
    pub bn1: BatchNorm,
    /// Bottleneck: 3x3 with the stride; basic: 3x3.
    pub conv2: Conv2d,
    /// Batch norm after conv2.
    pub bn2: BatchNorm,
    /// Bottleneck only: 1x1 expand.
    pub conv3: Option<Conv2d>,
    /// Bottleneck only: batch norm after conv3.
    pub bn3: Option<BatchNorm>,
    /// Shortcut projection when the shape changes.
    pub downsample: Option<Downsample>,
}

impl ResidualBlock {
    fn new(kind: BlockKind, c_in: usize, width: usize, stride: usize, device: &Device) -> Self {
        let c_out = match kind {
            BlockKind::Bottleneck => width * BOTTLENECK_EXPANSION,
            BlockKind::Basic => width,
        };
        let downsample = (stride != 1 || c_in != c_out).then(|| Downsample {
            conv: conv2d_layer(c_in, c_out, 1, stride, device),
            bn: bn(c_out, device),
        });
        match kind {
            BlockKind::Bottleneck => Self {
                conv1: conv2d_layer(c_in, width, 1, 1, device),
                bn1: bn(width, device),
                conv2: conv2d_layer(width, width, 3, stride, device),
                bn2: bn(width, device),
                conv3: Some(conv2d_layer(width, c_out, 1, 1, device)),
                bn3: Some(bn(c_out, device)),
                downsample,
            },
            BlockKind::Basic => Self {
                conv1: conv2d_layer(c_in, width, 3, stride, device),
                bn1: bn(width, device),
                conv2: conv2d_layer(width, width, 3, 1, device),
                bn2: bn(width, device),
                conv3: None,
                bn3: None,
                downsample,
            },
        }
    }

    /// # Shapes
    /// `[batch, c_in, h, w]` -> `[batch, c_out, h / stride, w / stride]` (rounded up).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = relu(self.bn1.forward(conv2d(&self.conv1, x.clone())));
        let mut y = self.bn2.forward(conv2d(&self.conv2, y));
        if let (Some(conv3), Some(bn3)) = (&self.conv3, &self.bn3) {
            y = bn3.forward(conv2d(conv3, relu(y)));
        }
        let skip = match &self.downsample {
            Some(d) => d.bn.forward(conv2d(&d.conv, x)),
            None => x,
        };
        relu(y + skip)
    }
}

/// The ResNet trunk (no `fc`, no global pooling).
#[derive(Module, Debug)]
pub struct ResNet {
    /// 7x7 stride-2 stem.
    pub conv1: Conv2d,
    /// Stem batch norm.
    pub bn1: BatchNorm,
    /// 3x3 stride-2 max pool.
    pub maxpool: MaxPool2d,
    /// Stage 1 (stride 4).
    pub layer1: Vec<ResidualBlock>,
    /// Stage 2 (stride 8).
    pub layer2: Vec<ResidualBlock>,
    /// Stage 3 (stride 16).
    pub layer3: Vec<ResidualBlock>,
    /// Stage 4 (stride 32).
    pub layer4: Vec<ResidualBlock>,
}

/// Channels out of each stage for `config`.
pub fn stage_channels(config: &EncoderSection) -> [usize; 4] {
    let e = match config.block {
        BlockKind::Bottleneck => BOTTLENECK_EXPANSION,
        BlockKind::Basic => 1,
    };
    [1, 2, 4, 8].map(|m| config.base_width * m * e)
}

impl EncoderSection {
    /// A randomly initialised encoder of this shape for RGB images: the backbone and the decoder.
    pub fn init(&self, device: &Device) -> ImageEncoder {
        self.init_with_inputs(RGB_CHANNELS, device)
    }

    /// A randomly initialised encoder of this shape whose stem reads `input_channels` channels: RGB and, for
    /// the depth stage, the camera's rays.
    pub fn init_with_inputs(&self, input_channels: usize, device: &Device) -> ImageEncoder {
        ImageEncoder {
            backbone: self.init_backbone(input_channels, device),
            decoder: FpnDecoder::new(
                stage_channels(self),
                self.feature_channels,
                self.decoder,
                device,
            ),
            input_downsample: self.input_downsample,
        }
    }

    /// The backbone alone: a randomly initialised ResNet of this shape whose stem reads `input_channels`
    /// channels (what torchvision weights load into, with [`RGB_CHANNELS`]).
    pub fn init_backbone(&self, input_channels: usize, device: &Device) -> ResNet {
        let config = self;
        let base = config.base_width;
        let mut c_in = base;
        let out = stage_channels(config);
        let mut stage = |i: usize| -> Vec<ResidualBlock> {
            let width = base << i;
            let stride = if i == 0 { 1 } else { 2 };
            (0..config.layers[i])
                .map(|j| {
                    let b = ResidualBlock::new(
                        config.block,
                        c_in,
                        width,
                        if j == 0 { stride } else { 1 },
                        device,
                    );
                    c_in = out[i];
                    b
                })
                .collect()
        };
        let (layer1, layer2, layer3, layer4) = (stage(0), stage(1), stage(2), stage(3));
        ResNet {
            conv1: conv2d_layer(input_channels, base, 7, 2, device),
            bn1: bn(base, device),
            maxpool: MaxPool2dConfig::new([3, 3])
                .with_strides([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(),
            layer1,
            layer2,
            layer3,
            layer4,
        }
    }
}

impl ResNet {
    /// The four stage outputs (strides 4, 8, 16, 32).
    ///
    /// # Shapes
    /// `x`: `[batch, 3, H, W]` -> `[batch, C_i, ~H / s_i, ~W / s_i]`.
    pub fn forward(&self, x: Tensor<4>) -> [Tensor<4>; 4] {
        let x = self
            .maxpool
            .forward(relu(self.bn1.forward(conv2d(&self.conv1, x))));
        let run =
            |x: Tensor<4>, blocks: &[ResidualBlock]| blocks.iter().fold(x, |x, b| b.forward(x));
        let c1 = run(x, &self.layer1);
        let c2 = run(c1.clone(), &self.layer2);
        let c3 = run(c2.clone(), &self.layer3);
        let c4 = run(c3.clone(), &self.layer4);
        [c1, c2, c3, c4]
    }
}

/// A 3x3 conv, batch norm and ReLU.
#[derive(Module, Debug)]
pub struct ConvBnRelu {
    /// 3x3 conv, no bias.
    pub conv: Conv2d,
    /// Batch norm after it.
    pub bn: BatchNorm,
}

impl ConvBnRelu {
    fn new(channels: usize, device: &Device) -> Self {
        Self {
            conv: conv2d_layer(channels, channels, 3, 1, device),
            bn: bn(channels, device),
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        relu(self.bn.forward(conv2d(&self.conv, x)))
    }
}

/// The FPN decoder ([`DecoderKind`]).
#[derive(Module, Debug)]
pub struct FpnDecoder {
    /// 1x1 lateral convs of stages 1..4.
    pub lateral: Vec<Conv2d>,
    /// After the sums into stages 3, 2 and 1, in that order; empty for the light decoder.
    pub refine: Vec<ConvBnRelu>,
    /// 3x3 output conv.
    pub output: Conv2d,
    /// Batch norm after the output conv.
    pub output_bn: BatchNorm,
}

fn upsample_to(x: Tensor<4>, size: [usize; 2]) -> Tensor<4> {
    interpolate(
        x,
        InterpolateOptions::new(InterpolateMode::Nearest).with_output_size(size),
    )
}

impl FpnDecoder {
    fn new(stage_channels: [usize; 4], f: usize, kind: DecoderKind, device: &Device) -> Self {
        let sums = match kind {
            DecoderKind::Light => 0,
            DecoderKind::Refined => stage_channels.len() - 1,
        };
        Self {
            lateral: stage_channels
                .iter()
                .map(|&c| Conv2dConfig::new([c, f], [1, 1]).init(device))
                .collect(),
            refine: (0..sums).map(|_| ConvBnRelu::new(f, device)).collect(),
            output: conv2d_layer(f, f, 3, 1, device),
            output_bn: bn(f, device),
        }
    }

    /// # Shapes
    /// stage outputs -> `[batch, F, h1, w1]` at stage 1's resolution.
    pub fn forward(&self, stages: [Tensor<4>; 4]) -> Tensor<4> {
        let mut p: Option<Tensor<4>> = None;
        let mut refine = self.refine.iter();
        for (c, lat) in stages.into_iter().zip(&self.lateral).rev() {
            let l = conv2d(lat, c);
            let [_, _, h, w] = l.dims();
            p = Some(match p {
                None => l,
                Some(top) => {
                    let sum = l + upsample_to(top, [h, w]);
                    match refine.next() {
                        Some(r) => r.forward(sum),
                        None => sum,
                    }
                }
            });
        }
        let p = p.expect("four stages");
        relu(self.output_bn.forward(conv2d(&self.output, p)))
    }
}

/// Encoder + decoder: the image to one 2D feature map.
#[derive(Module, Debug)]
pub struct ImageEncoder {
    /// The ResNet trunk (ImageNet-loadable).
    pub backbone: ResNet,
    /// The FPN decoder.
    pub decoder: FpnDecoder,
    /// Average pooling factor applied to the image first.
    pub input_downsample: usize,
}

impl ImageEncoder {
    /// Pixels of the input image per feature cell.
    pub fn output_stride(&self) -> usize {
        self.input_downsample * DECODER_STRIDE
    }

    /// # Shapes
    /// `image`: `[batch, 3, H, W]` -> `[batch, F, ~H / s, ~W / s]` with `s = self.output_stride()`.
    pub fn forward(&self, image: Tensor<4>) -> Tensor<4> {
        let f = self.input_downsample;
        let x = if f > 1 {
            AvgPool2dConfig::new([f, f])
                .with_strides([f, f])
                .init()
                .forward(image)
        } else {
            image
        };
        self.decoder.forward(self.backbone.forward(x))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(block: BlockKind, layers: [usize; 4], base: usize) -> EncoderSection {
        EncoderSection {
            block,
            layers,
            base_width: base,
            feature_channels: 8,
            input_downsample: 1,
            pretrained: None,
            decoder: DecoderKind::Light,
        }
    }

    /// A 64x96 image gives a 16x24 map (stride 4); ResNet-18-shaped narrow encoder.
    #[test]
    fn encoder_output_shape() {
        let device = Device::flex();
        let e = config(BlockKind::Basic, [1, 1, 1, 1], 4).init(&device);
        let y = e.forward(Tensor::<4>::zeros([2, 3, 64, 96], &device));
        assert_eq!(y.dims(), [2, 8, 16, 24]);
        assert_eq!(e.output_stride(), 4);
    }

    /// The refined decoder keeps the light one's output shape and adds three 3x3 conv + BN blocks:
    /// 3 x (8 * 8 * 9 + 2 * 8) trainable parameters.
    #[test]
    fn refined_decoder_adds_three_blocks() {
        let device = Device::flex();
        let light = config(BlockKind::Basic, [1, 1, 1, 1], 4);
        let refined = EncoderSection {
            decoder: DecoderKind::Refined,
            ..light.clone()
        };
        let (light, refined) = (light.init(&device), refined.init(&device));
        let x = Tensor::<4>::ones([1, 3, 64, 96], &device);
        assert_eq!(refined.forward(x.clone()).dims(), light.forward(x).dims());
        let params = |e: &ImageEncoder| crate::model::cost::trainable_params(e);
        assert_eq!(params(&refined) - params(&light), 3 * (8 * 8 * 9 + 2 * 8));
    }

    /// ResNet-50 has 23,508,032 trunk parameters without `fc` (torchvision: 25,557,032 total minus the
    /// 2048 * 1000 + 1000 of `fc`). Burn's `num_params` also counts the BN running mean and variance (2 x
    /// 26,560 BN channels), [`crate::model::cost::trainable_params`] does not.
    #[test]
    fn resnet50_parameter_count_matches_torchvision() {
        let device = Device::flex();
        let r =
            config(BlockKind::Bottleneck, [3, 4, 6, 3], 64).init_backbone(RGB_CHANNELS, &device);
        assert_eq!(crate::model::cost::trainable_params(&r), 23_508_032);
        assert_eq!(r.num_params(), 23_508_032 + 2 * 26_560);
    }
}
