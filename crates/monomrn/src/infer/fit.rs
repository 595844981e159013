//! Fitting an image of any size (and its intrinsics and depth map) to the model input: the rules of the
//! [`crate::infer`] module docs.

use std::path::Path;

use image::RgbImage;
use ssc_core::camera::Intrinsics;
use ssc_core::depth::DepthMap;

use super::{InferError, KITTI_CROP_SLACK};

/// How the input image maps onto the model's input (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageFit {
    /// `[width, height]` of the input image as given.
    pub image_size: [usize; 2],
    /// Its intrinsics as given.
    pub image_intrinsics: Intrinsics,
    /// Top-left corner `[u0, v0]` of the crop in the input image, pixels.
    pub crop_origin: [usize; 2],
    /// `[width, height]` of the crop.
    pub crop_size: [usize; 2],
    /// The model's `[width, height]` the crop is resized to.
    pub model_size: [usize; 2],
    /// Intrinsics of the model-size image.
    pub intrinsics: Intrinsics,
}

impl ImageFit {
    /// Whether the crop is resized (false: as is or KITTI-style crop).
    pub fn resized(&self) -> bool {
        self.crop_size != self.model_size
    }
}

/// Fits an image of `image_size` with `intrinsics` to the model size (module docs).
///
/// # Errors
/// [`InferError::BadIntrinsics`] or [`InferError::PrincipalPoint`], naming `image`.
pub fn fit_image(
    image: &Path,
    image_size: [usize; 2],
    intrinsics: Intrinsics,
    model_size: [usize; 2],
) -> Result<ImageFit, InferError> {
    let k = intrinsics;
    let bad = |reason| InferError::BadIntrinsics {
        image: image.to_path_buf(),
        intrinsics: k,
        reason,
    };
    k.check().map_err(bad)?;
    let outside = |cx: f64, cy: f64, size: [usize; 2], region| {
        (!(0.0..size[0] as f64).contains(&cx) || !(0.0..size[1] as f64).contains(&cy)).then(|| {
            InferError::PrincipalPoint {
                image: image.to_path_buf(),
                cx,
                cy,
                size,
                region,
            }
        })
    };
    if let Some(e) = outside(k.cx, k.cy, image_size, "image") {
        return Err(e);
    }
    let [w, h] = image_size;
    let [mw, mh] = model_size;
    let slack = |big: usize, small: usize| {
        big >= small && big as f64 <= small as f64 * (1.0 + KITTI_CROP_SLACK)
    };
    if slack(w, mw) && slack(h, mh) {
        return Ok(ImageFit {
            image_size,
            image_intrinsics: k,
            crop_origin: [0, 0],
            crop_size: model_size,
            model_size,
            intrinsics: k,
        });
    }
    // Largest centred crop with the model's aspect ratio (integer sizes, rounded).
    let (cw, ch) = if w * mh >= h * mw {
        (((h * mw) as f64 / mh as f64).round() as usize, h)
    } else {
        (w, ((w * mh) as f64 / mw as f64).round() as usize)
    };
    let (cw, ch) = (cw.clamp(1, w), ch.clamp(1, h));
    let (u0, v0) = ((w - cw) / 2, (h - ch) / 2);
    let (cx, cy) = (k.cx - u0 as f64, k.cy - v0 as f64);
    if let Some(e) = outside(cx, cy, [cw, ch], "crop") {
        return Err(e);
    }
    let cropped = Intrinsics { cx, cy, ..k };
    let intrinsics = cropped.scaled(mw as f64 / cw as f64, mh as f64 / ch as f64);
    Ok(ImageFit {
        image_size,
        image_intrinsics: k,
        crop_origin: [u0, v0],
        crop_size: [cw, ch],
        model_size,
        intrinsics,
    })
}

/// Crops and resizes an RGB image as `fit` says (bilinear, the dataset loader's filter).
pub fn apply_fit_rgb(img: &RgbImage, fit: &ImageFit) -> RgbImage {
    let [u0, v0] = fit.crop_origin;
    let [cw, ch] = fit.crop_size;
    let crop =
        image::imageops::crop_imm(img, u0 as u32, v0 as u32, cw as u32, ch as u32).to_image();
    if !fit.resized() {
        return crop;
    }
    let [mw, mh] = fit.model_size;
    image::imageops::resize(
        &crop,
        mw as u32,
        mh as u32,
        image::imageops::FilterType::Triangle,
    )
}

/// Crops and resizes a depth map as `fit` says, nearest neighbour (the model-size pixel `(u, v)` takes the
/// crop pixel under its centre: `floor((u + 0.5) * cw / W)`).
///
/// # Shapes
/// returns `[H * W]` of the model size, row-major.
pub fn apply_fit_depth(d: &DepthMap, fit: &ImageFit) -> Vec<f32> {
    let [u0, v0] = fit.crop_origin;
    let [cw, ch] = fit.crop_size;
    let [mw, mh] = fit.model_size;
    let mut out = Vec::with_capacity(mw * mh);
    for v in 0..mh {
        let sv = (((v as f64 + 0.5) * ch as f64 / mh as f64) as usize).min(ch - 1) + v0;
        for u in 0..mw {
            let su = (((u as f64 + 0.5) * cw as f64 / mw as f64) as usize).min(cw - 1) + u0;
            out.push(d.depth_m[sv * d.width + su]);
        }
    }
    out
}

/// Median of the non-missing (positive) depths, metres; `None` when every pixel is missing.
///
/// A plain-millimetre PNG decoded as NYU's bit-rotated encoding gives medians of tens of metres (2750 mm
/// rotated right by 3 bits is 49,495 mm), which this catches.
pub fn median_depth_m(d: &DepthMap) -> Option<f32> {
    let mut v: Vec<f32> = d.depth_m.iter().copied().filter(|&x| x > 0.0).collect();
    if v.is_empty() {
        return None;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    Some(*m)
}

#[cfg(test)]
mod tests {
    use super::*;

    const K: Intrinsics = Intrinsics {
        fx: 500.0,
        fy: 500.0,
        cx: 320.0,
        cy: 240.0,
    };

    /// Same size: unchanged. KITTI 1241x376 against 1220x370: top-left crop, intrinsics unchanged.
    #[test]
    fn fit_same_size_and_kitti_crop() {
        let p = Path::new("img.png");
        let f = fit_image(p, [640, 480], K, [640, 480]).unwrap();
        assert_eq!(
            (f.crop_origin, f.crop_size, f.intrinsics),
            ([0, 0], [640, 480], K)
        );
        let k = Intrinsics {
            fx: 707.0912,
            fy: 707.0912,
            cx: 601.8873,
            cy: 183.1104,
        };
        let f = fit_image(p, [1241, 376], k, [1220, 370]).unwrap();
        assert_eq!(
            (f.crop_origin, f.crop_size, f.intrinsics),
            ([0, 0], [1220, 370], k)
        );
        assert!(!f.resized());
    }

    /// A 1280x720 (16:9) photo onto a 640x480 (4:3) model: centred crop 960x720 from u0 = 160; cx 640 -> 480,
    /// then x 2/3: fx 1000 -> 666.67, cx 480 -> 320; cy 360 x 2/3 = 240.
    #[test]
    fn fit_centre_crop_then_scale() {
        let k = Intrinsics {
            fx: 1000.0,
            fy: 1000.0,
            cx: 640.0,
            cy: 360.0,
        };
        let f = fit_image(Path::new("a.jpg"), [1280, 720], k, [640, 480]).unwrap();
        assert_eq!((f.crop_origin, f.crop_size), ([160, 0], [960, 720]));
        let r = f.intrinsics;
        assert!(
            (r.fx - 2000.0 / 3.0).abs() < 1e-9
                && (r.cx - 320.0).abs() < 1e-9
                && (r.cy - 240.0).abs() < 1e-9
        );
        // Halving: a 320x240 image with 640x480 intrinsics ... is refused when cx falls outside.
        let e = fit_image(Path::new("small.png"), [320, 240], K, [640, 480]).unwrap_err();
        assert!(
            e.to_string().contains("small.png")
                && e.to_string().contains("outside the 320x240 image"),
            "{e}"
        );
        let neg = Intrinsics { fx: -1.0, ..K };
        assert!(matches!(
            fit_image(Path::new("x"), [640, 480], neg, [640, 480]),
            Err(InferError::BadIntrinsics { .. })
        ));
    }

    /// A 4x2 depth map halved to 2x1 samples the pixels under the target centres, (1, 1) and (3, 1): 6 and 8.
    #[test]
    fn depth_fit_is_nearest() {
        let d = DepthMap {
            width: 4,
            height: 2,
            depth_m: vec![1., 2., 3., 4., 5., 6., 7., 8.],
        };
        let fit = ImageFit {
            image_size: [4, 2],
            image_intrinsics: K,
            crop_origin: [0, 0],
            crop_size: [4, 2],
            model_size: [2, 1],
            intrinsics: K,
        };
        assert_eq!(apply_fit_depth(&d, &fit), vec![6., 8.]);
        let crop = ImageFit {
            image_size: [4, 2],
            image_intrinsics: K,
            crop_origin: [1, 0],
            crop_size: [2, 2],
            model_size: [2, 2],
            intrinsics: K,
        };
        assert_eq!(apply_fit_depth(&d, &crop), vec![2., 3., 6., 7.]);
    }

    /// Median of {0 (missing), 3, 1, 2} is 2 (of the three valid values); all missing gives None.
    #[test]
    fn median_skips_missing() {
        let d = DepthMap {
            width: 4,
            height: 1,
            depth_m: vec![0.0, 3.0, 1.0, 2.0],
        };
        assert_eq!(median_depth_m(&d), Some(2.0));
        let empty = DepthMap {
            width: 1,
            height: 1,
            depth_m: vec![0.0],
        };
        assert_eq!(median_depth_m(&empty), None);
    }
}
