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
//!
//! # Any camera: depth in a canonical camera
//! An object of a given size looks twice as large through a lens of twice the focal length, so one image
//! holds metric depth only up to the focal length (Metric3D's canonical camera transform, Yin et al., ICCV
//! 2023). The network therefore predicts the depth the scene would have through a *canonical* camera, the
//! dataset's own (NYU's fx = 518.86 px at 640x480, KITTI's 707.09 px at 1220x370, in proportion at other
//! input widths), and the stage scales it by
//! `f / f_canonical`, with `f` the mean of the batch image's `fx` and `fy` at the model input size. On the
//! dataset's own camera the factor is exactly 1; a phone photo with a longer lens (the Middlebury view: 955 px
//! at the model's 640x480 after the fit) gets proportionally deeper depth, and synthetic rooms shot with
//! random focal lengths train one consistent target. The `max_depth * sigmoid` bound applies in the canonical
//! camera.
//!
//! # The camera as an input (`depth.camera_rays`)
//! The factor alone assumes the network reads depth from apparent size only. It also reads how much of a room
//! is in view, which a narrow lens shrinks: a stage without the camera predicted 30°–40° views a third too deep
//! and 60°–75° ones a tenth too shallow (docs/depth.md). With `camera_rays`, the stem also reads each pixel's
//! ray, `((u - cx) / fx, (v - cy) / fy)` (CAM-Convs' centred coordinates over the focal length, Fácil et al.,
//! CVPR 2019): two channels whose span is the field of view and whose zero is the principal point, so the
//! network can learn what the lens does to its cues. A mirrored image (the flip augmentation) is the view of a
//! camera whose principal point is mirrored too, and its rays are computed so.

use burn::module::Module;
use burn::prelude::*;

use super::depth::{DepthHead, DepthHeadConfig};
use super::encoder::{ImageEncoder, RGB_CHANNELS};
use super::geometry::{KITTI_INTRINSICS, NYU_IMAGE, NYU_INTRINSICS};
use super::io::SceneGeometry;
use crate::config::{DatasetKind, EncoderSection};
use ssc_core::kitti::KITTI_CROP;

/// The focal length, pixels, of the camera the stage's network predicts in (module docs): the dataset's own,
/// at the model's input width `image_width` (NYU's 518.86 px belong to 640 px, KITTI's 707.09 px to the 1220 px
/// crop), so that a model run at another resolution on the dataset's camera also has a factor of exactly 1.
pub fn canonical_focal_px(kind: DatasetKind, image_width: usize) -> f32 {
    let (fx, width) = match kind {
        DatasetKind::Nyu => (NYU_INTRINSICS.fx, NYU_IMAGE.width),
        DatasetKind::Kitti => (KITTI_INTRINSICS.fx, KITTI_CROP.0),
    };
    (fx * image_width as f64 / width as f64) as f32
}

/// The depth network: image -> metres.
#[derive(Module, Debug)]
pub struct DepthStage {
    /// ResNet + FPN of its own.
    pub encoder: ImageEncoder,
    /// The bounded depth readout.
    pub head: DepthHead,
    /// The canonical camera's focal length, pixels ([`canonical_focal_px`]).
    pub canonical_focal_px: f32,
    /// The encoder also reads the camera's rays (module docs).
    pub camera_rays: bool,
}

/// Input channels the rays add: x and y over z.
const RAY_CHANNELS: usize = 2;

/// Each pixel's ray through `geometry`'s camera, `((u - cx) / fx, (v - cy) / fy)` at the image's pixels, as
/// `[2, H, W]` row-major values; the principal point mirrored when the image is (module docs).
fn camera_rays(geometry: &SceneGeometry) -> Vec<f32> {
    let [w, h] = geometry.image_size;
    let k = geometry.intrinsics;
    let cx = if geometry.flipped {
        (w - 1) as f64 - k.cx
    } else {
        k.cx
    };
    let across = (0..w).map(|u| ((u as f64 - cx) / k.fx) as f32);
    let down = (0..h).map(|v| ((v as f64 - k.cy) / k.fy) as f32);
    let mut rays = Vec::with_capacity(RAY_CHANNELS * w * h);
    for _ in 0..h {
        rays.extend(across.clone());
    }
    for y in down {
        rays.extend(std::iter::repeat_n(y, w));
    }
    rays
}

impl DepthStage {
    /// A randomly initialised stage of this encoder shape predicting up to `max_depth_m` metres in the
    /// canonical camera of `kind` at the model's input width `image_width`, reading the camera's rays
    /// besides the image when `camera_rays`.
    pub fn init(
        encoder: &EncoderSection,
        max_depth_m: f32,
        kind: DatasetKind,
        image_width: usize,
        camera_rays: bool,
        device: &Device,
    ) -> Self {
        let inputs = RGB_CHANNELS + if camera_rays { RAY_CHANNELS } else { 0 };
        Self {
            encoder: encoder.init_with_inputs(inputs, device),
            head: DepthHeadConfig::new(encoder.feature_channels, max_depth_m).init(device),
            canonical_focal_px: canonical_focal_px(kind, image_width),
            camera_rays,
        }
    }

    /// Metric depth through each sample's own camera (module docs).
    ///
    /// # Shapes
    /// `image`: `[b, 3, H, W]` (normalised as the scene model's input), `geometry`: `b` samples whose
    /// intrinsics refer to the `W x H` image -> depth `[b, H, W]` in metres.
    pub fn forward(&self, image: Tensor<4>, geometry: &[SceneGeometry]) -> Tensor<3> {
        let [b, _, h, w] = image.dims();
        assert_eq!(geometry.len(), b, "one geometry per image");
        assert!(
            geometry.iter().all(|g| g.image_size == [w, h]),
            "geometry of the {w}x{h} image"
        );
        let device = image.device();
        let input = if self.camera_rays {
            let rays: Vec<f32> = geometry.iter().flat_map(camera_rays).collect();
            let rays =
                Tensor::<1>::from_floats(rays.as_slice(), &device).reshape([b, RAY_CHANNELS, h, w]);
            Tensor::cat(vec![image, rays], 1)
        } else {
            image
        };
        let canonical = self.head.forward(self.encoder.forward(input), [h, w]);
        let scale: Vec<f32> = geometry
            .iter()
            .map(|g| {
                let k = g.intrinsics;
                ((k.fx + k.fy) / 2.0) as f32 / self.canonical_focal_px
            })
            .collect();
        canonical * Tensor::<1>::from_floats(scale.as_slice(), &device).reshape([b, 1, 1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{BlockKind, DecoderKind};
    use ssc_core::camera::{Arithmetic, IDENTITY_4X4, ImageSize, Intrinsics};
    use ssc_core::grid::VoxelGrid;

    /// A 96x64 image's geometry whose camera has focal length `f` pixels.
    fn geometry(f: f64) -> SceneGeometry {
        let k = Intrinsics {
            fx: f,
            fy: f,
            cx: 48.0,
            cy: 32.0,
        };
        let grid = VoxelGrid::new([2, 2, 2], 0.05, [-0.05, -0.05, 2.0]);
        let image = ImageSize {
            width: 96,
            height: 64,
        };
        SceneGeometry::new(&IDENTITY_4X4, &k, &grid, image, Arithmetic::F64).unwrap()
    }

    /// A one-block-per-stage encoder of width 4 on the image pooled 2x.
    fn tiny_encoder() -> EncoderSection {
        EncoderSection {
            block: BlockKind::Basic,
            layers: [1, 1, 1, 1],
            base_width: 4,
            feature_channels: 4,
            input_downsample: 2,
            pretrained: None,
            decoder: DecoderKind::Light,
        }
    }

    /// Depth at the image's size, inside the head's range on the canonical camera; through a lens of twice
    /// the focal length the same image is twice as deep (module docs).
    #[test]
    fn depth_at_image_size_scaled_by_focal_length() {
        let d = Device::flex();
        let e = tiny_encoder();
        let s = DepthStage::init(&e, 10.0, DatasetKind::Nyu, 96, false, &d);
        let f = f64::from(canonical_focal_px(DatasetKind::Nyu, 96));
        assert!((f - 518.8579 * 96.0 / 640.0).abs() < 1e-3, "{f}");
        let image = Tensor::<4>::ones([2, 3, 64, 96], &d);
        let y = s.forward(image, &[geometry(f), geometry(2.0 * f)]);
        assert_eq!(y.dims(), [2, 64, 96]);
        let v = y.to_data().try_to_vec::<f32>().unwrap();
        let (own, long) = v.split_at(64 * 96);
        assert!(own.iter().all(|&x| x > 0.0 && x < 10.0));
        for (a, b) in own.iter().zip(long) {
            assert!((b - 2.0 * a).abs() <= 1e-5 * b.abs(), "{a} {b}");
        }
    }

    /// Two cameras that differ only in their principal point: the same depth without the rays (the factor
    /// reads the focal length alone), another with them (the network sees the camera).
    #[test]
    fn rays_let_the_network_see_the_camera() {
        let d = Device::flex();
        let e = tiny_encoder();
        let mut moved = geometry(100.0);
        moved.intrinsics.cx += 30.0;
        for rays in [false, true] {
            let s = DepthStage::init(&e, 10.0, DatasetKind::Nyu, 96, rays, &d);
            let image = Tensor::<4>::ones([2, 3, 64, 96], &d);
            let v = s.forward(image, &[geometry(100.0), moved.clone()]);
            let v = v.to_data().try_to_vec::<f32>().unwrap();
            let (centred, off_centre) = v.split_at(64 * 96);
            assert_eq!(centred != off_centre, rays);
        }
    }

    /// The rays are zero at the principal point and one focal length per unit off it; a mirrored image's are
    /// those of the mirrored camera.
    #[test]
    fn rays_follow_the_principal_point_and_the_flip() {
        let g = geometry(100.0);
        let at = |rays: &[f32], c: usize, u: usize, v: usize| rays[(c * 64 + v) * 96 + u];
        let rays = camera_rays(&g);
        assert_eq!(rays.len(), 2 * 64 * 96);
        assert_eq!([at(&rays, 0, 48, 32), at(&rays, 1, 48, 32)], [0.0, 0.0]);
        assert_eq!([at(&rays, 0, 0, 5), at(&rays, 1, 7, 0)], [-0.48, -0.32]);
        let mirrored = camera_rays(&g.flipped_horizontally());
        // cx = 48 mirrors to 95 - 48 = 47.
        assert_eq!(at(&mirrored, 0, 47, 3), 0.0);
        assert_eq!(at(&mirrored, 0, 95, 3), 0.48);
        assert_eq!(at(&mirrored, 1, 7, 0), -0.32);
    }
}
