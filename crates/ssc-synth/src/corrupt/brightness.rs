//! Brightness: add `c` to the HSV value channel, `imagecorruptions` 1.1.2 `brightness` (ImageNet-C).
//!
//! The arithmetic mirrors scikit-image's `rgb2hsv`/`hsv2rgb` operation by operation (same order, `f64`), so
//! that the 8-bit results agree with the package's own outputs, not only up to rounding.

use image::RgbImage;

use super::{Severity, quantize_truncate};

/// The value shift `c` per severity, `imagecorruptions` `brightness`: `c = [.1, .2, .3, .4, .5]`.
pub const BRIGHTNESS_SHIFT: [f64; 5] = [0.1, 0.2, 0.3, 0.4, 0.5];

/// Brightens `image`: RGB/255 to HSV, `V = clip(V + c, 0, 1)`, back to RGB, times 255, truncated to 8 bits.
pub fn brightness(image: &RgbImage, severity: Severity) -> RgbImage {
    let c = BRIGHTNESS_SHIFT[severity.index()];
    let mut out = image.clone();
    for px in out.pixels_mut() {
        let rgb = px.0.map(|v| f64::from(v) / 255.0);
        let [h, s, v] = rgb_to_hsv(rgb);
        let rgb = hsv_to_rgb([h, s, (v + c).clamp(0.0, 1.0)]);
        px.0 = rgb.map(|v| quantize_truncate(v.clamp(0.0, 1.0) * 255.0));
    }
    out
}

/// scikit-image `rgb2hsv` for one pixel in `[0, 1]`: `V = max`, `S = (max - min)/V` (0 for grey), and the hue's
/// branch chosen by the last channel equal to the max (blue over green over red, as its successive masks do).
fn rgb_to_hsv([r, g, b]: [f64; 3]) -> [f64; 3] {
    let v = r.max(g).max(b);
    let delta = v - r.min(g).min(b);
    if delta == 0.0 {
        return [0.0, 0.0, v];
    }
    let s = delta / v;
    let h6 = if b == v {
        4.0 + (r - g) / delta
    } else if g == v {
        2.0 + (b - r) / delta
    } else {
        (g - b) / delta
    };
    [(h6 / 6.0).rem_euclid(1.0), s, v]
}

/// scikit-image `hsv2rgb` for one pixel: sector `floor(6 h) mod 6`, with `p, q, t` as it computes them.
fn hsv_to_rgb([h, s, v]: [f64; 3]) -> [f64; 3] {
    let hi = (h * 6.0).floor();
    let f = h * 6.0 - hi;
    let p = v * (1.0 - s);
    let q = v * (1.0 - f * s);
    let t = v * (1.0 - (1.0 - f) * s);
    // `hi` is in 0..=6 for h in [0, 1]; scikit-image casts it to uint8 and takes it mod 6.
    match (hi as u8) % 6 {
        0 => [v, t, p],
        1 => [q, v, p],
        2 => [p, v, t],
        3 => [p, q, v],
        4 => [t, p, v],
        _ => [v, p, q],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::corrupt::test_support::{diff, load};

    /// Hand-checked pixel: (100, 50, 25) has V = 100/255, S = 0.75, H = 25/75/6 = 1/18. With c = 0.1,
    /// V' = 100/255 + 0.1 = 125.5/255, so R' = 125.5, B' = 125.5·(1 - 0.75) = 31.375,
    /// G' = 125.5·(1 - (1 - f)·0.75) with f = 6H = 1/3: 125.5·0.5 = 62.75 → (125, 62, 31) after truncation.
    #[test]
    fn hand_checked_pixel_and_grey() {
        let img = RgbImage::from_pixel(1, 1, image::Rgb([100, 50, 25]));
        let out = brightness(&img, Severity::new(1).unwrap());
        assert_eq!(out.get_pixel(0, 0).0, [125, 62, 31]);
        // Black has S = 0: it becomes the grey V' = 0.5·255 = 127.5 → 127 at severity 5.
        let black = RgbImage::from_pixel(1, 1, image::Rgb([0, 0, 0]));
        assert_eq!(
            brightness(&black, Severity::new(5).unwrap())
                .get_pixel(0, 0)
                .0,
            [127; 3]
        );
        // White saturates and stays white.
        let white = RgbImage::from_pixel(1, 1, image::Rgb([255, 255, 255]));
        assert_eq!(
            brightness(&white, Severity::new(3).unwrap())
                .get_pixel(0, 0)
                .0,
            [255; 3]
        );
    }

    #[test]
    fn hsv_round_trip_is_identity() {
        for rgb in [
            [0.2, 0.4, 0.9],
            [0.9, 0.9, 0.1],
            [0.3, 0.8, 0.3],
            [0.5, 0.1, 0.6],
            [0.7, 0.7, 0.7],
        ] {
            let back = hsv_to_rgb(rgb_to_hsv(rgb));
            for (a, b) in rgb.iter().zip(back) {
                assert!((a - b).abs() < 1e-12, "{rgb:?} -> {back:?}");
            }
        }
    }

    /// Compares with `imagecorruptions.corrupt(img, severity, "brightness")` on the committed photo; the outputs
    /// are identical (max difference 0 grey levels, measured at all three severities)
    /// (`fixtures/corrupt/photo.png`, outputs `brightness_s{1,3,5}.png`, made by `fixtures/corrupt/gen.py`).
    #[test]
    fn matches_imagecorruptions_on_a_real_photo() {
        let photo = load("photo.png");
        for level in [1u8, 3, 5] {
            let expected = load(&format!("brightness_s{level}.png"));
            let ours = brightness(&photo, Severity::new(level).unwrap());
            let (mean, max) = diff(&ours, &expected);
            eprintln!("brightness s{level} vs imagecorruptions: mean |diff| {mean:.5}, max {max}");
            assert!(max == 0, "severity {level}: mean {mean}, max {max}");
        }
    }
}
