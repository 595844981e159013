//! The depth head (`depth.source = "head"`) and its loss.
//!
//! The paper uses off-the-shelf AdaBins depth; the `head` source replaces it with a small head on the decoder's
//! features so that the whole model runs from an image alone. The head predicts `max_depth * sigmoid(.)` (the
//! bounded range AdaBins uses) at the feature resolution and upsamples bilinearly to the image; the loss is
//! AdaBins' scale-invariant log loss.

use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::prelude::*;
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};

use super::conv::conv2d;

/// SILog variance weight lambda (AdaBins, Bhat et al. CVPR'21, Eq. 3: lambda = 0.85).
pub const SILOG_LAMBDA: f32 = 0.85;
/// SILog scale alpha (AdaBins: 10).
pub const SILOG_ALPHA: f32 = 10.0;
/// Smallest depth fed to the logarithm, metres.
const MIN_DEPTH_M: f32 = 1e-3;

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

/// AdaBins' scale-invariant log loss over pixels with ground truth (`gt > 0`):
/// `g = ln(pred) - ln(gt)`, `alpha * sqrt(mean(g^2) - lambda * mean(g)^2)`; zero when no pixel has ground truth.
///
/// # Shapes
/// `pred_m`, `gt_m`: `[b, H, W]` -> `[1]`.
pub fn depth_loss(pred_m: Tensor<3>, gt_m: Tensor<3>) -> Tensor<1> {
    let valid = gt_m.clone().greater_elem(0.0).float();
    let count = valid.clone().sum();
    let safe_gt = gt_m.clamp_min(MIN_DEPTH_M);
    let g = (pred_m.clamp_min(MIN_DEPTH_M).log() - safe_gt.log()) * valid;
    let n = count.clone().clamp_min(1.0);
    let mean = g.clone().sum() / n.clone();
    let mean_sq = g.powf_scalar(2.0).sum() / n;
    let var = (mean_sq - mean.powf_scalar(2.0) * SILOG_LAMBDA).clamp_min(1e-12);
    var.sqrt() * SILOG_ALPHA * count.greater_elem(0.0).float()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// pred = 2 gt everywhere: g = ln 2 constant, loss = 10 sqrt(ln2^2 (1 - 0.85)) = 10 * 0.6931 * 0.3873
    /// = 2.6846; pixels without ground truth are ignored; no ground truth gives 0.
    #[test]
    fn silog_hand_checked() {
        let d = Device::flex();
        let gt =
            Tensor::<3>::from_data(TensorData::new(vec![1.0f32, 2.0, 0.0, 4.0], [1, 2, 2]), &d);
        let pred =
            Tensor::<3>::from_data(TensorData::new(vec![2.0f32, 4.0, 7.0, 8.0], [1, 2, 2]), &d);
        let l = depth_loss(pred.clone(), gt).into_scalar::<f32>();
        let want = 10.0 * (2.0f32.ln().powi(2) * 0.15).sqrt();
        assert!((l - want).abs() < 1e-4, "{l} vs {want}");
        let l0 = depth_loss(pred, Tensor::<3>::zeros([1, 2, 2], &d)).into_scalar::<f32>();
        assert_eq!(l0, 0.0);
    }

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
