//! The depth stage (`depth.source = "stage"`): a monocular depth network of its own, in AdaBins' place.
//!
//! The paper feeds MonoMRN with AdaBins' depth (Sec. 5: RMS 0.364 m on NYUv2, which sets the distance
//! attention's δ). The jointly trained [`super::depth::DepthHead`] shares the scene model's narrow encoder,
//! whose features are pulled towards the 3D task, and its depth starts as noise while the 3D network learns
//! from it. The stage is instead trained first and alone (`monomrn train-depth`, SILog loss, the scene model's
//! own training machinery), then frozen inside the scene model, so that:
//! * the scene model trains on the depth it will be given at inference, errors included, as the paper's MRN
//!   trains on AdaBins' predictions;
//! * δ is the stage's measured validation RMS, stored in the scene checkpoint's config;
//! * one scene checkpoint holds both networks, so `infer` and `demo` need only the image.
//!
//! Its network is the project's ResNet + FPN ([`super::encoder`]) with weights of its own, configured by
//! `[depth.encoder]` (on a 2-core CPU: ResNet-18-shaped, the image pooled 2x, so the FPN's stride-4 output
//! has one depth cell per 8x8 pixels), and the [`super::depth::DepthHead`]'s bounded `max_depth * sigmoid`
//! readout, upsampled bilinearly to the image.

use burn::module::Module;
use burn::prelude::*;

use super::depth::{DepthHead, DepthHeadConfig};
use super::encoder::ImageEncoder;
use crate::config::EncoderSection;

/// The depth network: image -> metres.
#[derive(Module, Debug)]
pub struct DepthStage {
    /// ResNet + FPN of its own.
    pub encoder: ImageEncoder,
    /// The bounded depth readout.
    pub head: DepthHead,
}

impl DepthStage {
    /// A randomly initialised stage of this encoder shape predicting up to `max_depth_m` metres.
    pub fn init(encoder: &EncoderSection, max_depth_m: f32, device: &Device) -> Self {
        Self {
            encoder: encoder.init(device),
            head: DepthHeadConfig::new(encoder.feature_channels, max_depth_m).init(device),
        }
    }

    /// # Shapes
    /// `image`: `[b, 3, H, W]` (normalised as the scene model's input) -> depth `[b, H, W]` in metres.
    pub fn forward(&self, image: Tensor<4>) -> Tensor<3> {
        let [_, _, h, w] = image.dims();
        self.head.forward(self.encoder.forward(image), [h, w])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::BlockKind;

    /// Depth at the image's size, inside the head's range.
    #[test]
    fn depth_at_image_size() {
        let d = Device::flex();
        let e = EncoderSection {
            block: BlockKind::Basic,
            layers: [1, 1, 1, 1],
            base_width: 4,
            feature_channels: 4,
            input_downsample: 2,
            pretrained: None,
        };
        let s = DepthStage::init(&e, 10.0, &d);
        let y = s.forward(Tensor::<4>::ones([1, 3, 64, 96], &d));
        assert_eq!(y.dims(), [1, 64, 96]);
        let v = y.to_data().try_to_vec::<f32>().unwrap();
        assert!(v.iter().all(|&x| x > 0.0 && x < 10.0));
    }
}
