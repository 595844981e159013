//! The depth head (`depth.source = "head"`); its loss is [`crate::loss::depth_loss`].
//!
//! The paper uses off-the-shelf AdaBins depth; the `head` source replaces it with a small head on the decoder's
//! features so that the whole model runs from an image alone. The head predicts `max_depth * sigmoid(.)` (the
//! bounded range AdaBins uses) at the feature resolution and upsamples bilinearly to the image.

use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::prelude::*;
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};

use super::conv::conv2d;

/// The depth head: 3x3 conv + ReLU, 1x1 conv to one channel, `max_depth * sigmoid`, bilinear to the image.
#[derive(Module, Debug)]
pub struct DepthHead {
    /// 3x3 conv on the decoder features.
    pub conv1: Conv2d,
    /// 1x1 conv to depth.
    pub conv2: Conv2d,
    /// Largest predictable depth, metres.
    pub max_depth_m: f32,
}

/// A [`DepthHead`] on `channels` features predicting up to `max_depth_m` metres.
#[derive(Config, Debug)]
pub struct DepthHeadConfig {
    /// Channels of the decoder features it reads.
    pub channels: usize,
    /// Largest predictable depth, metres.
    pub max_depth_m: f32,
}

impl DepthHeadConfig {
    /// A randomly initialised head.
    pub fn init(&self, device: &Device) -> DepthHead {
        let (channels, max_depth_m) = (self.channels, self.max_depth_m);
        DepthHead {
            conv1: Conv2dConfig::new([channels, channels], [3, 3])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(device),
            conv2: Conv2dConfig::new([channels, 1], [1, 1]).init(device),
            max_depth_m,
        }
    }
}

impl DepthHead {
    /// # Shapes
    /// `features`: `[b, F, h, w]`, `image_hw` = `[H, W]` -> depth `[b, H, W]` in metres.
    pub fn forward(&self, features: Tensor<4>, image_hw: [usize; 2]) -> Tensor<3> {
        let d =
            sigmoid(conv2d(&self.conv2, relu(conv2d(&self.conv1, features)))) * self.max_depth_m;
        let d = interpolate(
            d,
            InterpolateOptions::new(InterpolateMode::Bilinear).with_output_size(image_hw),
        );
        let [b, _, h, w] = d.dims();
        d.reshape([b, h, w])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The head predicts within (0, max) at the image size.
    #[test]
    fn head_range_and_shape() {
        let d = Device::flex();
        let h = DepthHeadConfig::new(4, 10.0).init(&d);
        let y = h.forward(Tensor::<4>::ones([2, 4, 3, 5], &d), [12, 20]);
        assert_eq!(y.dims(), [2, 12, 20]);
        let v = y.to_data().try_to_vec::<f32>().unwrap();
        assert!(v.iter().all(|&x| x > 0.0 && x < 10.0));
    }
}
